"""One sequence through the loop pipeline: frames (``sources``), SIFT ahead of use
(``extraction``), retrieval over the ring of past frames (``retrieval``), epipolar verification
(``verify``), the per-sequence driver (``stages``) and the worker processes (``workers``).
``autoloop.loops.build`` runs it over a dataset."""
