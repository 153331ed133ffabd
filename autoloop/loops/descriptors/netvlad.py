"""NetVLAD (Arandjelović et al. 2016) over an EfficientNet-B0 feature map: the paper's backend.

The backbone weights come from a file the user names (a torchvision-format ImageNet state
dict). The NetVLAD layer comes from an optional state dict; without one, its centres are
the k-means centres of the backbone's (L2-normalised) local features on frames sampled
from the dataset, and the soft assignment is initialised as in the NetVLAD paper:
``w_k = 2 alpha c_k``, ``b_k = -alpha |c_k|^2``, i.e. ``softmax_k(-alpha |x - c_k|^2)``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np
import torch
from torch import nn

from autoloop.loops.config import DescriptorConfig
from autoloop.loops.descriptors.base import GlobalDescriptor, kmeans, register_descriptor
from autoloop.loops.descriptors.efficientnet import EfficientNetB0, stage_channels
from autoloop.loops.features import FrameFeatures

__all__ = ["NetVLADLayer", "NetVladEfficientNet", "load_backbone_weights"]

_IMAGENET_MEAN = (0.485, 0.456, 0.406)
_IMAGENET_STD = (0.229, 0.224, 0.225)


class NetVLADLayer(nn.Module):
    """Soft-assignment VLAD pooling of a ``(B, D, H, W)`` map into ``(B, K * D)`` unit vectors."""

    def __init__(self, num_clusters: int, dim: int):
        super().__init__()
        self.centroids = nn.Parameter(torch.zeros(num_clusters, dim))
        self.assignment = nn.Conv2d(dim, num_clusters, 1, bias=True)

    @torch.no_grad()
    def init_from_centres(self, centres: torch.Tensor, alpha: float) -> None:
        self.centroids.copy_(centres)
        self.assignment.weight.copy_((2.0 * alpha * centres)[:, :, None, None])
        self.assignment.bias.copy_(-alpha * (centres * centres).sum(1))

    def forward(self, fmap: torch.Tensor) -> torch.Tensor:
        x = nn.functional.normalize(fmap, dim=1)
        soft = torch.softmax(self.assignment(x), dim=1).flatten(2)  # (B, K, HW)
        x = x.flatten(2)  # (B, D, HW)
        vlad = soft @ x.transpose(1, 2) - soft.sum(-1, keepdim=True) * self.centroids[None]  # (B, K, D)
        vlad = nn.functional.normalize(vlad, dim=2)  # intra-normalisation
        return nn.functional.normalize(vlad.flatten(1), dim=1)


def _read_state_dict(path: Path, what: str) -> dict:
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{what} file {path} does not exist")
    try:
        obj = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:  # corrupt file, pickle with code, ...
        raise ValueError(f"{path}: cannot read {what} as a torch state dict ({type(err).__name__}: {err})") from err
    if isinstance(obj, dict) and "state_dict" in obj and isinstance(obj["state_dict"], dict):
        obj = obj["state_dict"]
    if not isinstance(obj, dict) or not all(isinstance(v, torch.Tensor) for v in obj.values()):
        raise ValueError(f"{path}: expected a state dict (name -> tensor) for {what}, got {type(obj).__name__}")
    return {k.removeprefix("module."): v for k, v in obj.items()}


def load_backbone_weights(model: EfficientNetB0, path: Path) -> None:
    """Load a torchvision EfficientNet-B0 state dict strictly (classifier keys optional)."""
    state = _read_state_dict(path, "EfficientNet-B0 weights")
    expected = model.state_dict()
    if not any(k.startswith("classifier.") for k in state):
        expected = {k: v for k, v in expected.items() if not k.startswith("classifier.")}
    missing = sorted(set(expected) - set(state))
    unexpected = sorted(set(state) - set(expected))
    bad_shape = [f"{k}: file {tuple(state[k].shape)} vs model {tuple(v.shape)}"
                 for k, v in expected.items() if k in state and state[k].shape != v.shape]
    if missing or unexpected or bad_shape:
        raise ValueError(
            f"{path}: not a torchvision EfficientNet-B0 state dict: "
            f"{len(missing)} missing key(s) {missing[:5]}, {len(unexpected)} unexpected {unexpected[:5]}, "
            f"shape mismatches {bad_shape[:5]}"
        )
    # every expected key is present and shaped right; a file without the classifier keeps
    # the model's own (unused) classifier tensors
    model.load_state_dict({**model.state_dict(), **state}, strict=True)


@register_descriptor("netvlad")
class NetVladEfficientNet(GlobalDescriptor):
    """NetVLAD pooling of EfficientNet-B0 ``features[:netvlad_stages]``.

    ``D = num_clusters * C`` where C is the stage's channel count (320 by default: 10240).
    """

    def __init__(self, cfg: DescriptorConfig):
        super().__init__(cfg)
        if cfg.weights is None:
            raise ValueError(
                "descriptor backend 'netvlad' needs the EfficientNet-B0 backbone weights: pass "
                "--weights FILE (a torchvision ImageNet state dict such as efficientnet_b0_rwightman-*.pth) "
                "or set descriptor.weights in the config; the 'vlad-sift' backend needs no weights"
            )
        self.backbone = EfficientNetB0().eval()
        load_backbone_weights(self.backbone, cfg.weights)
        self.channels = stage_channels(cfg.netvlad_stages)
        self.pool = NetVLADLayer(cfg.num_clusters, self.channels).eval()
        self._fitted = False
        if cfg.netvlad_weights is not None:
            state = _read_state_dict(cfg.netvlad_weights, "NetVLAD layer weights")
            try:
                self.pool.load_state_dict(state, strict=True)
            except RuntimeError as err:
                raise ValueError(f"{cfg.netvlad_weights}: does not match a NetVLAD layer of "
                                 f"{cfg.num_clusters} clusters x {self.channels} channels: {err}") from err
            self._fitted = True

    @property
    def dim(self) -> int:
        return self.cfg.num_clusters * self.channels

    @property
    def is_fitted(self) -> bool:
        return self._fitted

    def _input(self, images: Sequence[np.ndarray]) -> torch.Tensor:
        import cv2

        width, height = self.cfg.netvlad_input_size
        batch = []
        for image in images:
            if image.ndim == 2:
                image = cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
            rgb = cv2.cvtColor(cv2.resize(image, (width, height), interpolation=cv2.INTER_AREA), cv2.COLOR_BGR2RGB)
            batch.append(rgb)
        x = torch.from_numpy(np.stack(batch)).permute(0, 3, 1, 2).float() / 255.0
        mean = torch.tensor(_IMAGENET_MEAN).view(1, 3, 1, 1)
        std = torch.tensor(_IMAGENET_STD).view(1, 3, 1, 1)
        return (x - mean) / std

    @torch.inference_mode()
    def feature_map(self, images: Sequence[np.ndarray]) -> torch.Tensor:
        """``(B, C, h, w)`` backbone features of BGR images."""
        return self.backbone.forward_features(self._input(images), self.cfg.netvlad_stages)

    def fit(self, samples: Sequence[tuple[np.ndarray, FrameFeatures]]) -> None:
        if self._fitted:  # NetVLAD weights given: nothing to learn
            return
        rng = np.random.default_rng(self.cfg.seed)
        chunks = []
        for image, _ in samples:
            fmap = nn.functional.normalize(self.feature_map([image]), dim=1)[0]
            local = fmap.flatten(1).T.numpy()
            take = min(len(local), self.cfg.codebook_samples_per_frame)
            chunks.append(local[np.sort(rng.choice(len(local), size=take, replace=False))])
        local = np.concatenate(chunks) if chunks else np.zeros((0, self.channels), np.float32)
        if len(local) < self.cfg.num_clusters:
            raise ValueError(f"cannot fit {self.cfg.num_clusters} NetVLAD centres from {len(local)} backbone features")
        centres = kmeans(local, self.cfg.num_clusters, self.cfg.kmeans_iterations, self.cfg.seed)
        self.pool.init_from_centres(torch.from_numpy(centres), self.cfg.netvlad_alpha)
        self._fitted = True

    def state(self) -> dict[str, np.ndarray]:
        return {k: v.detach().cpu().numpy() for k, v in self.pool.state_dict().items()}

    def load_state(self, state: dict[str, np.ndarray]) -> None:
        self.pool.load_state_dict({k: torch.from_numpy(np.asarray(v)) for k, v in state.items()}, strict=True)
        self._fitted = True

    @torch.inference_mode()
    def describe(self, image: np.ndarray, features: FrameFeatures) -> np.ndarray:
        return self.describe_batch([image], [features])[0]

    @torch.inference_mode()
    def describe_batch(self, images: Sequence[np.ndarray], features: Sequence[FrameFeatures]) -> np.ndarray:
        if not self._fitted:
            raise RuntimeError("NetVLAD centres not initialised: call fit() or load_state() first")
        return self.pool(self.feature_map(images)).numpy().astype(np.float32)
