"""``VisualOdometry``: DPVO's streaming inference on AutoLoop's network and kernels.

Per ``track(timestamp, image)`` (the order of upstream ``DPVO.__call__``):

0. resize the frame by ``image_scale`` (the intrinsics were resized with it);
1. encode the frame, draw M patch centres (x for every patch, then y) and M initial inverse
   depths from the run's generator (also for frames the motion probe then skips); after
   initialisation the depths become the median of the last 3 keyframes' patch depths;
2. predict the pose (damped-linear motion model with the ratio of the last two timestamp
   gaps, or a copy of the previous pose);
3. before initialisation, skip the frame when a probe update of the previous keyframe's
   patches moves them by a median below ``motion_probe_thresh``;
4. add the frame as keyframe ``n - 1`` with its forward and backward edges
   (:mod:`autoloop.inference.graph`);
5. at ``init_frames`` keyframes run ``init_iterations`` update rounds; afterwards
   ``iterations_per_frame`` rounds per frame (upstream: one), then the keyframe test on
   ``k = n - keyframe_index`` and the removal of edges beyond the removal window.

An update round reprojects every edge, looks up the correlation, runs the update operator
and two iterations of the inference BA (``autoloop.ops.ba``: pose damping 1, depth damping
1e-4, inverse depths reset above 20, free poses ``[max(1, n - optimization_window), n)``).
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import numpy as np
import torch

from autoloop.geometry import SE3
from autoloop.geometry.camera import resized_intrinsics
from autoloop.inference.config import VOConfig, resolve_precision
from autoloop.inference.features import FeatureMemory
from autoloop.inference.frames import resize_frame
from autoloop.inference.graph import PatchGraph, backward_edges, forward_edges, shift_after_removal
from autoloop.inference.motion import predict_pose
from autoloop.inference.projection import flow_magnitude, reproject
from autoloop.inference.trajectory import Trajectory
from autoloop.model.encoder import normalize_images
from autoloop.model.patchifier import Patchifier
from autoloop.model.precision import autocast_context
from autoloop.ops.ba import ba

__all__ = ["VisualOdometry", "UpdateInputs", "NetworkUpdate"]


class UpdateInputs(NamedTuple):
    """What an update callable receives for the edges of one round (E edges).

    Attributes:
        net: (1, E, D) hidden states. context: (1, E, D) context features of the patches.
        corr: (1, E, 882) correlation features, or None when the callable does not need them.
        ii, jj, kk: (E,) source keyframe, target keyframe and patch of each edge.
        coords: (1, E, 2, P, P) current reprojection of each edge's patch (1/4 res); only the
            centre pixel, (1, E, 2, 1, 1), for an update that reads no correlation.
        patches: (S·M, 3, P, P) patch buffer (x, y, inverse depth) of the slots in use.
        frame_index: (S,) int64 track()-call index of the frame in each keyframe slot.
        intrinsics: (4,) 1/4-resolution ``(fx, fy, cx, cy)``.
    """

    net: torch.Tensor
    context: torch.Tensor
    corr: torch.Tensor | None
    ii: torch.Tensor
    jj: torch.Tensor
    kk: torch.Tensor
    coords: torch.Tensor
    patches: torch.Tensor
    frame_index: torch.Tensor
    intrinsics: torch.Tensor


class NetworkUpdate:
    """The network's update operator as an update callable."""

    needs_correlation = True
    needs_features = True

    def __init__(self, update_module: torch.nn.Module):
        self.module = update_module

    def __call__(self, inputs: UpdateInputs) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        return self.module(inputs.net, inputs.context, inputs.corr, inputs.ii, inputs.jj, inputs.kk)


class VisualOdometry:
    """DPVO's streaming VO.

    Args:
        net: a ``DPVONet`` (``patchify`` and ``update``); may be None when ``update`` needs no
            features (e.g. :class:`~autoloop.inference.oracle.OracleUpdate`).
        config: :class:`VOConfig`.
        intrinsics: full-resolution ``(fx, fy, cx, cy)`` of the images.
        device: where the run computes.
        seed: seed of the run's torch generator (patch centres and initial depths).
        update: replaces the network's update operator (see :class:`UpdateInputs`).
    """

    def __init__(self, net: torch.nn.Module | None, config: VOConfig | None = None, intrinsics=None,
                 device: str | torch.device = "cpu", seed: int = 1234,
                 update: Callable[[UpdateInputs], tuple] | None = None):
        self.cfg = config if config is not None else VOConfig()
        if intrinsics is None or len(intrinsics) != 4:
            raise ValueError(f"VisualOdometry: intrinsics must be (fx, fy, cx, cy), got {intrinsics!r}")
        self.device = torch.device(device)
        self.intrinsics = resized_intrinsics(intrinsics, self.cfg.image_scale).to(torch.float32).to(self.device)
        self.net = net.to(self.device).eval() if net is not None else None
        self.update_fn = update if update is not None else (NetworkUpdate(net.update) if net is not None else None)
        if self.update_fn is None:
            raise ValueError("VisualOdometry: give a network, an update callable, or both")
        self.needs_features = getattr(self.update_fn, "needs_features", True)
        self.needs_correlation = self.needs_features and getattr(self.update_fn, "needs_correlation", True)
        if self.net is None and self.needs_features:
            raise ValueError("VisualOdometry: this update needs network features, but net is None")
        self.dtype = resolve_precision(self.cfg.precision, self.device)
        self.P = net.P if net is not None else 3
        self.dim = net.DIM if net is not None else 384
        self.generator = torch.Generator(device=self.device).manual_seed(int(seed))
        self.graph: PatchGraph | None = None
        self.features: FeatureMemory | None = None
        self.image_hw: tuple[int, int] | None = None
        self.timestamps: list[float] = []
        self.counter = 0
        self.is_initialized = False
        self.finished = False

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_checkpoint(cls, path, config: VOConfig | None = None, intrinsics=None, device="cpu", **kwargs):
        """Load a DPVO / AutoLoop checkpoint (``weights_only``) and build the VO on it."""
        from autoloop.model.checkpoint import load_model

        return cls(load_model(path, map_location=torch.device(device)), config, intrinsics, device, **kwargs)

    def _allocate(self, hw: tuple[int, int]) -> None:
        H, W = hw
        if H % 4 or W % 4 or H < 16 or W < 16:
            raise ValueError(f"VisualOdometry: image size {H}x{W} must be a multiple of 4 in both dimensions and "
                             "at least 16x16 (crop it, as scripts/run_vo.py does"
                             + (f", or pick an image_scale that keeps it so; now {self.cfg.image_scale})"
                                if self.cfg.image_scale != 1.0 else ")"))
        self.image_hw = (H, W)
        cfg = self.cfg
        hidden = torch.float32 if self.dtype == torch.float32 else self.dtype
        # an update without network features keeps no hidden state: (1, E, 0) costs nothing to move
        hidden_dim = self.dim if self.needs_features else 0
        self.graph = PatchGraph(cfg.buffer_size, cfg.patches_per_frame, self.P, hidden_dim, self.device, hidden)
        if self.needs_features:
            # the matching features in the precision the correlation kernel reads: half types
            # on CUDA; float32 on CPU, whose kernel widens half maps on every call
            match = self.dtype if self.device.type == "cuda" else torch.float32
            self.features = FeatureMemory(cfg.feature_memory, cfg.patches_per_frame, (H // 4, W // 4), self.dim,
                                          128, self.P, self.device, self.dtype, match_dtype=match)

    # ------------------------------------------------------------------ per frame
    @torch.no_grad()
    def track(self, timestamp: float, image) -> None:
        """Add one frame: uint8 BGR, (H, W, 3) or (3, H, W), numpy or torch."""
        if self.finished:
            raise RuntimeError("VisualOdometry.track: finish() was already called")
        image = self._image_tensor(image)
        if self.graph is None:
            self._allocate(tuple(image.shape[-2:]))
        elif tuple(image.shape[-2:]) != self.image_hw:
            raise ValueError(f"VisualOdometry.track: frame {self.counter} is {tuple(image.shape[-2:])}, "
                             f"the first frame was {self.image_hw}")
        timestamp = float(timestamp)
        if self.timestamps and not timestamp > self.timestamps[-1]:
            raise ValueError(f"VisualOdometry.track: timestamps must increase, got {timestamp} after "
                             f"{self.timestamps[-1]} (frame {self.counter})")
        g, cfg, M = self.graph, self.cfg, self.cfg.patches_per_frame
        if g.n + 1 >= g.capacity:
            raise RuntimeError(f"VisualOdometry: the keyframe buffer is full ({g.capacity}); raise buffer_size")

        h, w = self.image_hw[0] // 4, self.image_hw[1] // 4
        images = image.to(self.device)[None, None]  # (1, 1, 3, H, W); only GRADIENT_BIAS reads it raw
        if self.needs_features or cfg.centroid_sel_strat != "RANDOM":
            images = normalize_images(images)
        fmap = imap = None
        if self.needs_features:
            with autocast_context(self.cfg.precision, self.device):
                fmap, imap = self.net.patchify.encode(images)
        # the network's centre draw (a plain function of the generator; no parameters used)
        centroids = Patchifier.select_centroids(self.net.patchify if self.net is not None else None, images,
                                                (h, w), M, cfg.centroid_sel_strat, self.generator)
        patches = self._patch_grid(centroids[0, 0])  # (M, 3, P, P)
        if self.needs_features:
            gmap, imap_p, _, _ = self.net.patchify.extract(fmap, imap, centroids)
        self.timestamps.append(timestamp)
        n = g.n
        g.frame_index_[n] = self.counter
        g.frame_index_np[n] = self.counter
        g.intrinsics_[n] = self.intrinsics / 4.0
        if n > 1:
            g.poses_[n] = self._predict_pose()

        depth = torch.rand((1, M, 1, 1), generator=self.generator, device=self.device, dtype=torch.float32)
        patches[:, 2] = depth[0]
        if self.is_initialized:
            patches[:, 2] = torch.median(g.patches_[n - 3:n, :, 2])
        g.patches_[n] = patches
        if self.needs_features:
            self.features.store(n, fmap[0], gmap[0], imap_p[0, :, :, 0, 0])

        self.counter += 1
        if n > 0 and not self.is_initialized:
            if self._motion_probe() < cfg.motion_probe_thresh:
                g.removed[self.counter - 1] = (self.counter - 2, None)  # same pose as the previous frame
                return

        g.n += 1
        g.m += M
        # one append (one copy of the hidden states), forward block first as upstream
        forward_kk, forward_jj = forward_edges(g.n, M, cfg.patch_lifetime, self.device)
        backward_kk, backward_jj = backward_edges(g.n, M, cfg.patch_lifetime, self.device)
        g.append_edges(torch.cat([forward_kk, backward_kk]), torch.cat([forward_jj, backward_jj]))

        if g.n == cfg.init_frames and not self.is_initialized:
            self.is_initialized = True
            for _ in range(cfg.init_iterations):
                self._update()
        elif self.is_initialized:
            for _ in range(cfg.iterations_per_frame):
                self._update()
            self._keyframe()

    def _image_tensor(self, image) -> torch.Tensor:
        if isinstance(image, np.ndarray):
            image = torch.from_numpy(np.ascontiguousarray(image))
        if not isinstance(image, torch.Tensor) or image.dim() != 3:
            raise ValueError(f"VisualOdometry.track: frame {self.counter}: expected an (H, W, 3) or (3, H, W) "
                             f"BGR image, got {getattr(image, 'shape', type(image).__name__)}")
        if image.shape[0] != 3 and image.shape[-1] == 3:
            image = image.permute(2, 0, 1)
        elif image.shape[0] != 3:
            raise ValueError(f"VisualOdometry.track: frame {self.counter}: expected 3 colour channels, "
                             f"got shape {tuple(image.shape)}")
        return resize_frame(image, self.cfg.image_scale)

    def _patch_grid(self, centroids: torch.Tensor) -> torch.Tensor:
        """(M, 2) integer centres -> (M, 3, P, P) patches (x, y, 1) on the 1/4-res grid."""
        r = self.P // 2
        offsets = torch.arange(-r, r + 1, device=self.device, dtype=torch.float32)
        c = centroids.to(torch.float32)
        x = (c[:, 0, None, None] + offsets[None, None, :]).expand(-1, self.P, self.P)
        y = (c[:, 1, None, None] + offsets[None, :, None]).expand(-1, self.P, self.P)
        return torch.stack([x, y, torch.ones_like(x)], dim=1)

    def _predict_pose(self) -> torch.Tensor:
        """Pose (7,) of the new keyframe slot n from the motion model (a hook, so tests can break it)."""
        g, cfg = self.graph, self.cfg
        return predict_pose(g.poses_[g.n - 1], g.poses_[g.n - 2], self.timestamps, cfg.motion_model,
                            cfg.motion_damping)

    # ------------------------------------------------------------------ rounds
    def _reproject(self, ii, jj, kk) -> torch.Tensor:
        """(1, E, 2, P, P) reprojected patches for edges over the slots 0..n (n included).

        Only the centre pixel ((1, E, 2, 1, 1)) when the update reads no correlation: the
        other pixels serve only the correlation lookup.
        """
        g = self.graph
        s = g.n + 1
        patches = g.patches_[:s].flatten(0, 1)
        if not self.needs_correlation:
            c = self.P // 2
            patches = patches[:, :, c:c + 1, c:c + 1]
        return reproject(g.poses_[:s], patches, g.intrinsics_[:s], ii, jj, kk)

    def _run_update(self, net, ii, jj, kk, coords):
        g = self.graph
        corr = ctx = None
        with autocast_context(self.cfg.precision, self.device):
            if self.needs_features:
                ctx = self.features.context(kk)
                if self.needs_correlation:
                    corr = self.features.correlation(coords, kk, jj)
            s = g.n + 1
            inputs = UpdateInputs(net, ctx, corr, ii, jj, kk, coords, g.patches_[:s].flatten(0, 1),
                                  g.frame_index_[:s], g.intrinsics_[0])
            return self.update_fn(inputs)

    def _motion_probe(self) -> float:
        """Median flow correction of the previous keyframe's patches seen in the new frame."""
        g, M = self.graph, self.cfg.patches_per_frame
        kk = torch.arange(g.m - M, g.m, device=self.device)
        jj = torch.full_like(kk, g.n)
        ii = torch.div(kk, M, rounding_mode="floor")
        net = g.net.new_zeros(1, M, g.D)
        coords = self._reproject(ii, jj, kk)
        _, delta, _ = self._run_update(net, ii, jj, kk, coords)
        return float(torch.quantile(delta.float().norm(dim=-1), 0.5))

    def _update(self) -> None:
        """One round: update operator over every edge, then the inference BA."""
        g, cfg = self.graph, self.cfg
        coords = self._reproject(g.ii, g.jj, g.kk)
        c = coords.shape[-1] // 2
        net, delta, weight = self._run_update(g.net, g.ii, g.jj, g.kk, coords)
        g.net = net.to(g.net.dtype)
        target = coords[0, :, :, c, c] + delta[0].float()
        weight = weight[0].float()
        t0 = max(g.n - cfg.optimization_window if self.is_initialized else 1, 1)
        n = g.n
        poses, patches = ba(g.poses_[:n], g.patches_[:n].flatten(0, 1), g.intrinsics_[:n], target, weight,
                            g.ii, g.jj, g.kk, t0, n, iterations=cfg.ba_iterations, lmbda=cfg.ba_lmbda,
                            ep=cfg.ba_ep, bounds=None, max_residual=cfg.ba_max_residual, depth_update="reset")
        g.poses_[:n] = poses
        g.patches_[:n] = patches.view(n, *g.patches_.shape[1:])

    # ------------------------------------------------------------------ keyframes
    def _flow_magnitude(self, i: int, j: int) -> torch.Tensor:
        """0-d mean keyframe flow of the edges i -> j (NaN when there are none, as upstream)."""
        g = self.graph
        sel = (g.ii == i) & (g.jj == j)
        s = g.n + 1
        flow = flow_magnitude(g.poses_[:s], g.patches_[:s].flatten(0, 1), g.intrinsics_[:s],
                              g.ii[sel], g.jj[sel], g.kk[sel], beta=self.cfg.keyframe_flow_beta)
        return flow.mean()

    def _keyframe(self) -> None:
        """Remove keyframe n - keyframe_index when the motion around it is small; drop old edges.

        One host read (the decision) and one edge compaction per frame: the edges touching k
        are marked before renumbering, the window test runs on the renumbered ones, and both
        go in one pass (renumbering an edge that is dropped anyway changes nothing).
        """
        g, cfg, M = self.graph, self.cfg, self.cfg.patches_per_frame
        i, j = g.n - cfg.keyframe_index - 1, g.n - cfg.keyframe_index + 1
        motion = self._flow_magnitude(i, j) + self._flow_magnitude(j, i)
        remove = None
        if bool(motion / 2 < cfg.keyframe_thresh):  # NaN (no edges) keeps the frame, as upstream
            k = g.n - cfg.keyframe_index
            relative = (SE3(g.poses_[k]) * SE3(g.poses_[k - 1]).inv()).data.clone()
            g.removed[int(g.frame_index_np[k])] = (int(g.frame_index_np[k - 1]), relative)
            remove = self._edges_touching(k)
            self._shift_indices(k)
            g.shift_slots(k)
            if self.features is not None:
                self.features.shift(k, g.n)
            g.n -= 1
            g.m -= M
        window = self._edges_beyond_window()
        g.remove_edges(window if remove is None else remove | window)

    def _edges_touching(self, k: int) -> torch.Tensor:
        """(E,) mask of the edges from or into keyframe k (a hook, so tests can break it)."""
        g = self.graph
        return (g.ii == k) | (g.jj == k)

    def _shift_indices(self, k: int) -> None:
        """Renumber the edges once keyframe k is gone (a hook, so tests can break it)."""
        g = self.graph
        shift_after_removal(g.ii, g.jj, g.kk, k, g.M)

    def _edges_beyond_window(self) -> torch.Tensor:
        """(E,) mask of the edges whose patch is older than the removal window (a hook, as above)."""
        g = self.graph
        return torch.div(g.kk, g.M, rounding_mode="floor") < g.n - self.cfg.removal_window

    # ------------------------------------------------------------------ end
    @torch.no_grad()
    def finish(self) -> Trajectory:
        """Run the final rounds and return the poses of every tracked frame."""
        if self.graph is None or self.counter == 0:
            raise RuntimeError("VisualOdometry.finish: no frame was tracked")
        if not self.finished:
            for _ in range(self.cfg.final_iterations):
                self._update()
            self.finished = True
        return Trajectory(np.asarray(self.timestamps, dtype=np.float64), self._all_poses().inv())

    def _all_poses(self) -> SE3:
        """World-to-camera SE3 (counter,) of every frame: keyframes, then removed frames chained."""
        g = self.graph
        poses = torch.zeros(self.counter, 7, dtype=torch.float32, device=self.device)
        known = np.zeros(self.counter, dtype=bool)
        slots = g.frame_index_np[:g.n]
        poses[torch.as_tensor(slots, device=self.device)] = g.poses_[:g.n]
        known[slots] = True
        for t in range(self.counter):  # predecessors come first, so one pass resolves every chain
            if known[t]:
                continue
            t0, relative = g.removed[t]
            poses[t] = poses[t0] if relative is None else (SE3(relative) * SE3(poses[t0])).data
            known[t] = True
        return SE3(poses)

    # ------------------------------------------------------------------ introspection
    @property
    def num_keyframes(self) -> int:
        return 0 if self.graph is None else self.graph.n

    @property
    def num_edges(self) -> int:
        return 0 if self.graph is None else self.graph.num_edges

    def keyframe_indices(self) -> np.ndarray:
        """track()-call indices of the frames now in the graph."""
        return np.zeros(0, dtype=np.int64) if self.graph is None else self.graph.frame_index_np[:self.graph.n].copy()
