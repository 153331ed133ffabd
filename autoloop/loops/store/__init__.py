"""The loop database on disk: the SQLite store (``database``), its rows (``records``), the
CSV/JSON export (``export``) and the report (``report``)."""
