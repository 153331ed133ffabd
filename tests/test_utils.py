"""The shared utilities: the scripts' CLI set-up, lazy package exports, fault injection."""

from __future__ import annotations

import os
import signal
import subprocess
import sys

import pytest

from autoloop.config import ConfigError
from autoloop.utils.cli import EXIT_BAD_INPUT, EXIT_INTERRUPTED, add_config_arguments, make_parser, run_cli


def test_run_cli_prints_the_backend_line_then_maps_errors(capsys):
    def bad_input():
        raise ConfigError("configs/x.yaml: key 'a.b': expected a number, got 'x'")

    assert run_cli(bad_input) == EXIT_BAD_INPUT
    err = capsys.readouterr().err.splitlines()
    assert err[0].startswith("autoloop backend:")
    assert err[-1] == "error: configs/x.yaml: key 'a.b': expected a number, got 'x'"

    def interrupted():
        raise KeyboardInterrupt

    assert run_cli(interrupted, backend=False, interrupted_message="stopped; rerun to resume") == EXIT_INTERRUPTED
    assert capsys.readouterr().err.strip() == "stopped; rerun to resume"
    assert run_cli(lambda: None, backend=False) == 0 and run_cli(lambda: 3, backend=False) == 3

    def bug():
        raise ZeroDivisionError("a bug is not bad input")

    with pytest.raises(ZeroDivisionError):  # bugs keep their traceback
        run_cli(bug, backend=False)


def test_config_arguments_are_repeatable():
    parser = make_parser("doc")
    add_config_arguments(parser)
    args = parser.parse_args(["--config", "c.yaml", "--set", "a=1", "--set", "b.c=2"])
    assert str(args.config) == "c.yaml" and args.overrides == ["a=1", "b.c=2"]


def test_packages_import_nothing_heavy_and_name_unknown_attributes():
    code = ("import sys, autoloop, autoloop.data, autoloop.loops, autoloop.model\n"
            "heavy = [m for m in ('torch', 'cv2', 'numpy') if m in sys.modules]\n"
            "print(heavy)\n"
            "print(autoloop.loops.build_loop_database.__module__, autoloop.data.generate_synthetic.__name__)\n"
            "try:\n    autoloop.data.nope\nexcept AttributeError as e:\n    print(e)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120).stdout.splitlines()
    assert out[0] == "[]"  # importing the packages loads neither torch, OpenCV nor numpy
    assert out[1] == "autoloop.loops.build generate"  # renamed exports resolve to the right objects
    assert out[2] == "module 'autoloop.data' has no attribute 'nope'"


def test_fault_point_kills_only_where_asked():
    code = ("from autoloop.utils.faults import fault_point\n"
            "for k in range(1, 6):\n"
            "    fault_point('demo.step', 'seq', k)\n"
            "    print(k, flush=True)\n")

    def run(spec):
        env = {**os.environ, "AUTOLOOP_FAULT": spec} if spec else {k: v for k, v in os.environ.items()
                                                                  if k != "AUTOLOOP_FAULT"}
        return subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=60)

    killed = run("demo.step:seq:3")
    assert killed.returncode == -signal.SIGKILL and killed.stdout.split() == ["1", "2"]
    assert run("demo.step:*:5").stdout.split() == ["1", "2", "3", "4"]
    for spec in ("demo.step:other:1", "other.point:seq:1", None):
        done = run(spec)
        assert done.returncode == 0 and done.stdout.split() == ["1", "2", "3", "4", "5"]
    assert "expected POINT:KEY:COUNT" in run("demo.step:seq:x").stderr
