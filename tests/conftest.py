"""Shared fixtures and the suite's rules: devices, seeds, the fixture folder, strict mode, the summary line.

* ``--device cpu|cuda|all`` (default cpu) parametrises every test that takes the ``device``
  fixture. ``cuda`` or ``all`` without a visible GPU is a usage error, never a silent CPU run.
* Strict mode (``CI=true`` or ``AUTOLOOP_STRICT=1``; ``make test`` and ``.ci/run`` set it):
  a skipped test (or a test module skipped at import) is a failure, so a missing ``autoloop._C``
  fails every kernel test instead of skipping it; a run that collects no test fails too.
  Outside strict mode a developer may run without the extension; the header and the summary
  line say so.
* Every run ends with one ``autoloop tests:`` line: extension loaded or not, CUDA run or not,
  how many tests were skipped and why.
* Data files live in ``tests/fixtures/`` (provenance in its README.md); nothing outside the
  repository is read.
"""

from __future__ import annotations

import collections
import os
from pathlib import Path

# Idle OpenMP threads sleep instead of spinning: on a loaded 2-core machine (CI, or several
# test processes) spinning threads stall every parallel op by up to ~100 ms. Must be set
# before torch loads its OpenMP runtime.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import pytest  # noqa: E402
import torch  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
FIXTURES = REPO / "tests" / "fixtures"

_TRUE = ("1", "true", "yes", "on")
_STRICT = [False]  # set in pytest_configure; read by hooks that get no config
_STRICT_SKIPS: list[str] = []  # tests and modules that strict mode turned from skipped into failed


def strict_mode() -> bool:
    """True under CI (``CI=true``) or ``AUTOLOOP_STRICT=1``: skips fail and zero collected tests fail."""
    return (os.environ.get("AUTOLOOP_STRICT", "").lower() in _TRUE) or (os.environ.get("CI", "").lower() in _TRUE)


def pytest_addoption(parser):
    parser.addoption("--device", default="cpu", choices=["cpu", "cuda", "all"],
                     help="devices to run device-parametrised tests on (default: cpu); "
                          "cuda/all without a visible GPU is an error")


def pytest_configure(config):
    choice = config.getoption("--device")
    if choice in ("cuda", "all") and not torch.cuda.is_available():
        raise pytest.UsageError(
            f"--device {choice}: no CUDA device is visible to torch {torch.__version__} "
            f"(torch.version.cuda={torch.version.cuda}); refusing to run the CUDA tests on CPU"
        )
    config._autoloop_strict = _STRICT[0] = strict_mode()


def _backend() -> dict:
    from autoloop.ops._backend import backend_info

    return backend_info()


def pytest_report_header(config):
    info = _backend()
    lines = [f"autoloop: strict mode {'ON (skips fail)' if config._autoloop_strict else 'off'}; "
             f"devices {', '.join(_devices(config))}"]
    if info["extension_loaded"]:
        lines.append("autoloop: extension autoloop._C loaded"
                     + (" with its CUDA half" if info["cuda_kernels"] else " (CPU kernels only)"))
    else:
        lines.append(f"autoloop: extension autoloop._C NOT loaded ({info['extension_error']}): "
                     + ("every kernel test will FAIL" if config._autoloop_strict else
                        "kernel tests will be skipped (a developer run; CI and `make test` fail instead)"))
    return lines


def _devices(config) -> list[str]:
    choice = config.getoption("--device")
    return {"cpu": ["cpu"], "cuda": ["cuda"], "all": ["cpu", "cuda"]}[choice]


def pytest_generate_tests(metafunc):
    if "device" in metafunc.fixturenames:
        metafunc.parametrize("device", _devices(metafunc.config))


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item, call):
    outcome = yield
    report = outcome.get_result()
    if report.skipped and not hasattr(report, "wasxfail") and item.config._autoloop_strict:
        reason = _skip_reason(report)
        report.outcome = "failed"
        report.longrepr = (f"skipped in strict mode (CI / AUTOLOOP_STRICT=1), which counts as a failure: {reason}\n"
                           "Build the extension (see the README: 'When the extension does not build') or run "
                           "outside strict mode: .venv/bin/python -m pytest tests")
        report._autoloop_strict_skip = reason
        _STRICT_SKIPS.append(report.nodeid)


@pytest.hookimpl(tryfirst=True)
def pytest_collectreport(report):
    # a whole module skipped at import (pytest.importorskip, a module-level skip) is a skip too
    if report.skipped and _STRICT[0]:
        reason = _skip_reason(report)
        report.outcome = "failed"
        report.longrepr = f"module skipped in strict mode (CI / AUTOLOOP_STRICT=1), which counts as a failure: {reason}"
        report._autoloop_strict_skip = reason
        _STRICT_SKIPS.append(report.nodeid)


def _skip_reason(report) -> str:
    if isinstance(report.longrepr, tuple):
        return str(report.longrepr[2]).removeprefix("Skipped: ")
    return str(report.longrepr)


def pytest_terminal_summary(terminalreporter, exitstatus, config):
    stats = terminalreporter.stats
    skipped = [r for r in stats.get("skipped", []) if not hasattr(r, "wasxfail")]
    strict_skips = [r._autoloop_strict_skip for key in ("failed", "error") for r in stats.get(key, [])
                    if hasattr(r, "_autoloop_strict_skip")]
    reasons = collections.Counter([_skip_reason(r) for r in skipped] + [str(s) for s in strict_skips])
    info = _backend()
    ext = ("extension loaded" + (" (CPU+CUDA kernels)" if info["cuda_kernels"] else " (CPU kernels)")
           if info["extension_loaded"] else f"extension NOT loaded ({info['extension_error']})")
    cuda = "CUDA run: yes" if "cuda" in _devices(config) else "CUDA run: no"
    count = len(skipped) + len(strict_skips)
    why = "; ".join(f"{n}x {reason}" for reason, n in reasons.most_common(4)) if count else ""
    skip = f"{count} skipped" + (f" ({why})" if why else "")
    if strict_skips:
        skip += f", {len(strict_skips)} of them failed by strict mode"
    mode = "strict" if config._autoloop_strict else "developer mode (skips allowed; CI and `make test` fail instead)"
    # written last of all (pytest_unconfigure), after pytest's own summary and counts
    config._autoloop_summary = (f"autoloop tests: {ext}; {cuda}; {skip}; {mode}",
                                bool(count) or not info["extension_loaded"])


def pytest_unconfigure(config):
    summary = getattr(config, "_autoloop_summary", None)
    reporter = config.pluginmanager.get_plugin("terminalreporter")
    if summary and reporter is not None:
        reporter.write_line(summary[0], bold=True, red=summary[1])


def pytest_sessionfinish(session, exitstatus):
    if not getattr(session.config, "_autoloop_strict", False) or exitstatus not in (0, 5):
        return
    if session.testscollected == 0 or _STRICT_SKIPS:
        session.exitstatus = 1  # strict: "no tests collected" or any skip is a failure, never a green CI


@pytest.fixture(autouse=True)
def _seed_everything():
    torch.manual_seed(0)
    yield


@pytest.fixture(scope="session")
def fixtures_dir() -> Path:
    """``tests/fixtures``: the data files the tests read (provenance in its README.md)."""
    return FIXTURES


@pytest.fixture(scope="session")
def shared_dir(fixtures_dir) -> Path:
    """Old name of :func:`fixtures_dir` (same layout as the project's reference folder); use ``fixtures_dir``."""
    return fixtures_dir


@pytest.fixture(scope="session")
def reference_fixture(fixtures_dir):
    """The tensors of ``tests/fixtures/reference/dpvo_reference.pt`` (upstream DPVO's own outputs)."""
    return torch.load(fixtures_dir / "reference" / "dpvo_reference.pt", map_location="cpu", weights_only=True)
