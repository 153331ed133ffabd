"""Export the pairs of an open :class:`~autoloop.loops.store.database.LoopDatabase` as CSV or JSON
(``precompute_loops.py --export FILE``)."""

from __future__ import annotations

import csv
import io
import json
from dataclasses import asdict
from pathlib import Path

from autoloop.loops.store.records import PAIR_COLUMNS
from autoloop.utils.io import atomic_write_text

__all__ = ["export_csv", "export_json"]


def export_csv(db, path: str | Path) -> Path:
    """All pairs as CSV, one row per pair, columns as in the ``pairs`` table (written atomically)."""
    buf = io.StringIO()
    writer = csv.writer(buf)
    writer.writerow(PAIR_COLUMNS)
    for pair in db.pairs():
        writer.writerow(["" if v is None else v for v in pair.row()])
    return atomic_write_text(path, buf.getvalue())


def export_json(db, path: str | Path) -> Path:
    """Meta, sequences (absolute paths) and pairs as one JSON document (written atomically)."""
    doc = {
        "meta": {**db.meta, "config": db.config},
        "sequences": [asdict(s) for s in db.sequences()],
        "pairs": [p.to_dict() for p in db.pairs()],
    }
    return atomic_write_text(path, json.dumps(doc, indent=1))
