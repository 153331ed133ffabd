# Two commands do all the set-up:  `make demo`  and  `make test`.
# Each creates (or reuses) the virtual environment $(VENV), installs torch==2.13.0 unless a
# torch is already importable there (the venv sees system site-packages, so a CUDA torch you
# installed beforehand is kept), installs the dependencies and the project with its C++/CUDA
# extension (dependency versions pinned by constraints.txt), then runs.   Variables: VENV=.venv  PYTHON=python3  DEMO_OUT=demo_out  PYTEST_ARGS=
# `make test` runs in strict mode (AUTOLOOP_STRICT=1, see tests/conftest.py): a skipped test
# fails, so a missing extension or fixture can never leave the run green. STRICT=0 allows skips
# (a developer run without the extension); one area: make test PYTEST_ARGS=tests/loops

SHELL := /bin/bash
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.autoloop-installed
DEMO_OUT ?= demo_out
PYTEST_ARGS ?=
STRICT ?= 1
INSTALL_INPUTS := setup.py requirements.txt constraints.txt $(shell find cuda_ext -type f 2>/dev/null)

.PHONY: setup demo test bench clean constraints

setup: $(STAMP)

$(STAMP): $(INSTALL_INPUTS)
	@$(PYTHON) -c 'import sys; sys.exit(sys.version_info < (3, 10))' || \
		{ echo "AutoLoop needs Python >= 3.10 ($(PYTHON) is $$($(PYTHON) -V 2>&1)); use PYTHON=python3.11"; exit 1; }
	@test -x $(PY) || $(PYTHON) -m venv --system-site-packages $(VENV)
	@$(PY) -c "import torch" 2>/dev/null || $(PY) -m pip install --quiet torch==2.13.0
	$(PY) -m pip install --quiet -c constraints.txt -r requirements.txt
	$(PY) -m pip install --quiet --no-build-isolation --no-deps -e .
	@$(PY) -c "import autoloop.ops._backend as b; print(b.format_backend_info())"
	@touch $(STAMP)

demo: setup
	$(PY) scripts/demo.py --out $(DEMO_OUT)

test: setup
	AUTOLOOP_STRICT=$(STRICT) $(PY) -m pytest $(if $(filter tests%,$(PYTEST_ARGS)),,tests) -q $(PYTEST_ARGS)

# constraints.txt pins what the suite was tested with; this moves it to the newest releases
# (then run `make test` and commit both): pip install --upgrade, then scripts/freeze_constraints.py
constraints: setup
	$(PY) -m pip install --quiet --upgrade -r requirements.txt
	$(PY) scripts/freeze_constraints.py

bench: setup
	$(PY) scripts/bench.py kernels

clean:
	rm -rf build *.egg-info autoloop/_C*.so $(DEMO_OUT)
