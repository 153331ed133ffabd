"""The AutoLoop paper's published ATE tables, and the names that join them to a dataset's sequences.

``published_results.csv`` (shipped beside this module, source in its header) holds one row per
(benchmark, sequence, method): ATE in metres after Sim(3) alignment, median of 5 runs, plus
KITTI's ``fps`` row and each table's average columns. An empty value is "not reported" or
"failed" (its ``note``).

Dataset names (``--dataset``) map to the paper's tables in :data:`BENCHMARKS`; a reader's
sequence name (``MH_01_easy``, ``rgbd_dataset_freiburg1_360``, ``living_room_traj0_frei_png``,
``mono/MH000``, ``00``) maps to the paper's column (``MH01``, ``360``, ``lr-kt0``, ``MH000``,
``00``) through :func:`paper_column`.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import re
from functools import lru_cache
from pathlib import Path

__all__ = ["BENCHMARKS", "Benchmark", "PublishedValue", "PUBLISHED_CSV", "load_published", "published_table", "paper_column",
           "benchmark_for"]

PUBLISHED_CSV = Path(__file__).with_name("published_results.csv")


@dataclasses.dataclass(frozen=True)
class Benchmark:
    """One of the paper's result tables.

    Attributes:
        key: the ``benchmark`` value in the CSV.
        title: table caption.
        columns: the sequence columns in the paper's order.
        averages: average columns, each ``(name, sequence-name prefix or None for all)``.
        has_fps: the table has an FPS row (KITTI).
    """

    key: str
    title: str
    columns: tuple[str, ...]
    averages: tuple[tuple[str, str | None], ...] = (("average", None),)
    has_fps: bool = False


BENCHMARKS: dict[str, Benchmark] = {
    "kitti": Benchmark("kitti", "KITTI odometry 00-10, ATE [m]", tuple(f"{i:02d}" for i in range(11)),
                       has_fps=True),
    "euroc": Benchmark("euroc", "EuRoC MAV, ATE [m]",
                       ("MH01", "MH02", "MH03", "MH04", "MH05", "V101", "V102", "V103", "V201", "V202", "V203")),
    "tum": Benchmark("tum_fr1", "TUM RGB-D fr1, ATE [m]",
                     ("360", "desk", "desk2", "floor", "plant", "room", "rpy", "teddy", "xyz")),
    "icl-nuim": Benchmark("icl_nuim", "ICL-NUIM, ATE [m]",
                          tuple(f"lr-kt{i}" for i in range(4)) + tuple(f"of-kt{i}" for i in range(4))),
    "tartanair": Benchmark("tartanair_test", "TartanAir ECCV 2020 monocular test split, ATE [m]",
                           tuple(f"ME{i:03d}" for i in range(8)) + tuple(f"MH{i:03d}" for i in range(8)),
                           averages=(("average_total", None), ("average_mh", "MH"))),
}


@dataclasses.dataclass(frozen=True)
class PublishedValue:
    """One published number (``value`` None when not reported or failed: see ``note``)."""

    benchmark: str
    sequence: str
    method: str
    value: float | None
    note: str


def benchmark_for(dataset: str) -> Benchmark:
    try:
        return BENCHMARKS[dataset]
    except KeyError:
        raise ValueError(f"unknown dataset {dataset!r}: expected one of {', '.join(BENCHMARKS)}") from None


@lru_cache(maxsize=4)
def load_published(path: str | Path = PUBLISHED_CSV) -> tuple[PublishedValue, ...]:
    """All rows of the published-results CSV (``#`` lines are its provenance header)."""
    path = Path(path)
    text = "".join(line for line in path.read_text().splitlines(keepends=True) if not line.startswith("#"))
    rows = []
    for lineno, row in enumerate(csv.DictReader(io.StringIO(text)), start=2):
        try:
            raw = row["value"].strip()
            rows.append(PublishedValue(row["benchmark"], row["sequence"], row["method"],
                                       float(raw) if raw else None, (row.get("note") or "").strip()))
        except (KeyError, ValueError, AttributeError) as err:
            raise ValueError(f"{path}: data row {lineno}: expected benchmark,sequence,method,value,note "
                             f"with a numeric or empty value ({err})") from err
    return tuple(rows)


def published_table(dataset: str, methods: tuple[str, ...] | None = None) -> dict[str, dict[str, PublishedValue]]:
    """``{method: {column: PublishedValue}}`` of one benchmark (all methods when ``methods`` is None)."""
    key = benchmark_for(dataset).key
    table: dict[str, dict[str, PublishedValue]] = {}
    for row in load_published():
        if row.benchmark == key and (methods is None or row.method in methods):
            table.setdefault(row.method, {})[row.sequence] = row
    if methods is not None:  # keep the caller's order
        table = {m: table[m] for m in methods if m in table}
    return table


_EUROC = re.compile(r"^(MH|V1|V2)_0?(\d)", re.IGNORECASE)
_TUM = re.compile(r"freiburg1_(\w+?)(?:_validation)?$", re.IGNORECASE)
_ICL_LIVING = re.compile(r"^(?:living_?room_?(?:traj|kt)?|lr-?kt)(\d)", re.IGNORECASE)
# the TUM-compatible release names the office room plainly trajK_frei_png; DPVO office_room_trajK_loop
_ICL_OFFICE = re.compile(r"^(?:office_?room_?(?:traj|kt)?|of-?kt|traj)(\d)", re.IGNORECASE)
_TARTAN_TEST = re.compile(r"(M[EH]\d{3})$", re.IGNORECASE)


def paper_column(dataset: str, sequence: str) -> str | None:
    """The paper's column name of a reader's sequence name, or None if it is not in the table."""
    bench = benchmark_for(dataset)
    name = Path(str(sequence).rstrip("/")).name
    column: str | None = None
    if dataset == "kitti":
        column = f"{int(name):02d}" if name.isdigit() else None
    elif dataset == "euroc":
        m = _EUROC.match(name)
        column = f"{m.group(1).upper()}0{m.group(2)}" if m else None  # MH_01 -> MH01, V1_01 -> V101
    elif dataset == "tum":
        m = _TUM.search(name)
        column = m.group(1).lower() if m else (name if name in bench.columns else None)
    elif dataset == "icl-nuim":
        m = _ICL_LIVING.match(name)
        if m:
            column = f"lr-kt{m.group(1)}"
        else:
            m = _ICL_OFFICE.match(name)
            column = f"of-kt{m.group(1)}" if m else None
    elif dataset == "tartanair":
        m = _TARTAN_TEST.search(name)
        column = m.group(1).upper() if m else None
    return column if column in bench.columns else None
