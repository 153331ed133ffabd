"""Flags generated from a config dataclass (autoloop/config_flags.py): every field, typed, documented."""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path
from typing import Literal, Optional

import pytest

from autoloop.config import ConfigError, load_config
from autoloop.config_flags import add_field_flags, field_docs, flag_overrides


@dataclasses.dataclass(frozen=True)
class Example:
    """A config with one field of each kind."""

    #: how many
    #: (two lines of documentation)
    count: int = 3
    #: a ratio, 50 % by default
    ratio: Optional[float] = None
    #: one of two
    mode: Literal["a", "b"] = "a"
    #: a file
    source: Optional[Path] = None
    #: on or off
    enabled: bool = False
    undocumented: str = "x"


def _parse(argv, **kwargs):
    parser = argparse.ArgumentParser()
    names = add_field_flags(parser, Example, **kwargs)
    return names, parser.parse_args(argv)


def test_field_docs_are_the_comments_above_each_field():
    docs = field_docs(Example)
    assert docs["count"] == "how many (two lines of documentation)"
    assert docs["enabled"] == "on or off" and "undocumented" not in docs


def test_given_flags_become_overrides_that_load_config_checks():
    names, args = _parse(["--count", "5", "--ratio", "0.25", "--mode", "b", "--src", "/tmp/f", "--enabled"],
                         aliases={"source": ["--src"]})
    assert names == ["count", "ratio", "mode", "source", "enabled", "undocumented"]
    cfg = load_config(Example, None, flag_overrides(args, names))
    assert cfg == Example(count=5, ratio=0.25, mode="b", source=Path("/tmp/f"), enabled=True)
    names, args = _parse(["--no-enabled"])
    assert flag_overrides(args, names) == ["enabled=false"]
    assert flag_overrides(_parse([])[1], names) == []  # nothing given: the config file's values stand


def test_a_bad_value_is_refused_by_the_config_naming_the_key():
    names, args = _parse(["--mode", "c"])
    with pytest.raises(ConfigError, match="mode"):
        load_config(Example, None, flag_overrides(args, names))


def test_skip_and_help():
    parser = argparse.ArgumentParser()
    add_field_flags(parser, Example, skip=["source"])
    text = parser.format_help()
    assert "--source" not in text and "a ratio, 50 % by default (default: None)" in text and "{a,b}" in text
