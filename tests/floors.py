"""The package's floors, and the import graph they are checked against.

Each room of ``autoloop/`` (a subpackage, or a top-level module) stands on a floor. A module
may import from its own floor and the floors below, never from a floor above, and no set of
modules (nor of rooms) may import each other in a circle. ``tests/test_floors.py`` enforces
this; ``python tests/floors.py`` draws the house (rooms per floor, the arrows between them).

The graph is read from the source with ``ast``: every ``import`` statement counts, also those
inside functions (a lazy import is still a dependency). ``from pkg import name`` is an arrow to
``pkg.name`` when that is a module, else to ``pkg`` (whose ``__init__`` defines the name).
"""

from __future__ import annotations

import ast
import sys
from collections import defaultdict
from pathlib import Path

PACKAGE = "autoloop"
PACKAGE_DIR = Path(__file__).resolve().parents[1] / PACKAGE

# Ground up. One line per floor: the rooms on it. "__init__" is the package's own facade.
FLOORS: tuple[tuple[str, ...], ...] = (
    ("geometry",),                                  # Lie groups, cameras, alignment: torch only
    ("ops", "_C"),                                  # kernels and their reference twins; _C is the extension
    ("errors", "version", "utils", "config", "config_flags", "testing"),  # error base, helpers, YAML configs
    ("model", "data"),                              # the network; readers and the scene generator
    ("loops", "sampling"),                          # the loop database; training clips
    ("losses", "curriculum"),                       # DPVO's and the loop loss; the w_loop agent
    ("train", "inference"),                         # the trainer; streaming VO
    ("eval",),                                      # ATE, benchmarks, validation
    ("apps", "bench", "__init__"),                  # the mains behind scripts/, benchmarks, the facade
)

FLOOR_OF: dict[str, int] = {room: level for level, rooms in enumerate(FLOORS) for room in rooms}


def room_of(module: str) -> str:
    """``autoloop.loops.store.database`` -> ``loops``; ``autoloop`` -> ``__init__``."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "__init__"


def package_modules(package_dir: Path = PACKAGE_DIR) -> dict[str, Path]:
    """Dotted module name -> source file, for every ``.py`` under the package."""
    modules = {}
    for path in sorted(package_dir.rglob("*.py")):
        parts = list(path.relative_to(package_dir.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        modules[".".join(parts)] = path
    return modules


def _imported_names(module: str, path: Path, tree: ast.AST) -> list[tuple[str, tuple[str, ...]]]:
    """(imported module, names taken from it) for every import statement of one module."""
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.extend((alias.name, ()) for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            found.append((target, tuple(alias.name for alias in node.names)))
    return found


def import_graph(modules: dict[str, Path] | None = None) -> dict[str, set[str]]:
    """Module -> the package modules it imports (the extension ``autoloop._C`` included)."""
    modules = package_modules() if modules is None else modules
    known = set(modules) | {f"{PACKAGE}._C"}

    def resolve(name: str) -> str | None:
        while name and name not in known:
            name = name.rpartition(".")[0]
        return name or None

    graph: dict[str, set[str]] = defaultdict(set)
    for module, path in modules.items():
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        for target, names in _imported_names(module, path, tree):
            if target != PACKAGE and not target.startswith(PACKAGE + "."):
                continue
            submodules = [f"{target}.{n}" for n in names if f"{target}.{n}" in known]
            # names that are not submodules come from the target's own __init__
            arrows = submodules + ([resolve(target)] if len(submodules) < max(len(names), 1) else [])
            graph[module].update(a for a in arrows if a and a != module)
        graph.setdefault(module, set())
    return dict(graph)


def upward_imports(graph: dict[str, set[str]]) -> list[tuple[str, str]]:
    """(importer, imported) pairs that point from a lower floor to a higher one."""
    return sorted((a, b) for a, bs in graph.items() for b in bs
                  if _floor(room_of(b)) > _floor(room_of(a)))


def _floor(room: str) -> int:
    return FLOOR_OF.get(room, len(FLOORS))  # an unplaced room counts as the top (and is reported)


def unplaced_rooms(graph: dict[str, set[str]]) -> list[str]:
    """Rooms the floor table does not name (a new subpackage must be given a floor)."""
    rooms = {room_of(m) for m in graph} | {room_of(b) for bs in graph.values() for b in bs}
    return sorted(rooms - set(FLOOR_OF))


def circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one member (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []
    for root in sorted(graph):
        if root in index:
            continue
        work = [(root, iter(sorted(graph.get(root, ()))))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on_stack.add(root)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = len(index)
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph.get(child, ())))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                component = []
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    component.append(member)
                    if member == node:
                        break
                if len(component) > 1:
                    found.append(sorted(component))
    return found


def room_graph(graph: dict[str, set[str]]) -> dict[str, set[str]]:
    """Room -> the other rooms it imports from."""
    rooms: dict[str, set[str]] = defaultdict(set)
    for a, bs in graph.items():
        rooms[room_of(a)].update(room_of(b) for b in bs if room_of(b) != room_of(a))
    return dict(rooms)


def draw(graph: dict[str, set[str]]) -> str:
    """The house, top floor first: each room with the rooms it imports."""
    rooms = room_graph(graph)
    lines = []
    for level in range(len(FLOORS) - 1, -1, -1):
        for room in FLOORS[level]:
            if room in rooms or room == "_C":
                targets = ", ".join(sorted(rooms.get(room, ()), key=lambda r: (-FLOOR_OF.get(r, -1), r)))
                lines.append(f"{level}  {room:<11} -> {targets or '-'}")
    ups, loops_ = upward_imports(graph), circles(graph) + circles(rooms)
    lines += [f"?  {room:<11} (no floor in FLOORS)" for room in unplaced_rooms(graph)]
    lines.append(f"arrows up: {len(ups)}, circles: {len(loops_)}")
    lines += [f"  up: {a} -> {b}" for a, b in ups] + [f"  circle: {' <-> '.join(c)}" for c in loops_]
    return "\n".join(lines)


if __name__ == "__main__":
    print(draw(import_graph()))
    sys.exit(0)
