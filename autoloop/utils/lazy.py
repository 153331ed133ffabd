"""Lazy package exports: a package names its public objects, and each is imported on first use.

``import autoloop`` (or ``autoloop.data``, ...) then costs nothing: torch, OpenCV and the
compiled extension load only when a name that needs them is touched. Every package with such
exports uses this one helper::

    __getattr__, __dir__, __all__ = lazy_exports(__name__, {
        "TartanAirSequence": "autoloop.data.tartanair",            # same name in that module
        "generate_synthetic": ("autoloop.data.synthetic", "generate"),  # exported under another name
    })
"""

from __future__ import annotations

import importlib
import sys
from typing import Callable, Mapping, Union

__all__ = ["lazy_exports"]

Target = Union[str, tuple]


def lazy_exports(package: str, table: Mapping[str, Target], extra: tuple[str, ...] = ()
                 ) -> tuple[Callable[[str], object], Callable[[], list[str]], list[str]]:
    """Module ``__getattr__``, ``__dir__`` and ``__all__`` for ``package``.

    Args:
        package: the package's ``__name__``.
        table: public name -> defining module, or ``(module, attribute)`` when the attribute
            has another name there.
        extra: names defined eagerly in the package itself, listed in ``__all__`` too.

    Returns:
        ``(__getattr__, __dir__, __all__)``; a resolved name is cached in the package's globals,
        so the import runs once.
    """
    targets = {name: (t, name) if isinstance(t, str) else tuple(t) for name, t in table.items()}
    names = sorted(set(targets) | set(extra))

    def __getattr__(name: str):
        if name not in targets:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        module, attribute = targets[name]
        value = getattr(importlib.import_module(module), attribute)
        setattr(sys.modules[package], name, value)
        return value

    def __dir__() -> list[str]:
        return list(names)

    return __getattr__, __dir__, names
