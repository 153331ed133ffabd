"""VLAD over RootSIFT (the paper's global descriptor): a k-means codebook, residual sums per word."""

from __future__ import annotations

from typing import Sequence

import numpy as np

from autoloop.loops.config import DescriptorConfig
from autoloop.loops.descriptors.base import GlobalDescriptor, kmeans, register_descriptor
from autoloop.loops.features import FrameFeatures, root_sift

__all__ = ["VladSift", "vlad_aggregate"]


def vlad_aggregate(local: np.ndarray, centres: np.ndarray, power: float = 0.5) -> np.ndarray:
    """VLAD with power and intra-normalisation, then global L2 normalisation.

    For each centre c_k the residuals ``x - c_k`` of the local descriptors assigned to it
    (nearest centre) are summed; each component is raised to ``sign(v)|v|^power``; each
    centre's block is L2-normalised (intra-normalisation, Arandjelović & Zisserman 2013,
    which stops bursty visual words from dominating); the whole vector is L2-normalised.

    Args:
        local: ``(N, d)`` float32 local descriptors (RootSIFT here).
        centres: ``(K, d)`` codebook.
        power: power-normalisation exponent.

    Returns:
        ``(K * d,)`` float32 of unit norm, or zeros when ``N == 0``.
    """
    import torch  # small GEMMs: torch's are fast and single-threaded where numpy's BLAS may spin

    k, d = centres.shape
    if local.shape[0] == 0:
        return np.zeros(k * d, np.float32)
    x = torch.from_numpy(np.ascontiguousarray(local, np.float32))
    c = torch.from_numpy(np.ascontiguousarray(centres, np.float32))
    assign = (-2.0 * (x @ c.T) + (c * c).sum(1)[None]).argmin(1)  # |x|^2 is constant per row
    counts = torch.bincount(assign, minlength=k).to(x.dtype)
    residual = torch.zeros(k, d).index_add_(0, assign, x) - counts[:, None] * c  # (K, d)
    if power != 1.0:
        residual = torch.sign(residual) * residual.abs() ** power
    residual = torch.nn.functional.normalize(residual, dim=1)  # zero blocks stay zero
    v = torch.nn.functional.normalize(residual.reshape(-1), dim=0)
    return v.numpy().astype(np.float32, copy=False)


@register_descriptor("vlad-sift")
class VladSift(GlobalDescriptor):
    """VLAD over RootSIFT with a k-means codebook fitted on the dataset itself (no weights).

    ``D = num_clusters * 128`` (4096 for the paper's 32 clusters).
    """

    def __init__(self, cfg: DescriptorConfig):
        super().__init__(cfg)
        self.centres: np.ndarray | None = None

    @property
    def dim(self) -> int:
        return self.cfg.num_clusters * 128

    @property
    def is_fitted(self) -> bool:
        return self.centres is not None

    def fit(self, samples: Sequence[tuple[np.ndarray, FrameFeatures]]) -> None:
        rng = np.random.default_rng(self.cfg.seed)
        chunks = []
        for _, feats in samples:
            if len(feats) == 0:
                continue
            take = min(len(feats), self.cfg.codebook_samples_per_frame)
            idx = np.sort(rng.choice(len(feats), size=take, replace=False))
            chunks.append(root_sift(feats.descriptors[idx]))
        total = sum(len(c) for c in chunks)
        if total < self.cfg.num_clusters:
            raise ValueError(
                f"cannot fit a {self.cfg.num_clusters}-word VLAD codebook: only {total} SIFT descriptors "
                f"in {len(samples)} sampled frames (are the images blank?)"
            )
        self.centres = kmeans(np.concatenate(chunks), self.cfg.num_clusters, self.cfg.kmeans_iterations, self.cfg.seed)

    def state(self) -> dict[str, np.ndarray]:
        if self.centres is None:
            raise RuntimeError("VLAD codebook not fitted")
        return {"centres": self.centres}

    def load_state(self, state: dict[str, np.ndarray]) -> None:
        centres = np.asarray(state["centres"], np.float32)
        if centres.shape != (self.cfg.num_clusters, 128):
            raise ValueError(f"stored VLAD codebook has shape {centres.shape}, expected ({self.cfg.num_clusters}, 128)")
        self.centres = centres

    def describe(self, image: np.ndarray, features: FrameFeatures) -> np.ndarray:
        if self.centres is None:
            raise RuntimeError("VLAD codebook not fitted: call fit() or load_state() first")
        return vlad_aggregate(root_sift(features.descriptors), self.centres, self.cfg.power)
