"""Offline loop-closure database: retrieval, verification and storage of loop pairs.

    >>> from autoloop.loops import LoopDatabase                      # doctest: +SKIP
    >>> db = LoopDatabase.open("loops.db")
    >>> for pair in db.pairs_of("office/Easy/P000"): ...

Build it with ``python scripts/precompute_loops.py --root DATA --out loops.db`` (or
``autoloop.loops.build.main``). Nothing heavy is imported until a name is used.
"""

from __future__ import annotations

from autoloop.utils.lazy import lazy_exports

_LAZY = {
    "LoopConfig": "autoloop.loops.config",
    "LoopDatabase": "autoloop.loops.database",
    "LoopDatabaseError": "autoloop.loops.database",
    "LoopPair": "autoloop.loops.database",
    "SequenceRecord": "autoloop.loops.database",
    "SCHEMA_VERSION": "autoloop.loops.database",
    "GT_LOOP_DEFINITION": "autoloop.loops.groundtruth",
    "is_ground_truth_loop": "autoloop.loops.groundtruth",
    "relative_pose": "autoloop.loops.groundtruth",
    "GlobalDescriptor": "autoloop.loops.descriptors",
    "register_descriptor": "autoloop.loops.descriptors",
    "build_loop_database": ("autoloop.loops.build", "main"),
}

__getattr__, __dir__, __all__ = lazy_exports(__name__, _LAZY)
