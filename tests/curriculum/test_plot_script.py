"""scripts/plot_curriculum.py writes a PNG of the w_loop trace; the toy it drives."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from autoloop.testing import load_module
from autoloop.curriculum import LinearRamp
from autoloop.curriculum.toy import QuadraticToy, run_toy

SCRIPT = Path(__file__).resolve().parents[2] / "scripts" / "plot_curriculum.py"


def _load_script():
    return load_module(SCRIPT)


def test_script_writes_a_png(tmp_path, capsys):
    out = tmp_path / "sub" / "trace.png"
    code = _load_script().main(["--optimum", "0.4", "0.7", "--steps", "120", "--out", str(out),
                                "--set", "train_every=20", "--set", "gradient_steps=1"])
    assert code == 0
    data = out.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
    captured = capsys.readouterr()
    assert "mean w_loop over the last 500 steps" in captured.out
    assert captured.err.startswith("autoloop backend:")  # every script prints the backend line
    assert not list(out.parent.glob(".*.tmp"))  # the atomic write left nothing behind


def test_package_main_is_what_the_script_runs(tmp_path):
    from autoloop.config import load_config
    from autoloop.curriculum import CurriculumConfig
    from autoloop.curriculum.plot import ToyPlotOptions, main

    cfg = load_config(CurriculumConfig, None, ["train_every=20", "gradient_steps=1"])
    out = main(cfg, ToyPlotOptions(optimum=(0.5,), steps=60, out=tmp_path / "p.png"))
    assert out == tmp_path / "p.png" and out.read_bytes()[:4] == b"\x89PNG"


def test_script_rejects_unknown_config_keys(tmp_path, capsys):
    code = _load_script().main(["--steps", "10", "--out", str(tmp_path / "x.png"), "--set", "nosuchkey=1"])
    err = capsys.readouterr().err
    assert code == 2 and "nosuchkey" in err and err.rstrip().splitlines()[-1].startswith("error:")


def test_toy_loss_is_the_documented_function():
    toy = QuadraticToy(optimum=0.3, offset=0.1, curvature=2.0, noise=0.0, lag=0.5)
    # m_0 = w_0; m_i = 0.5 m_(i-1) + 0.5 w_i
    m, expected = None, []
    for w in (0.9, 0.9, 0.1, 0.5):
        m = w if m is None else 0.5 * m + 0.5 * w
        expected.append(0.1 + 2.0 * (m - 0.3) ** 2)
    assert [toy.loss(w) for w in (0.9, 0.9, 0.1, 0.5)] == pytest.approx(expected)
    with pytest.raises(ValueError, match="lag"):
        QuadraticToy(optimum=0.3, lag=1.0)


def test_run_toy_records_the_weights_used():
    trace = run_toy(LinearRamp(0.0, 1.0), QuadraticToy(optimum=0.5, noise=0.0), steps=10)
    np.testing.assert_allclose(trace["weight"], np.arange(10) / 10)
    np.testing.assert_allclose(trace["loop_loss"], 0.2 + (np.arange(10) / 10 - 0.5) ** 2)
    assert trace["skipped"].sum() == 0
