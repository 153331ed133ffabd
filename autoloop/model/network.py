"""AutoLoop's network: DPVO's modules plus the training-time forward over a clip.

The training forward follows DPVO's ``VONet.forward``:

1. images normalised, intrinsics and ground-truth inverse depth brought to 1/4 resolution
   (depth sampled at offset 1, stride 4), patches extracted with the GT depth; the estimated
   patches get one uniform random inverse depth in [0, 1) each;
2. the patch graph starts with every patch of frames 0–7 seen in frames 0–7 (self-edges
   included, patch-major), zero hidden states, poses at identity (at the truth in
   structure-only mode);
3. every iteration detaches poses and patches (never the hidden state: the gradient runs
   back through all iterations), from iteration 8 on adds the next frame of the clip (edges
   prepended, one frame's edges dropped with probability 0.1, depth initialised with the
   median of the two previous frames), reprojects, correlates, runs the update operator and
   two differentiable BA steps, and reports the loss edges (1 <= |i − j| <= 2).

The parameter tree is :class:`~autoloop.model.dpvo_net.DPVONet`'s, so DPVO checkpoints load
strictly into :class:`AutoLoopNet`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Iterator

import torch

from autoloop.geometry import SE3
from autoloop.model.ba_layer import TrainingBA, reproject
from autoloop.model.corr_block import CorrBlock
from autoloop.model.dpvo_net import DPVONet
from autoloop.model.encoder import normalize_images
from autoloop.model.outputs import IterationOutput
from autoloop.model.precision import PRECISIONS, autocast_context
from autoloop.model.update import EdgeIndex

__all__ = ["AutoLoopNet", "ClipState"]

@dataclass
class ClipState:
    """Everything the training forward carries from one iteration to the next (B clips).

    Attributes:
        corr_fn: correlation lookups of the clip's patch features in its frame features.
        imap: (B, K, D) context feature of every patch.
        patches: (B, K, 3, P, P) estimated patches (x, y, inverse depth).
        patches_gt: (B, K, 3, P, P) the same pixels with per-pixel GT inverse depth.
        index: (K,) frame of each patch.
        poses: SE3 (B, N) estimated world-to-camera poses.
        poses_gt: SE3 (B, N) ground truth.
        intrinsics: (B, N, 4) 1/4-resolution intrinsics.
        feature_hw: (h, w) of the 1/4-resolution frames.
        ii, jj, kk: (E,) source frame, target frame and patch of each edge.
        net: (B, E, D) hidden state of each edge.
        structure_only: poses held at the truth.
        generator: source of the clip's randomness (None: the global generator).
        n_active: frames in the graph (``max(ii) + 1``), kept here so no step reads it back
            from the device.
        edge_index: the update operator's bookkeeping of (ii, jj, kk) (neighbours, groups);
            None after a graph change, rebuilt once by the next step.
    """

    corr_fn: CorrBlock
    imap: torch.Tensor
    patches: torch.Tensor
    patches_gt: torch.Tensor
    index: torch.Tensor
    poses: SE3
    poses_gt: SE3
    intrinsics: torch.Tensor
    feature_hw: tuple[int, int]
    ii: torch.Tensor
    jj: torch.Tensor
    kk: torch.Tensor
    net: torch.Tensor
    structure_only: bool = False
    generator: torch.Generator | None = field(default=None, repr=False)
    n_active: int | None = None
    edge_index: EdgeIndex | None = field(default=None, repr=False)

    @property
    def num_frames(self) -> int:
        """N, the clip length."""
        return self.poses.data.shape[1]

    @property
    def active_frames(self) -> int:
        """n, the number of frames in the graph (``max(ii) + 1``)."""
        if self.n_active is None:
            self.n_active = int(self.ii.max()) + 1
        return self.n_active

    def edges(self) -> EdgeIndex:
        """The update operator's bookkeeping of the current edges (built once per graph change)."""
        if self.edge_index is None:
            self.edge_index = EdgeIndex.build(self.ii, self.jj, self.kk)
        return self.edge_index


class AutoLoopNet(DPVONet):
    """DPVO's network with its training forward (same parameters and names as ``DPVONet``).

    Args:
        patch_size: P (3).
        dim: hidden size D (384).
        ba_step: settings of each of the two BA calls per iteration (DPVO's by default).
        precision: autocast of the encoders and the update operator (``autoloop.model.
            precision``): ``"fp32"`` (default: no autocast), ``"bf16"``, ``"fp16"`` or
            ``"auto"`` (bf16 only on CPUs with native bf16, fp16 on CUDA). Features leave the
            encoders as float32 and the update's outputs are float32, so patches, poses and
            BA never run in reduced precision.
    """

    def __init__(self, patch_size: int = 3, dim: int = 384, ba_step: TrainingBA | None = None,
                 precision: str = "fp32"):
        super().__init__(patch_size, dim)
        self.ba_step = ba_step if ba_step is not None else TrainingBA()
        if precision not in PRECISIONS:
            raise ValueError(f"AutoLoopNet: precision must be one of {PRECISIONS}, got {precision!r}")
        self.precision = precision

    # ----------------------------------------------------------------- public forward
    def forward(self, images, poses, disps, intrinsics, **options) -> list[IterationOutput]:
        """Run the whole training forward; see :meth:`iterate` for arguments.

        Returns:
            One :class:`~autoloop.model.outputs.IterationOutput` per iteration.
        """
        return list(self.iterate(images, poses, disps, intrinsics, **options))

    def iterate(
        self,
        images: torch.Tensor,
        poses: SE3 | torch.Tensor,
        disps: torch.Tensor,
        intrinsics: torch.Tensor,
        *,
        iterations: int = 18,
        patches_per_image: int = 80,
        structure_only: bool = False,
        generator: torch.Generator | None = None,
        initial_frames: int = 8,
        removal_probability: float = 0.1,
        corr_dropout: float = 0.2,
        centroid_strategy: str = "RANDOM",
    ) -> Iterator[IterationOutput]:
        """The training forward over clips, one record per iteration (a generator).

        Args:
            images: (B, N, 3, H, W) raw BGR images, values 0..255; H, W multiples of 4.
            poses: (B, N, 7) ground-truth world-to-camera poses (SE3 or its data).
            disps: (B, N, H, W) ground-truth inverse depth.
            intrinsics: (B, N, 4) full-resolution ``(fx, fy, cx, cy)``.
            iterations: update/BA iterations (DPVO trains with 18).
            patches_per_image: M (80).
            structure_only: hold the poses at the truth and optimise only the depths.
            generator: random generator on the inputs' device for patch centres, depth
                initialisation, edge removal and the correlation's gradient dropout (the
                global generator when None).
            initial_frames: frames in the initial graph; one frame is added per iteration
                from iteration ``initial_frames`` on (8).
            removal_probability: chance, per added frame, of dropping every edge that
                touches frame n − 4 (0.1).
            corr_dropout: keep probability of an edge's correlation feature gradient (0.2).
            centroid_strategy: ``"RANDOM"`` or ``"GRADIENT_BIAS"``.

        Yields:
            :class:`~autoloop.model.outputs.IterationOutput` for iterations 0..iterations−1.
        """
        state = self.prepare(
            images, poses, disps, intrinsics, patches_per_image=patches_per_image,
            structure_only=structure_only, generator=generator, initial_frames=initial_frames,
            corr_dropout=corr_dropout, centroid_strategy=centroid_strategy,
        )
        for iteration in range(iterations):
            if iteration >= initial_frames and state.active_frames < state.num_frames:
                self.grow(state, removal_probability)
            yield self.step(state, iteration)

    # ----------------------------------------------------------------- stages
    def prepare(
        self,
        images: torch.Tensor,
        poses: SE3 | torch.Tensor,
        disps: torch.Tensor,
        intrinsics: torch.Tensor,
        *,
        patches_per_image: int = 80,
        structure_only: bool = False,
        generator: torch.Generator | None = None,
        initial_frames: int = 8,
        corr_dropout: float = 0.2,
        centroid_strategy: str = "RANDOM",
    ) -> ClipState:
        """Encode the clip, extract patches and build the initial graph (arguments as :meth:`iterate`)."""
        poses_gt = _check_clip(images, poses, disps, intrinsics)
        images = normalize_images(images)
        with autocast_context(self.precision, images.device):
            fmap, imap = self.patchify.encode(images)
        fmap, imap = fmap.to(images.dtype), imap.to(images.dtype)  # features leave autocast as float32
        h, w = fmap.shape[-2:]
        centroids = self.patchify.select_centroids(images, (h, w), patches_per_image, centroid_strategy, generator)
        gmap, imap_patches, patches, _ = self.patchify.extract(
            fmap, imap, centroids, disps[:, :, 1::4, 1::4].to(images.dtype))
        index = torch.arange(images.shape[1], device=images.device).repeat_interleave(patches_per_image)
        return self.init_state(
            fmap, gmap, imap_patches, patches, index, poses_gt, intrinsics / 4.0,
            frames=initial_frames, structure_only=structure_only, generator=generator,
            corr_dropout=corr_dropout,
        )

    def init_state(
        self,
        fmap: torch.Tensor,
        gmap: torch.Tensor,
        imap: torch.Tensor,
        patches_gt: torch.Tensor,
        index: torch.Tensor,
        poses_gt: SE3,
        intrinsics: torch.Tensor,
        *,
        frames: int = 8,
        structure_only: bool = False,
        generator: torch.Generator | None = None,
        corr_dropout: float = 0.2,
    ) -> ClipState:
        """The state before iteration 0, from the patchifier's outputs.

        Args:
            fmap: (B, N, 128, h, w) frame features; gmap: (B, K, 128, P, P) patch features;
            imap: (B, K, D, 1, 1) context features; patches_gt: (B, K, 3, P, P) patches
                with GT inverse depth; index: (K,) frame of each patch.
            poses_gt: SE3 (B, N) ground-truth world-to-camera poses.
            intrinsics: (B, N, 4) 1/4-resolution intrinsics.
            frames: frames in the initial graph (all patches of frames < ``frames`` seen in
                each of those frames).
            structure_only, generator, corr_dropout: as in :meth:`iterate`.

        Returns:
            :class:`ClipState` with random per-patch inverse depths in [0, 1).
        """
        B, K = patches_gt.shape[:2]
        N = fmap.shape[1]
        device, dtype = fmap.device, fmap.dtype
        frames = min(frames, N)
        init_depth = torch.rand((B, K, 1, 1, 1), generator=generator, device=device, dtype=dtype)
        patches = torch.cat([patches_gt[:, :, :2], init_depth.expand(B, K, 1, *patches_gt.shape[-2:])], dim=2)

        kk = torch.nonzero(index < frames).view(-1).repeat_interleave(frames)  # patch-major
        jj = torch.arange(frames, device=device).repeat(kk.shape[0] // frames)
        ii = index[kk]
        poses = poses_gt.clone() if structure_only else SE3.identity(B, N, device=device, dtype=dtype)
        return ClipState(
            corr_fn=CorrBlock(fmap, gmap, dropout=corr_dropout),
            imap=imap.reshape(B, K, -1),
            patches=patches,
            patches_gt=patches_gt,
            index=index,
            poses=poses,
            poses_gt=poses_gt,
            intrinsics=intrinsics,
            feature_hw=tuple(fmap.shape[-2:]),
            ii=ii, jj=jj, kk=kk,
            net=torch.zeros((B, ii.shape[0], self.DIM), device=device, dtype=dtype),
            structure_only=structure_only,
            generator=generator,
            n_active=frames,
        )

    def grow(self, state: ClipState, removal_probability: float = 0.1, removal_offset: int = 4) -> None:
        """Add frame n = ``active_frames`` to the graph (in place on ``state``).

        New edges, prepended with zero hidden states: every patch of frames < n seen in frame
        n, then every patch of frame n seen in frames 0..n (patch-major). With probability
        ``removal_probability`` every edge whose source or target is frame n − 4 is dropped.
        The new frame's pose is a copy of frame n − 1 (except in structure-only mode) and its
        patches get the lower median of the inverse depths of frames n − 1 and n − 2.
        """
        n = state.active_frames
        index, device = state.index, state.ii.device
        if not state.structure_only:
            data = state.poses.data
            state.poses = SE3(torch.cat([data[:, :n], data[:, n - 1 : n], data[:, n + 1 :]], dim=1))
        old = torch.nonzero(index < n).view(-1)
        new = torch.nonzero(index == n).view(-1)
        kk = torch.cat([old, new.repeat_interleave(n + 1)])
        jj = torch.cat([torch.full_like(old, n), torch.arange(n + 1, device=device).repeat(new.shape[0])])
        B = state.net.shape[0]
        state.ii = torch.cat([index[kk], state.ii])
        state.jj = torch.cat([jj, state.jj])
        state.kk = torch.cat([kk, state.kk])
        state.net = torch.cat([state.net.new_zeros((B, kk.shape[0], state.net.shape[2])), state.net], dim=1)

        gen_device = state.generator.device if state.generator is not None else device
        if float(torch.rand((), generator=state.generator, device=gen_device)) < removal_probability:
            keep = (state.ii != n - removal_offset) & (state.jj != n - removal_offset)
            state.ii, state.jj, state.kk = state.ii[keep], state.jj[keep], state.kk[keep]
            state.net = state.net[:, keep]
        state.n_active = n + 1  # frame n has edges (its self-edges are never removed: n - 4 != n)
        state.edge_index = None  # the graph changed: rebuilt once by the next step

        recent = (index == n - 1) | (index == n - 2)
        median = state.patches[:, recent, 2].reshape(B, -1).median(dim=1).values  # lower median
        is_new = (index == n).view(1, -1, 1, 1)
        depth = torch.where(is_new, median.view(B, 1, 1, 1), state.patches[:, :, 2])
        state.patches = torch.cat([state.patches[:, :, :2], depth[:, :, None]], dim=2)

    def step(self, state: ClipState, iteration: int) -> IterationOutput:
        """One update + two BA iterations on ``state`` (in place); returns the loss-edge record."""
        with torch.autocast(state.net.device.type, enabled=False):
            return self._step(state, iteration)

    def _step(self, state: ClipState, iteration: int) -> IterationOutput:
        state.poses = state.poses.detach()
        state.patches = state.patches.detach()
        ii, jj, kk = state.ii, state.jj, state.kk
        n = state.active_frames
        centre = self.P // 2

        coords, _ = reproject(state.poses, state.patches, state.intrinsics, ii, jj, kk)
        corr = state.corr_fn(kk, jj, coords.permute(0, 1, 4, 2, 3), state.generator)
        with autocast_context(self.precision, state.net.device):
            net, delta, weight = self.update(state.net, state.imap.index_select(1, kk), corr, ii, jj, kk,
                                            edges=state.edges())
        dtype = state.net.dtype  # the carried state and BA's inputs stay float32
        state.net, delta, weight = net.to(dtype), delta.to(dtype), weight.to(dtype)
        targets = coords[:, :, centre, centre] + delta

        for _ in range(2):
            state.poses, state.patches = self.ba_step(
                state.poses, state.patches, state.intrinsics, targets, weight, ii, jj, kk,
                1, n, state.feature_hw, structure_only=state.structure_only,
            )

        gap = (ii - jj).abs()
        loss_edges = (gap >= 1) & (gap <= 2)
        li, lj, lk = ii[loss_edges], jj[loss_edges], kk[loss_edges]
        coords, _ = reproject(state.poses, state.patches, state.intrinsics, li, lj, lk)
        coords_gt, valid_gt = reproject(state.poses_gt, state.patches_gt, state.intrinsics, li, lj, lk)
        return IterationOutput(
            valid=valid_gt[:, :, centre, centre].to(coords.dtype),  # GT centre has homogeneous Z > 0.2
            coords=coords,
            coords_gt=coords_gt,
            poses=state.poses[:, :n],
            poses_gt=state.poses_gt[:, :n],
            edges_ii=li,
            edges_jj=lj,
            iteration=iteration,
            structure_only=state.structure_only,
        )


def _check_clip(images, poses, disps, intrinsics) -> SE3:
    """Validate the clip tensors; returns the GT poses as a detached SE3 (B, N)."""
    if images.dim() != 5 or images.shape[2] != 3:
        raise ValueError(f"AutoLoopNet: images must be (B, N, 3, H, W), got {tuple(images.shape)}")
    B, N, _, H, W = images.shape
    if H % 4 or W % 4:
        raise ValueError(f"AutoLoopNet: image size {H}x{W} must be a multiple of 4 in both dimensions")
    data = poses.data if isinstance(poses, SE3) else poses
    if not isinstance(data, torch.Tensor) or tuple(data.shape) != (B, N, 7):
        shape = tuple(data.shape) if isinstance(data, torch.Tensor) else type(poses).__name__
        raise ValueError(f"AutoLoopNet: poses must be (B, N, 7) = ({B}, {N}, 7) world-to-camera SE3, got {shape}")
    if tuple(disps.shape) != (B, N, H, W):
        raise ValueError(f"AutoLoopNet: disps must be (B, N, H, W) = {(B, N, H, W)}, got {tuple(disps.shape)}")
    if tuple(intrinsics.shape) != (B, N, 4):
        raise ValueError(f"AutoLoopNet: intrinsics must be (B, N, 4) = ({B}, {N}, 4), got {tuple(intrinsics.shape)}")
    dtype = images.dtype if images.is_floating_point() else torch.float32
    return SE3(data.detach().to(dtype))
