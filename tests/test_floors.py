"""The package's structure stays one-way: no import up a floor, no circle (tests/floors.py)."""

from __future__ import annotations

from floors import FLOORS, circles, import_graph, room_graph, unplaced_rooms, upward_imports


def test_every_room_has_a_floor():
    assert unplaced_rooms(import_graph()) == [], "give the new room a floor in tests/floors.py::FLOORS"


def test_no_import_runs_up_a_floor():
    ups = upward_imports(import_graph())
    assert ups == [], "imports from a lower floor to a higher one:\n" + "\n".join(f"{a} -> {b}" for a, b in ups)


def test_no_circle_between_modules_or_rooms():
    graph = import_graph()
    found = circles(graph) + circles(room_graph(graph))
    assert found == [], "import circles:\n" + "\n".join(" <-> ".join(c) for c in found)


def test_the_checker_sees_lazy_relative_and_from_imports(tmp_path):
    """The analysis itself, on a made-up package: an upward lazy import and a circle are found."""
    pkg = tmp_path / "autoloop"
    for room in ("geometry", "eval", "data"):
        (pkg / room).mkdir(parents=True)
        (pkg / room / "__init__.py").write_text("")
    (pkg / "__init__.py").write_text("")
    (pkg / "geometry" / "a.py").write_text("def f():\n    from autoloop.eval import b\n")   # lazy, upward
    (pkg / "eval" / "b.py").write_text("from . import c\n")                               # relative
    (pkg / "eval" / "c.py").write_text("import autoloop.eval.b\n")                        # closes a circle
    (pkg / "data" / "d.py").write_text("from autoloop.geometry import a, SOMETHING\n")  # a module + a name
    from floors import package_modules

    graph = import_graph(package_modules(pkg))
    assert graph["autoloop.geometry.a"] == {"autoloop.eval.b"}
    assert graph["autoloop.data.d"] == {"autoloop.geometry.a", "autoloop.geometry"}
    assert upward_imports(graph) == [("autoloop.geometry.a", "autoloop.eval.b")]
    assert ["autoloop.eval.b", "autoloop.eval.c"] in circles(graph)


def test_the_floor_table_names_each_room_once():
    rooms = [room for floor in FLOORS for room in floor]
    assert len(rooms) == len(set(rooms))
