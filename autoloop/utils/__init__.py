"""Small shared utilities: atomic writes (``io``), lazy package exports (``lazy``), the scripts'
command-line set-up (``cli``) and fault injection for the crash tests (``faults``)."""
