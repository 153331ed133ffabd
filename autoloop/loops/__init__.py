"""Offline loop-closure database: retrieval, verification and storage of loop pairs.

The wing's rooms: ``descriptors/`` (global descriptors behind a registry: VLAD-SIFT, NetVLAD over
EfficientNet-B0), ``pipeline/`` (one sequence through SIFT, retrieval and verification, and the
worker processes), ``store/`` (the SQLite database, its rows, export and report), ``truth/``
(ground-truth relative poses and overlap, recall against them). ``build.py`` runs the pipeline
over a dataset into a store; ``config.py`` and ``features.py`` (SIFT) serve them all.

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
    "LoopDatabase": "autoloop.loops.store.database",
    "LoopDatabaseError": "autoloop.loops.store.database",
    "LoopPair": "autoloop.loops.store.database",
    "SequenceRecord": "autoloop.loops.store.database",
    "SCHEMA_VERSION": "autoloop.loops.store.database",
    "GT_LOOP_DEFINITION": "autoloop.loops.truth.groundtruth",
    "is_ground_truth_loop": "autoloop.loops.truth.groundtruth",
    "relative_pose": "autoloop.loops.truth.groundtruth",
    "GlobalDescriptor": "autoloop.loops.descriptors.base",
    "register_descriptor": "autoloop.loops.descriptors.base",
    "build_loop_database": ("autoloop.loops.build", "main"),
}

__getattr__, __dir__, __all__ = lazy_exports(__name__, _LAZY)
