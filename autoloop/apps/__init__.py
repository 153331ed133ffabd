"""The application floor: the ``main`` behind a script that joins several library floors.

``ablate``: the curriculum ablation (train + eval). Notebooks call the library floors directly.
"""
