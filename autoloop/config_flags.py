"""Command-line flags generated from a config dataclass: one ``--field-name`` per field.

A script that exposes a config's fields as flags builds them here instead of keeping its own
table, so a new field is a new flag and its help is the field's ``#:`` comment::

    names = add_field_flags(parser, SyntheticConfig, aliases={"trajectory_file": ["--trajectory"]})
    args = parser.parse_args()
    cfg = load_config(SyntheticConfig, args.config, args.overrides + flag_overrides(args, names))

Flags only collect ``KEY=VALUE`` overrides; :func:`autoloop.config.load_config` still checks
every value, so a flag and ``--set`` are validated alike.
"""

from __future__ import annotations

import argparse
import dataclasses
import inspect
import json
import re
import typing
from pathlib import Path
from typing import Iterable, Mapping

from autoloop.config import _UNION_ORIGINS

__all__ = ["field_docs", "add_field_flags", "flag_overrides"]

_FIELD_LINE = re.compile(r"^\s+(\w+)\s*:")


def field_docs(cls: type) -> dict[str, str]:
    """The ``#:`` comment lines above each field of the dataclass ``cls``, joined, by field name."""
    docs: dict[str, str] = {}
    pending: list[str] = []
    for line in inspect.getsource(cls).splitlines():
        stripped = line.strip()
        if stripped.startswith("#:"):
            pending.append(stripped[2:].strip())
            continue
        match = _FIELD_LINE.match(line)
        if match and pending:
            docs[match.group(1)] = " ".join(pending)
        pending = []
    return docs


def _scalar(tp):
    """``(python type, choices)`` of a flag for the annotation ``tp`` (Optional unwrapped)."""
    if typing.get_origin(tp) in _UNION_ORIGINS:
        options = [a for a in typing.get_args(tp) if a is not type(None)]
        if len(options) == 1:
            tp = options[0]
    if typing.get_origin(tp) is typing.Literal:
        choices = typing.get_args(tp)
        return type(choices[0]), list(choices)
    if tp in (int, float, str, bool):
        return tp, None
    if tp is Path:
        return str, None
    return None, None


def add_field_flags(parser: argparse.ArgumentParser, cls: type, aliases: Mapping[str, Iterable[str]] = (),
                    skip: Iterable[str] = ()) -> list[str]:
    """Add ``--field-name`` for every scalar field of ``cls`` (``--x`` / ``--no-x`` for a bool).

    Args:
        parser: where the flags go (into a group titled after ``cls``).
        cls: the config dataclass.
        aliases: field -> extra option strings (e.g. ``{"trajectory_file": ["--trajectory"]}``).
        skip: fields not offered as flags.

    Returns:
        The field names given a flag (pass them to :func:`flag_overrides`).
    """
    hints = typing.get_type_hints(cls)
    docs = field_docs(cls)
    aliases = dict(aliases)
    group = parser.add_argument_group(f"{cls.__name__} fields (override the config file)")
    names = []
    for f in dataclasses.fields(cls):
        kind, choices = _scalar(hints[f.name])
        if kind is None or f.name in set(skip):
            continue
        flags = ["--" + f.name.replace("_", "-"), *aliases.get(f.name, ())]
        help_text = (docs.get(f.name, "") + f" (default: {f.default!r})").replace("%", "%%").strip()
        if kind is bool:
            group.add_argument(*flags, dest=f.name, action=argparse.BooleanOptionalAction, default=None, help=help_text)
        else:
            # choices are shown, not enforced here: load_config rejects a bad value naming the key
            metavar = "{" + ",".join(map(str, choices)) + "}" if choices else None
            group.add_argument(*flags, dest=f.name, type=kind, metavar=metavar, default=None, help=help_text)
        names.append(f.name)
    return names


def flag_overrides(args: argparse.Namespace, names: Iterable[str]) -> list[str]:
    """``KEY=VALUE`` overrides (values as YAML/JSON) for the flags of ``names`` that were given."""
    out = []
    for name in names:
        value = getattr(args, name)
        if value is not None:
            out.append(f"{name}={json.dumps(value)}")
    return out
