"""``SamplingConfig`` / ``AugmentConfig``: which sequences, pairs and frames make a training clip.

Defaults are DPVO's (``dpvo_facts.md`` §e, §f) where DPVO has a value, and the AutoLoop
paper's otherwise. Pixel quantities are given at DPVO's 640×480 and scaled with the image
size (factor ``hypot(W, H) / 800``, 1 at 640×480), so the same config serves small test
images. The trainer nests this under the key ``sampling`` of its config.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

from autoloop.data.trajectory_io import DatasetError

__all__ = ["AugmentConfig", "SamplingConfig", "DataError", "DPVO_TEST_SEQUENCES", "REFERENCE_DIAGONAL"]

#: diagonal (px) of DPVO's 640×480 training images; pixel settings are scaled by
#: ``hypot(W, H) / REFERENCE_DIAGONAL``.
REFERENCE_DIAGONAL = 800.0

#: DPVO's 32 held-out TartanAir test trajectories (``tartan_test.txt``), as path suffixes
#: ``scene/scene/Difficulty/P###``.
DPVO_TEST_SEQUENCES = tuple(
    f"{scene}/{scene}/{part}"
    for scene, parts in [
        ("abandonedfactory", ("Easy/P011", "Hard/P011")),
        ("abandonedfactory_night", ("Easy/P013", "Hard/P014")),
        ("amusement", ("Easy/P008", "Hard/P007")),
        ("carwelding", ("Easy/P007",)),
        ("endofworld", ("Easy/P009",)),
        ("gascola", ("Easy/P008", "Hard/P009")),
        ("hospital", ("Easy/P036", "Hard/P049")),
        ("japanesealley", ("Easy/P007", "Hard/P005")),
        ("neighborhood", ("Easy/P021", "Hard/P017")),
        ("ocean", ("Easy/P013", "Hard/P009")),
        ("office2", ("Easy/P011", "Hard/P010")),
        ("office", ("Hard/P007",)),
        ("oldtown", ("Easy/P007", "Hard/P008")),
        ("seasidetown", ("Easy/P009",)),
        ("seasonsforest", ("Easy/P011", "Hard/P006")),
        ("seasonsforest_winter", ("Easy/P009", "Hard/P018")),
        ("soulcity", ("Easy/P012", "Hard/P009")),
        ("westerndesert", ("Easy/P013", "Hard/P007")),
    ]
    for part in parts
)


class DataError(DatasetError):
    """Training data that cannot be used; the message names the sequence, file or pair and why."""


@dataclass(frozen=True)
class AugmentConfig:
    """DPVO's ``RGBDAugmentor`` as seeded options (all draws from the sampler's generator).

    The colour branch works on all frames of a clip at once (one set of factors shared by
    every frame, as DPVO tiles the frames side by side), in RGB on 0..1 and quantised to 8
    bits after each operation as DPVO's PIL round trip does; images stay BGR outside it.
    """

    #: master switch; False gives the clip exactly as read (no colour change, no zoom).
    enabled: bool = True
    #: probability of the colour branch (jitter, then grayscale, then invert) per clip (DPVO 0.5).
    color_prob: float = 0.5
    #: brightness factor drawn from U(1 - b, 1 + b) (DPVO 0.4).
    brightness: float = 0.4
    #: contrast factor drawn from U(1 - c, 1 + c), blended with the mean gray level (DPVO 0.4).
    contrast: float = 0.4
    #: saturation factor drawn from U(1 - s, 1 + s), blended with the grayscale image (DPVO 0.4).
    saturation: float = 0.4
    #: hue shift drawn from U(-h, h) in turns of the colour wheel (DPVO 0.2 / 3.14 = 0.0637).
    hue: float = 0.0637
    #: probability (inside the colour branch) of converting to grayscale (DPVO 0.1).
    grayscale_prob: float = 0.1
    #: probability (inside the colour branch) of inverting the image, 255 - x (DPVO 0.1).
    invert_prob: float = 0.1
    #: probability of a zoom per clip (DPVO 0.8).
    zoom_prob: float = 0.8
    #: zoom factor ``2^U(0, max_zoom_log2)`` (DPVO 0.5, i.e. up to ×1.41): images bicubic,
    #: inverse depths nearest, all four intrinsics × factor, then a centre crop back to the
    #: original size (cx, cy shifted by the crop offset). No flips, no random crops (DPVO).
    max_zoom_log2: float = 0.5

    def __post_init__(self):
        for name in ("color_prob", "grayscale_prob", "invert_prob", "zoom_prob"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"augment.{name} must be in [0, 1], got {getattr(self, name)}")
        for name in ("brightness", "contrast", "saturation"):
            if not 0.0 <= getattr(self, name) < 1.0:
                raise ValueError(f"augment.{name} must be in [0, 1), got {getattr(self, name)}")
        if not 0.0 <= self.hue <= 0.5:
            raise ValueError(f"augment.hue must be in [0, 0.5] (turns), got {self.hue}")
        if not 0.0 <= self.max_zoom_log2 <= 2.0:
            raise ValueError(f"augment.max_zoom_log2 must be in [0, 2], got {self.max_zoom_log2}")


@dataclass(frozen=True)
class SamplingConfig:
    """Which sequences and loop pairs are used, and how a clip's frames are chosen."""

    #: frames per clip (DPVO 15). A loop clip splits them between the frames around a
    #: (``num_frames // 2``) and around b (the rest).
    num_frames: int = 15
    #: share of clips that are loop clips (hold >= 1 database pair); the rest are plain DPVO
    #: clips without loop pairs and without loop loss. 1.0 = loop clips only.
    loop_clip_share: float = 0.75
    #: exclude DPVO's 32 held-out TartanAir test trajectories (matched as path suffixes
    #: ``scene/scene/Easy/P011`` of a sequence folder).
    exclude_dpvo_test: bool = True
    #: further sequences to exclude, as path suffixes (e.g. ``office/office/Easy/P000``) or
    #: names relative to a root.
    exclude: tuple[str, ...] = ()
    #: train only on pairs whose stored ground-truth overlap (share of a's pixels seen in b
    #: with agreeing depth) is at least this; pairs without a stored overlap are dropped too.
    #: None disables the filter (every verified pair with a ground-truth pose is used).
    min_gt_overlap: Optional[float] = 0.5
    #: a database sequence missing from the roots, or whose frame count differs, is an error
    #: (the database was built from other data). True only skips such sequences (counted).
    allow_missing_sequences: bool = False
    #: DPVO's walk: a frame's candidates are the frames whose mean induced flow to it lies in
    #: (walk_min_flow, walk_max_flow) px at 640×480 (DPVO 10 and 75), scaled with the image size.
    walk_min_flow: float = 10.0
    #: upper end of the walk's flow band (px at 640×480; DPVO 75).
    walk_max_flow: float = 75.0
    #: a plain clip starts at a frame i < N - plain_start_margin (DPVO 65); for sequences
    #: shorter than that, any frame of the first half.
    plain_start_margin: int = 65
    #: frame-graph depth grid stride in px at 640×480 (DPVO 16: depth[8::16, 8::16], 30×40),
    #: scaled with the image size (at least 1) so small images keep about the same grid.
    graph_stride: int = 16
    #: induced-flow magnitude clamp in full-resolution px at 640×480 (DPVO 100 grid px × 16).
    graph_max_flow: float = 1600.0
    #: a pair's distance is inf when fewer than this share of its grid points (both
    #: directions) project in front of the camera (homogeneous Z > 0.2; DPVO 0.7).
    graph_min_valid: float = 0.7
    #: pairs farther than this (px at 640×480, DPVO 256) are not stored in the graph cache.
    graph_max_distance: float = 256.0
    #: folder for the frame-graph caches; None = beside the data (``<sequence>/.autoloop_frame_graph.npz``),
    #: falling back to computing in memory when the sequence folder is read-only.
    graph_cache_dir: Optional[Path] = None
    #: DPVO's augmentation.
    augment: AugmentConfig = field(default_factory=AugmentConfig)

    def __post_init__(self):
        if self.num_frames < 6:
            raise ValueError(f"sampling.num_frames must be >= 6 (a loop frame and one frame on each side of it, "
                             f"twice), got {self.num_frames}")
        if not 0.0 <= self.loop_clip_share <= 1.0:
            raise ValueError(f"sampling.loop_clip_share must be in [0, 1], got {self.loop_clip_share}")
        if self.min_gt_overlap is not None and not 0.0 <= self.min_gt_overlap <= 1.0:
            raise ValueError(f"sampling.min_gt_overlap must be in [0, 1] or null, got {self.min_gt_overlap}")
        if not 0.0 <= self.walk_min_flow < self.walk_max_flow:
            raise ValueError(f"sampling: need 0 <= walk_min_flow < walk_max_flow, got {self.walk_min_flow}, "
                             f"{self.walk_max_flow}")
        if self.walk_max_flow > self.graph_max_distance:
            raise ValueError(f"sampling.walk_max_flow ({self.walk_max_flow}) must not exceed graph_max_distance "
                             f"({self.graph_max_distance}): the graph cache keeps only pairs below it")
        if self.plain_start_margin < 0:
            raise ValueError(f"sampling.plain_start_margin must be >= 0, got {self.plain_start_margin}")
        if self.graph_stride < 1 or self.graph_max_flow <= 0 or not 0.0 < self.graph_min_valid <= 1.0:
            raise ValueError("sampling: graph_stride >= 1, graph_max_flow > 0 and graph_min_valid in (0, 1] required")

    def size_factor(self, width: int, height: int) -> float:
        """Factor taking pixel settings at 640×480 to an image of ``width × height``."""
        return float((width**2 + height**2) ** 0.5 / REFERENCE_DIAGONAL)
