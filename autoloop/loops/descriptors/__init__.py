"""Global image descriptors for retrieval, behind one plug-in interface (``base``).

``vlad`` is the paper's VLAD over RootSIFT; ``netvlad`` a NetVLAD layer over EfficientNet-B0
(``efficientnet``). ``create_descriptor(cfg.descriptor)`` builds the backend the config names.
"""

from __future__ import annotations

from autoloop.utils.lazy import lazy_exports

__getattr__, __dir__, __all__ = lazy_exports(__name__, {
    "BUILTIN_DESCRIPTORS": "autoloop.loops.descriptors.base",
    "GlobalDescriptor": "autoloop.loops.descriptors.base",
    "available_descriptors": "autoloop.loops.descriptors.base",
    "create_descriptor": "autoloop.loops.descriptors.base",
    "kmeans": "autoloop.loops.descriptors.base",
    "register_descriptor": "autoloop.loops.descriptors.base",
    "VladSift": "autoloop.loops.descriptors.vlad",
    "vlad_aggregate": "autoloop.loops.descriptors.vlad",
    "NetVladEfficientNet": "autoloop.loops.descriptors.netvlad",
})
