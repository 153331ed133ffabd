"""Write constraints.txt: the exact versions of requirements.txt and everything they pull in.

``make setup`` installs with ``-c constraints.txt``, so a fresh machine gets the versions the
suite was last run with (torch is pinned by the Makefile itself and left out here). To move
to newer releases, refresh it in a venv and rerun the suite before committing:

    make constraints     # pip install --upgrade -r requirements.txt, then this script

The closure is read from the installed packages' metadata (their ``Requires-Dist`` with
environment markers evaluated, extras not followed), so packages the machine happens to have
but the project does not use are not pinned.
"""

from __future__ import annotations

import argparse
import sys
from importlib import metadata
from pathlib import Path

from packaging.requirements import Requirement
from packaging.utils import canonicalize_name

REPO = Path(__file__).resolve().parents[1]
#: installed separately (the Makefile pins the CPU build; a CUDA build of one's choice is kept)
LEFT_OUT = {"torch"}


def _requirements(path: Path) -> list[Requirement]:
    lines = [line.split("#", 1)[0].strip() for line in path.read_text().splitlines()]
    return [Requirement(line) for line in lines if line]


def closure(roots: list[Requirement]) -> dict[str, str]:
    """``{name: version}`` of the installed distributions the roots need, transitively."""
    pinned: dict[str, str] = {}
    todo = list(roots)
    while todo:
        req = todo.pop()
        name = canonicalize_name(req.name)
        if name in pinned or name in LEFT_OUT:
            continue
        try:
            dist = metadata.distribution(req.name)
        except metadata.PackageNotFoundError:
            raise SystemExit(f"freeze_constraints: {req.name} is not installed (run make setup first)")
        pinned[name] = dist.version
        for spec in dist.requires or []:
            child = Requirement(spec)
            if child.marker is None or child.marker.evaluate({"extra": ""}):
                todo.append(child)
    return pinned


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--requirements", type=Path, default=REPO / "requirements.txt")
    p.add_argument("--out", type=Path, default=REPO / "constraints.txt")
    args = p.parse_args(argv)
    pinned = closure(_requirements(args.requirements))
    header = ("# Exact versions the test suite was run with (requirements.txt and what it pulls in; torch\n"
              "# is pinned in the Makefile). Used by `make setup` (pip -c). Refresh: `make constraints`.\n")
    body = "".join(f"{name}=={version}\n" for name, version in sorted(pinned.items()))
    args.out.write_text(header + body)
    print(f"{args.out}: {len(pinned)} packages (python {sys.version.split()[0]})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
