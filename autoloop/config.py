"""Typed configuration: frozen dataclasses loaded from YAML, validated once at the edge.

Every stage declares its own dataclass (``LoopConfig``, ``SyntheticConfig``, ...) with a
docstring per field (written as a ``#:`` comment above it, or in the class docstring).
``load_config(cls, path, overrides)`` builds it from a YAML file, rejecting unknown keys
and wrong types with the full key path and the file name in the message, so that a typo
in a config never silently falls back to a default.

Example::

    cfg = load_config(LoopConfig, "configs/loops.yaml", ["retrieval.min_similarity=0.8"])
    save_config(cfg, run_dir / "config.yaml")
"""

from __future__ import annotations

import dataclasses
import types
import typing
from pathlib import Path
from typing import Any, Iterable, Mapping, TypeVar

import yaml

from autoloop.errors import AutoLoopError

T = TypeVar("T")

__all__ = ["BUILTIN_WEIGHTS", "ConfigError", "REPO_ROOT", "from_dict", "load_config", "merge_mappings", "read_yaml_mapping",
           "resolve_config_path", "to_dict", "save_config", "parse_overrides"]

#: the source checkout the package was installed from (editable install): configs/ lives there
REPO_ROOT = Path(__file__).resolve().parents[1]
#: the model trained here from random weights on generated scenes (weights/README.md): it knows
#: only the generated worlds; for real images use DPVO's published dpvo.pth. Defined here, not in
#: autoloop.model.checkpoint, so that naming it as a default does not load torch.
BUILTIN_WEIGHTS = REPO_ROOT / "weights" / "dpvo_synthetic.pth"


def resolve_config_path(path: str | Path | None) -> Path | None:
    """``path`` as given when it is absolute or exists from the working folder; else, when it
    names a file of the repository (``configs/vo/fast.yaml``), that file: the shipped configs
    then work from any folder."""
    if path is None or Path(path).is_absolute() or Path(path).exists():
        return path
    in_repo = REPO_ROOT / path
    return in_repo if in_repo.exists() else path

# `X | Y` annotations evaluate to types.UnionType (Python >= 3.10, which setup.py requires)
_UNION_ORIGINS = (typing.Union, types.UnionType)


class ConfigError(AutoLoopError, ValueError):
    """A configuration value or key is invalid; the message names the key path and source."""


def _type_name(tp: Any) -> str:
    return getattr(tp, "__name__", None) or str(tp).replace("typing.", "")


def _coerce(value: Any, tp: Any, key: str, source: str) -> Any:
    """Check (and lightly coerce) ``value`` against the annotation ``tp``."""
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    where = f"{source}: key '{key}'"

    if tp is Any:
        return value
    if origin in _UNION_ORIGINS:
        if value is None and type(None) in args:
            return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _coerce(value, arg, key, source)
            except ConfigError as err:
                errors.append(str(err))
        raise ConfigError(f"{where}: expected {_type_name(tp)}, got {value!r}")
    if origin is typing.Literal:
        if value not in args:
            raise ConfigError(f"{where}: expected one of {list(args)}, got {value!r}")
        return value
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, Mapping):
            raise ConfigError(f"{where}: expected a mapping for section {tp.__name__}, got {value!r}")
        return from_dict(tp, value, source=source, prefix=key)
    if origin in (list, tuple):
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{where}: expected a list, got {value!r}")
        if origin is tuple and args and args[-1] is not Ellipsis:
            if len(value) != len(args):
                raise ConfigError(f"{where}: expected {len(args)} values, got {len(value)}")
            items = [_coerce(v, a, f"{key}[{i}]", source) for i, (v, a) in enumerate(zip(value, args))]
        else:
            item_tp = args[0] if args else Any
            items = [_coerce(v, item_tp, f"{key}[{i}]", source) for i, v in enumerate(value)]
        return tuple(items) if origin is tuple else items
    if origin is dict:
        if not isinstance(value, Mapping):
            raise ConfigError(f"{where}: expected a mapping, got {value!r}")
        return dict(value)
    if tp is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true or false, got {value!r}")
        return value
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: expected an integer, got {value!r}")
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{where}: expected a number, got {value!r}")
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string, got {value!r}")
        return value
    if tp is Path:
        if not isinstance(value, (str, Path)):
            raise ConfigError(f"{where}: expected a path, got {value!r}")
        return Path(value)
    return value


def from_dict(cls: type[T], data: Mapping[str, Any], source: str = "<dict>", prefix: str = "") -> T:
    """Build the dataclass ``cls`` from a (nested) mapping; unknown keys are an error."""
    if not dataclasses.is_dataclass(cls):
        raise TypeError(f"{cls!r} is not a dataclass")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = [k for k in data if k not in fields]
    if unknown:
        path = lambda k: f"{prefix}.{k}" if prefix else str(k)  # noqa: E731
        raise ConfigError(
            f"{source}: unknown key(s) {', '.join(repr(path(k)) for k in unknown)}; "
            f"valid keys{' of ' + repr(prefix) if prefix else ''}: {', '.join(sorted(fields))}"
        )
    kwargs = {}
    for name, value in data.items():
        key = f"{prefix}.{name}" if prefix else name
        kwargs[name] = _coerce(value, hints[name], key, source)
    try:
        obj = cls(**kwargs)
    except (TypeError, ValueError) as err:
        if isinstance(err, ConfigError):
            raise
        raise ConfigError(f"{source}{' section ' + repr(prefix) if prefix else ''}: {err}") from err
    return obj


def to_dict(cfg: Any) -> Any:
    """Plain YAML-able structure of a (nested) dataclass config."""
    if dataclasses.is_dataclass(cfg):
        return {f.name: to_dict(getattr(cfg, f.name)) for f in dataclasses.fields(cfg)}
    if isinstance(cfg, (list, tuple)):
        return [to_dict(v) for v in cfg]
    if isinstance(cfg, Path):
        return str(cfg)
    if isinstance(cfg, dict):
        return {k: to_dict(v) for k, v in cfg.items()}
    return cfg


def parse_overrides(overrides: Iterable[str]) -> dict:
    """Turn ``["a.b=3", "c=foo"]`` into a nested dict (values parsed as YAML scalars)."""
    out: dict = {}
    for item in overrides:
        if "=" not in item:
            raise ConfigError(f"override {item!r}: expected KEY=VALUE (e.g. retrieval.top_k=5)")
        key, raw = item.split("=", 1)
        node = out
        parts = key.strip().split(".")
        for part in parts[:-1]:
            node = node.setdefault(part, {})
        node[parts[-1]] = yaml.safe_load(raw)
    return out


def read_yaml_mapping(path: str | Path) -> dict:
    """The top-level mapping of a YAML file (empty file: ``{}``); ConfigError naming the file otherwise."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f"config file {path} does not exist")
    try:
        loaded = yaml.safe_load(path.read_text())
    except yaml.YAMLError as err:
        raise ConfigError(f"{path}: not valid YAML: {err}") from err
    if loaded is None:
        return {}
    if not isinstance(loaded, Mapping):
        raise ConfigError(f"{path}: expected a mapping at the top level, got {type(loaded).__name__}")
    return dict(loaded)


def merge_mappings(base: Mapping, extra: Mapping) -> dict:
    """``base`` updated by ``extra``, recursively for nested mappings (neither is modified)."""
    merged = dict(base)
    for k, v in extra.items():
        if isinstance(v, Mapping) and isinstance(merged.get(k), Mapping):
            merged[k] = merge_mappings(merged[k], v)
        else:
            merged[k] = v
    return merged



def load_config(cls: type[T], path: str | Path | None = None, overrides: Iterable[str] = ()) -> T:
    """Load ``cls`` from a YAML file (or defaults when ``path`` is None) plus ``KEY=VALUE`` overrides."""
    data: dict = {}
    source = "<defaults>"
    if path is not None:
        path = Path(path)
        source = str(path)
        data = read_yaml_mapping(path)
    overrides = list(overrides)
    if overrides:
        data = merge_mappings(data, parse_overrides(overrides))
        source += " + overrides"
    return from_dict(cls, data, source=source)


def save_config(cfg: Any, path: str | Path) -> Path:
    """Write the resolved config as YAML (atomically)."""
    from autoloop.utils.io import atomic_write_text

    return atomic_write_text(path, yaml.safe_dump(to_dict(cfg), sort_keys=False))
