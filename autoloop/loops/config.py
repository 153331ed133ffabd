"""``LoopConfig``: every parameter of the offline loop-closure database, with the paper's values.

Every field here changes the pairs that a build produces, so the whole resolved config is
hashed into the database (``config_fingerprint``) and a database built with another config is
refused unless ``--force``. Run-time choices that don't change the result (number of worker
processes, threads, progress bars) are arguments of ``autoloop.loops.build.main`` instead.

Load with ``autoloop.config.load_config(LoopConfig, "configs/loops.yaml", overrides)``.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Literal, Optional

__all__ = [
    "FeatureConfig",
    "DescriptorConfig",
    "RetrievalConfig",
    "VerificationConfig",
    "GroundTruthConfig",
    "LoopConfig",
    "config_fingerprint",
]


@dataclass(frozen=True)
class FeatureConfig:
    """SIFT extraction (OpenCV), shared by the VLAD descriptor and geometric verification."""

    #: strongest SIFT keypoints kept per frame (by detector response). Bounds the ring buffer:
    #: one keypoint costs 128 B (uint8 descriptor) + 8 B (float32 x, y).
    max_keypoints: int = 1000
    #: image scale applied before extraction (1.0 = native resolution); keypoints are mapped
    #: back to native pixel coordinates, so intrinsics stay those of the sequence.
    image_scale: float = 1.0
    #: SIFT scale-space layers per octave (OpenCV default 3).
    n_octave_layers: int = 3
    #: SIFT contrast threshold (OpenCV default 0.04); lower finds more, weaker keypoints.
    contrast_threshold: float = 0.04
    #: SIFT edge threshold (OpenCV default 10).
    edge_threshold: float = 10.0
    #: Gaussian sigma of the first octave (OpenCV default 1.6).
    sigma: float = 1.6

    def __post_init__(self):
        if self.max_keypoints < 8:
            raise ValueError(f"features.max_keypoints must be >= 8, got {self.max_keypoints}")
        if not 0.1 <= self.image_scale <= 4.0:
            raise ValueError(f"features.image_scale must be in [0.1, 4], got {self.image_scale}")


@dataclass(frozen=True)
class DescriptorConfig:
    """Global (whole-image) descriptor used for retrieval."""

    #: backend: 'vlad-sift' (VLAD over RootSIFT, no weights needed) or 'netvlad'
    #: (NetVLAD over an EfficientNet-B0 feature map; needs ``weights``).
    backend: Literal["vlad-sift", "netvlad"] = "vlad-sift"
    #: number of VLAD / NetVLAD clusters (paper: 32).
    num_clusters: int = 32
    #: frames sampled evenly over the whole dataset to fit the codebook (k-means).
    codebook_frames: int = 48
    #: local descriptors drawn (seeded) from each sampled frame for k-means.
    codebook_samples_per_frame: int = 400
    #: Lloyd iterations of k-means (k-means++ initialisation).
    kmeans_iterations: int = 25
    #: seed of the codebook sampling and k-means.
    seed: int = 0
    #: power-normalisation exponent applied to each VLAD component (0.5 = signed square root).
    power: float = 0.5
    #: netvlad: torchvision-format EfficientNet-B0 ImageNet state dict (``features.*`` keys;
    #: ``classifier.*`` is accepted and ignored). Required for 'netvlad'.
    weights: Optional[Path] = None
    #: netvlad: optional state dict of the NetVLAD layer (``centroids``, ``assignment.weight``,
    #: ``assignment.bias``); when absent, centres come from k-means of backbone features.
    netvlad_weights: Optional[Path] = None
    #: netvlad: the backbone input is resized to this (width, height).
    netvlad_input_size: tuple[int, int] = (320, 240)
    #: netvlad: number of EfficientNet ``features`` stages run (1..9); 7 ends at the 192-channel
    #: stride-32 stage, 8 at the 320-channel one, 9 includes the 1280-channel head conv.
    netvlad_stages: int = 8
    #: netvlad: soft-assignment sharpness alpha used when centres come from k-means.
    netvlad_alpha: float = 30.0

    def __post_init__(self):
        if self.num_clusters < 2:
            raise ValueError(f"descriptor.num_clusters must be >= 2, got {self.num_clusters}")
        if not 0.0 < self.power <= 1.0:
            raise ValueError(f"descriptor.power must be in (0, 1], got {self.power}")
        if not 1 <= self.netvlad_stages <= 9:
            raise ValueError(f"descriptor.netvlad_stages must be in 1..9, got {self.netvlad_stages}")


@dataclass(frozen=True)
class RetrievalConfig:
    """Candidate retrieval by similarity against a ring buffer of recent frames.

    The similarity is the cosine of the global descriptors, calibrated by default
    (``calibrate_similarity``): ``min_similarity`` = 0.75 then means "three quarters of the way
    from unrelated frames to a view ``calibration_gap`` frames away". The paper thresholds the
    plain cosine at 0.75: ``calibrate_similarity = False`` (and, for no overlap filter,
    ``verification.min_overlap_estimate = 0``; both in ``configs/loops_paper.yaml``).
    """

    #: frames of the same sequence held in the ring buffer (paper: 2000). Memory per worker is
    #: about ``buffer_size * max_keypoints * 136 B`` plus ``buffer_size * D * 4 B``.
    buffer_size: int = 2000
    #: minimum similarity of a candidate pair (paper: 0.75): the calibrated similarity when
    #: ``calibrate_similarity`` is true (the default), the raw cosine when false.
    min_similarity: float = 0.75
    #: minimum frame gap j - i of a loop. Temporal neighbours closer than this see the same
    #: place simply because the camera has not moved far; they are what visual odometry
    #: already handles (DPVO's window is ~10-20 frames), not loops. 50 frames is 5 s of
    #: TartanAir at 10 Hz; the same gap defines the ground-truth loops.
    min_frame_gap: int = 50
    #: candidates kept per query frame (highest similarity first), before suppression.
    top_k: int = 3
    #: non-maximum suppression radius in (i, j): a pair is dropped when a better verified
    #: pair lies within this many frames in both i and j.
    nms_radius: int = 8
    #: query frames gathered before suppression and verification run on their candidates
    #: (larger = closer to a global NMS, later decisions).
    block_size: int = 64
    #: compare ``min_similarity`` with the calibrated similarity (0 = unrelated frames, 1 = a
    #: view ``calibration_gap`` frames away; see ``retrieval.SimilarityCalibration``) rather
    #: than the raw cosine, whose scale depends on the descriptor backend.
    calibrate_similarity: bool = True
    #: frame gap of the reference pairs of the calibration (the same place a few steps away;
    #: 6 frames = 0.6 s of TartanAir): larger lowers the cosine that 0.75 stands for.
    calibration_gap: int = 6

    def __post_init__(self):
        for name in ("buffer_size", "top_k", "block_size"):
            if getattr(self, name) < 1:
                raise ValueError(f"retrieval.{name} must be >= 1, got {getattr(self, name)}")
        if self.min_frame_gap < 1:
            raise ValueError(f"retrieval.min_frame_gap must be >= 1, got {self.min_frame_gap}")
        if self.nms_radius < 0:
            raise ValueError(f"retrieval.nms_radius must be >= 0, got {self.nms_radius}")
        if not -1.0 <= self.min_similarity <= 1.0:
            raise ValueError(f"retrieval.min_similarity must be in [-1, 1], got {self.min_similarity}")


@dataclass(frozen=True)
class VerificationConfig:
    """Geometric verification of a candidate pair with SIFT matches and RANSAC.

    A pair is verified with ``min_inliers`` RANSAC inliers AND an overlap estimate of at least
    ``min_overlap_estimate`` (0.75; the paper has no such filter: set 0 to drop it).
    """

    #: Lowe ratio test: best / second-best descriptor distance must be below this.
    ratio: float = 0.8
    #: RANSAC inliers needed to accept a pair (paper: 30).
    min_inliers: int = 30
    #: RANSAC threshold in pixels (epipolar distance).
    ransac_threshold: float = 1.0
    #: RANSAC confidence.
    ransac_confidence: float = 0.999
    #: minimum estimated overlap: the share of frame i that the inliers' homography carries
    #: inside frame j (``verify.estimate_overlap``). Rejects pairs that share only part of i;
    #: set above the ground-truth loop threshold (0.5) because the estimate is approximate.
    #: 0 disables the check.
    min_overlap_estimate: float = 0.75
    #: verifications attempted per block of queries at most (bounds the cost on
    #: look-alike places that keep failing); the best-scoring candidates go first.
    max_attempts_per_block: int = 32

    def __post_init__(self):
        if not 0.0 < self.ratio <= 1.0:
            raise ValueError(f"verification.ratio must be in (0, 1], got {self.ratio}")
        if self.min_inliers < 5:
            raise ValueError(f"verification.min_inliers must be >= 5, got {self.min_inliers}")


@dataclass(frozen=True)
class GroundTruthConfig:
    """Ground-truth fields (poses, depth overlap) and the ground-truth loop definition."""

    #: a ground-truth loop needs at least this overlap (fraction of i's pixels that land in j
    #: with agreeing depth).
    min_overlap: float = 0.5
    #: depth agreement: |z_pred - z_j| <= depth_tolerance * z_j.
    depth_tolerance: float = 0.05
    #: pixel stride of the grid of i's pixels used to measure overlap.
    overlap_stride: int = 4
    #: drop verified pairs whose ground-truth overlap is below this (``--gt-filter``); pairs of
    #: sequences without depth are kept. None keeps every verified pair.
    filter_min_overlap: Optional[float] = None
    #: measure the recall of each sequence against ground-truth loops (needs poses and depth).
    evaluate: bool = True
    #: stride of the query frames checked for ground-truth loops when measuring recall.
    recall_query_stride: int = 4

    def __post_init__(self):
        if not 0.0 < self.min_overlap <= 1.0:
            raise ValueError(f"ground_truth.min_overlap must be in (0, 1], got {self.min_overlap}")
        if self.overlap_stride < 1 or self.recall_query_stride < 1:
            raise ValueError("ground_truth.overlap_stride and recall_query_stride must be >= 1")


@dataclass(frozen=True)
class LoopConfig:
    """The whole loop-closure database configuration (``configs/loops.yaml``)."""

    #: SIFT extraction.
    features: FeatureConfig = field(default_factory=FeatureConfig)
    #: global descriptor backend.
    descriptor: DescriptorConfig = field(default_factory=DescriptorConfig)
    #: candidate retrieval.
    retrieval: RetrievalConfig = field(default_factory=RetrievalConfig)
    #: geometric verification.
    verification: VerificationConfig = field(default_factory=VerificationConfig)
    #: ground truth and evaluation.
    ground_truth: GroundTruthConfig = field(default_factory=GroundTruthConfig)


def config_fingerprint(cfg: LoopConfig) -> str:
    """sha256 of the canonical JSON of the resolved config (what the database compares)."""
    from autoloop.config import to_dict

    text = json.dumps(to_dict(cfg), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()
