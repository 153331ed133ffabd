"""The interface of a global image descriptor, its registry, and the k-means both built-ins use.

A backend turns one frame (its image and its SIFT features) into one L2-normalised vector,
so that revisits are found by cosine similarity (a dot product). Backends that learn
something from the data (a VLAD codebook, NetVLAD centres) do it in ``fit`` on frames
sampled over the whole dataset; their state is a dict of arrays that the database stores,
so a run can be reproduced and resumed with the very same codebook.

Adding a backend::

    @register_descriptor("my-desc")          # or list it in BUILTIN_DESCRIPTORS below
    class MyDescriptor(GlobalDescriptor):
        def fit(self, samples): ...
        def state(self): ...
        def load_state(self, state): ...
        def describe(self, image, features): ...

and select it with ``descriptor.backend: my-desc`` (extend the ``Literal`` in the config).
"""

from __future__ import annotations

import abc
import importlib
from typing import Callable, ClassVar, Sequence

import numpy as np

from autoloop.loops.config import DescriptorConfig
from autoloop.loops.features import FrameFeatures

__all__ = [
    "BUILTIN_DESCRIPTORS",
    "GlobalDescriptor",
    "register_descriptor",
    "create_descriptor",
    "available_descriptors",
    "kmeans",
]

#: the shipped backends: name -> the module that defines (and registers) it, imported on first
#: use, so vlad-sift never loads torch and no backend module is imported by this one
BUILTIN_DESCRIPTORS = {
    "vlad-sift": "autoloop.loops.descriptors.vlad",
    "netvlad": "autoloop.loops.descriptors.netvlad",
}

_REGISTRY: dict[str, type["GlobalDescriptor"]] = {}


def register_descriptor(name: str) -> Callable[[type], type]:
    """Class decorator: make a ``GlobalDescriptor`` subclass selectable as ``name``."""

    def wrap(cls: type) -> type:
        cls.name = name
        _REGISTRY[name] = cls
        return cls

    return wrap


def available_descriptors() -> list[str]:
    return sorted(set(_REGISTRY) | set(BUILTIN_DESCRIPTORS))


def create_descriptor(cfg: DescriptorConfig) -> "GlobalDescriptor":
    """The backend named by ``cfg.backend`` (checks its requirements, e.g. weights)."""
    if cfg.backend not in _REGISTRY and cfg.backend in BUILTIN_DESCRIPTORS:
        importlib.import_module(BUILTIN_DESCRIPTORS[cfg.backend])  # the module registers the backend
    if cfg.backend not in _REGISTRY:
        raise ValueError(f"unknown descriptor backend {cfg.backend!r}; available: {', '.join(available_descriptors())}")
    return _REGISTRY[cfg.backend](cfg)


class GlobalDescriptor(abc.ABC):
    """One L2-normalised vector per frame.

    Args:
        cfg: the ``descriptor`` section of the config.
    """

    name: ClassVar[str] = "base"

    def __init__(self, cfg: DescriptorConfig):
        self.cfg = cfg

    @property
    @abc.abstractmethod
    def dim(self) -> int:
        """Length D of the descriptor."""

    @property
    @abc.abstractmethod
    def is_fitted(self) -> bool:
        """Whether ``describe`` can run (codebook fitted or loaded)."""

    @abc.abstractmethod
    def fit(self, samples: Sequence[tuple[np.ndarray, FrameFeatures]]) -> None:
        """Learn the backend's state from sampled frames ``(image, features)``."""

    @abc.abstractmethod
    def state(self) -> dict[str, np.ndarray]:
        """Arrays that, with the config, fully determine ``describe`` (stored in the database)."""

    @abc.abstractmethod
    def load_state(self, state: dict[str, np.ndarray]) -> None:
        """Restore what ``state`` returned."""

    @abc.abstractmethod
    def describe(self, image: np.ndarray, features: FrameFeatures) -> np.ndarray:
        """``(D,)`` float32 unit-norm descriptor of one frame (all zeros if it has no content)."""

    def describe_batch(self, images: Sequence[np.ndarray], features: Sequence[FrameFeatures]) -> np.ndarray:
        """``(B, D)`` float32 descriptors of several frames."""
        out = np.zeros((len(features), self.dim), np.float32)
        for b, (image, feats) in enumerate(zip(images, features)):
            out[b] = self.describe(image, feats)
        return out

    def close(self) -> None:
        """Release resources (models, threads)."""


def kmeans(points: np.ndarray, k: int, iterations: int, seed: int) -> np.ndarray:
    """Seeded k-means (k-means++ initialisation, then Lloyd iterations) in float64.

    Args:
        points: ``(M, D)`` samples, M >= k.
        k: number of centres.
        iterations: Lloyd iterations.
        seed: RNG seed.

    Returns:
        ``(k, D)`` float32 centres. An empty cluster is re-seeded with the point farthest
        from its centre, so every centre is used.
    """
    import torch

    x_np = np.asarray(points, dtype=np.float64)
    if x_np.ndim != 2 or x_np.shape[0] < k:
        raise ValueError(f"k-means needs at least k={k} samples of shape (M, D), got {x_np.shape}")
    rng = np.random.default_rng(seed)
    x = torch.from_numpy(x_np)
    sq = (x * x).sum(1)

    def sqdist(c: torch.Tensor) -> torch.Tensor:  # (M, len(c))
        return (sq[:, None] - 2.0 * x @ c.T + (c * c).sum(1)[None]).clamp_min(0.0)

    centres = torch.empty(k, x.shape[1], dtype=torch.float64)
    centres[0] = x[int(rng.integers(x.shape[0]))]
    d2 = sqdist(centres[:1])[:, 0]
    for c in range(1, k):
        total = float(d2.sum())
        idx = int(rng.choice(x.shape[0], p=(d2 / total).numpy())) if total > 0 else int(rng.integers(x.shape[0]))
        centres[c] = x[idx]
        d2 = torch.minimum(d2, sqdist(centres[c:c + 1])[:, 0])
    for _ in range(iterations):
        dist = sqdist(centres)
        assign = dist.argmin(1)
        counts = torch.bincount(assign, minlength=k)
        sums = torch.zeros_like(centres).index_add_(0, assign, x)
        new = centres.clone()
        used = counts > 0
        new[used] = sums[used] / counts[used, None].to(x.dtype)
        if not bool(used.all()):
            own = dist.gather(1, assign[:, None])[:, 0].numpy()
            far = np.argsort(-own, kind="stable")[: int((~used).sum())]
            new[~used] = x[torch.from_numpy(far)]
        converged = torch.allclose(new, centres)
        centres = new
        if converged:
            break
    return centres.numpy().astype(np.float32)
