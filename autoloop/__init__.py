"""AutoLoop: loop-closure-aware fine-tuning of DPVO with an RL-controlled loop-loss weight.

Nothing heavy happens at import: submodules (and the compiled extension) load on first use.

    >>> import autoloop
    >>> autoloop.backend_info()["extension_loaded"] in (True, False)
    True
"""

from __future__ import annotations

from autoloop.utils.lazy import lazy_exports
from autoloop.version import __version__

# public name -> module that defines it (imported on first use)
_LAZY = {
    "SE3": "autoloop.geometry",
    "Sim3": "autoloop.geometry",
    "SO3": "autoloop.geometry",
    "backend_info": "autoloop.ops._backend",
    "load_config": "autoloop.config",
    "load_model": "autoloop.model.checkpoint",
    "AutoLoopNet": "autoloop.model.network",
}

__getattr__, __dir__, __all__ = lazy_exports(__name__, _LAZY, extra=("__version__",))
