"""The suite's own rules (tests/conftest.py): strict mode fails skips and empty runs, --device cuda
needs a GPU, every run ends with one summary line. Each case runs pytest in a subprocess."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

REPO = Path(__file__).resolve().parents[1]
KERNEL_TESTS = "tests/ops/test_neighbors.py"  # small, and its kernel tests need autoloop._C
ONE_KERNEL_TEST = ("-k", "opcheck")  # test_opcheck: marked as needing the extension


def run_pytest(*args, quiet=True, cwd=REPO, **env):
    full_env = {k: v for k, v in os.environ.items() if k not in ("CI", "AUTOLOOP_STRICT", "AUTOLOOP_DISABLE_EXT")}
    full_env.update(env)
    proc = subprocess.run([sys.executable, "-m", "pytest", *(["-q"] if quiet else []), "-p", "no:cacheprovider", *args],
                          cwd=cwd, env=full_env, capture_output=True, text=True, timeout=300)
    return proc.returncode, proc.stdout + proc.stderr


def last_line(output: str) -> str:
    return [line for line in output.splitlines() if line.strip()][-1]


@pytest.mark.parametrize("strict_env", [{"CI": "true"}, {"AUTOLOOP_STRICT": "1"}])
def test_strict_mode_fails_kernel_tests_without_the_extension(strict_env):
    code, out = run_pytest(KERNEL_TESTS, *ONE_KERNEL_TEST, AUTOLOOP_DISABLE_EXT="1", **strict_env)
    assert code == 1, out
    assert "skipped in strict mode" in out and "autoloop._C is not built" in out
    line = last_line(out)
    assert line.startswith("autoloop tests: extension NOT loaded (disabled by AUTOLOOP_DISABLE_EXT)"), line
    assert "CUDA run: no" in line and "failed by strict mode" in line and line.endswith("strict")


def test_developer_mode_may_skip_but_says_so():
    code, out = run_pytest(KERNEL_TESTS, *ONE_KERNEL_TEST, quiet=False, AUTOLOOP_DISABLE_EXT="1")
    assert code == 0, out
    assert "kernel tests will be skipped (a developer run" in out  # the header says it up front
    line = last_line(out)
    assert line.startswith("autoloop tests: extension NOT loaded"), line
    assert "skipped (" in line and "x autoloop._C is not built" in line and "developer mode" in line
    assert "CI and `make test` fail instead" in line


def test_strict_run_with_the_extension_reports_it():
    code, out = run_pytest(KERNEL_TESTS, *ONE_KERNEL_TEST, CI="true")
    assert code == 0, out
    line = last_line(out)
    assert line.startswith("autoloop tests: extension loaded") and "; 0 skipped;" in line, line


def test_no_collected_test_is_a_failure_in_strict_mode():
    code, out = run_pytest(KERNEL_TESTS, "-k", "no_test_has_this_name", AUTOLOOP_STRICT="1")
    assert code == 1, out  # not 0, and not pytest's 5 that a careless wrapper could treat as success
    code, _ = run_pytest(KERNEL_TESTS, "-k", "no_test_has_this_name")
    assert code == 5


def test_a_module_skipped_at_import_fails_in_strict_mode(tmp_path):
    # this suite's conftest loaded as a plugin over a throw-away test folder
    (tmp_path / "test_optional.py").write_text("import pytest\npytest.importorskip('no_such_module_xyz')\n"
                                                "def test_never():\n    pass\n")
    (tmp_path / "test_fine.py").write_text("def test_fine():\n    pass\n")
    plugin = ("-p", "conftest", "--rootdir", str(tmp_path), str(tmp_path))
    tests_dir = str(REPO / "tests")
    code, out = run_pytest(*plugin, cwd=tmp_path, PYTHONPATH=tests_dir)
    assert code == 0 and "1 skipped" in last_line(out), out
    code, out = run_pytest(*plugin, cwd=tmp_path, PYTHONPATH=tests_dir, CI="true")
    assert code == 1 and "module skipped in strict mode" in out and "failed by strict mode" in last_line(out), out


@pytest.mark.parametrize("choice", ["cuda"])  # "all" takes the same path in conftest.pytest_configure
def test_device_cuda_without_a_gpu_is_an_error(choice):
    code, out = run_pytest(KERNEL_TESTS, *ONE_KERNEL_TEST, "--device", choice)
    if torch.cuda.is_available():
        assert code == 0 and "CUDA run: yes" in last_line(out), out
    else:
        assert code == 4, out  # pytest's usage error
        assert f"--device {choice}: no CUDA device is visible" in out


def test_the_suite_reads_no_file_outside_the_repository():
    # the reference folder beside the project is absent on a user's clone: no test may name it
    offenders = []
    for path in (REPO / "tests").rglob("*.py"):
        if path.name == Path(__file__).name:
            continue
        text = path.read_text()
        if "AUTOLOOP_SHARED" in text or '"../shared' in text or "parent / \"shared\"" in text:
            offenders.append(str(path.relative_to(REPO)))
    assert offenders == [], offenders
