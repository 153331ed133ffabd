"""The YAML config loader: types, nesting, unknown keys, overrides, round trip."""

from dataclasses import dataclass, field
from typing import Literal, Optional

import pytest

from autoloop.config import ConfigError, from_dict, load_config, save_config


@dataclass(frozen=True)
class Inner:
    #: a threshold
    threshold: float = 0.75
    #: a count
    count: int = 3


@dataclass(frozen=True)
class Outer:
    #: the method
    method: Literal["a", "b"] = "a"
    #: optional name
    name: Optional[str] = None
    #: nested section
    inner: Inner = field(default_factory=Inner)


def test_defaults_and_nesting(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text("method: b\ninner:\n  threshold: 1\n")
    cfg = load_config(Outer, path)
    assert cfg == Outer(method="b", inner=Inner(threshold=1.0))
    assert isinstance(cfg.inner.threshold, float)


def test_unknown_key_names_path_and_file(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text("inner:\n  treshold: 1\n")
    with pytest.raises(ConfigError) as err:
        load_config(Outer, path)
    assert "inner.treshold" in str(err.value) and str(path) in str(err.value)


@pytest.mark.parametrize("data, message", [
    ({"method": "c"}, "expected one of"),
    ({"inner": {"count": 1.5}}, "inner.count"),
    ({"inner": {"count": True}}, "expected an integer"),
    ({"inner": 3}, "expected a mapping"),
])
def test_type_errors(data, message):
    with pytest.raises(ConfigError, match=message):
        from_dict(Outer, data)


def test_overrides_and_round_trip(tmp_path):
    cfg = load_config(Outer, None, ["inner.count=7", "name=x"])
    assert cfg.inner.count == 7 and cfg.name == "x"
    out = save_config(cfg, tmp_path / "run" / "config.yaml")
    assert load_config(Outer, out) == cfg
    with pytest.raises(ConfigError, match="KEY=VALUE"):
        load_config(Outer, None, ["oops"])


def test_missing_file_and_bad_yaml(tmp_path):
    with pytest.raises(ConfigError, match="does not exist"):
        load_config(Outer, tmp_path / "nope.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("a: [1, 2\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_config(Outer, bad)


def test_demo_defaults_need_no_torch():
    """The demo's config (its default weights: the built-in model) is built without loading torch,
    so ``make demo --help`` and a bad flag answer at once."""
    import subprocess
    import sys

    code = ("import sys, autoloop.apps.demo as demo; cfg = demo.DemoConfig(); "
            "print(cfg.weights.name, 'torch' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.split() == ["dpvo_synthetic.pth", "False"]
