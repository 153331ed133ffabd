"""``python scripts/bench.py kernels``: corr, patchify and BA, extension vs reference twin.

Two problem sizes, both generated here with fixed seeds:

* inference: a 13-frame window, 96 patches per frame, every patch linked to the 12 other
  frames (14 976 edges, as DPVO's inference graph of ~12-13 frames per patch), 1/4-resolution
  maps of 120 x 160 (480 x 640 images), 128 feature channels;
* training: DPVO's training graph at its last iteration: 15 frames, 80 patches per frame,
  frames 0-7 all-to-all, then each added frame n linked from every earlier patch and to
  frames 0..n (18 000 edges), same map size.

Correlation is timed per pyramid level (1 and 4, radius 3) and for both together, forward and
backward, and reported as GFLOP/s with 2 FLOPs per multiply-add of the 8 x 8 x C window dot
products (forward 2·E·P²·64·C; backward twice that), next to the fp32 ``torch.mm`` rate on
2048² matrices measured in the same run, interleaved with the kernels so both see the same
machine load. The extension is timed with the frame maps as the model passes them today
(contiguous (B, N, C, H, W): the kernel makes a channels-last copy per call) and already
stored channels-last (``*_cl``: no copy). The backward propagates every edge (dropout 1).
Each figure is the median over ``--repeats`` runs (the slow references run once).

Patchify is timed per inference frame (1 frame, 96 patches) and for a training clip (15
frames, 80 patches), for the matching features (128 channels, radius 1) and the context
features (384 channels, radius 0). BA runs the inference settings (2 iterations, ep 1,
default bounds, reset) and the training settings (1 iteration, ep 10, bounds, clamp), 13 and
15 frames with the first pose fixed; the kernel has no backward (training differentiates
``ba_reference``), whose forward + backward is reported for scale. With the references,
the network-block kernels too (``autoloop.bench.kernels_blocks``: soft_agg, instance_norm).
"""

from __future__ import annotations

import argparse
import math
import statistics
import time
from typing import Callable

import torch

from autoloop.bench.kernels_blocks import bench_instance_norm, bench_soft_agg
from autoloop.geometry import SE3
from autoloop.geometry.patch_transform import transform_patches

__all__ = ["add_arguments", "run", "corr_problem", "ba_problem", "inference_graph", "training_graph"]

#: 1/4-resolution intrinsics of a 480 x 640 image (fx, fy, cx, cy)
INTRINSICS = (80.0, 80.0, 80.0, 60.0)
HEIGHT, WIDTH = 120, 160


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--repeats", type=int, default=3, help="timed runs per figure (median reported)")
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0: leave torch's default)")
    parser.add_argument("--skip-reference", action="store_true", help="time the extension only")
    parser.add_argument("--sizes", default="inference,training", help="comma-separated problem sizes")


# ----------------------------------------------------------------------------- problem graphs
def inference_graph(frames: int = 13, per_frame: int = 96) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``(ii, jj, kk)`` with every patch linked to every other frame of the window."""
    kk = torch.arange(frames * per_frame).repeat_interleave(frames - 1)
    ii = kk // per_frame
    others = torch.arange(frames - 1).repeat(frames * per_frame)
    jj = others + (others >= ii).long()  # skip the source frame itself
    return ii, jj, kk


def training_graph(frames: int = 15, per_frame: int = 80, initial: int = 8):
    """``(ii, jj, kk)`` of DPVO's training graph once all ``frames`` are added (no random removal).

    Frames ``0..initial-1`` are linked all-to-all (self-edges included, patch-major); each
    added frame n prepends the edges of every earlier patch into n and of n's patches into
    frames 0..n, as upstream's training forward does.
    """
    kk = torch.arange(initial * per_frame).repeat_interleave(initial)
    jj = torch.arange(initial).repeat(initial * per_frame)
    for n in range(initial, frames):
        old = torch.arange(n * per_frame)
        new = torch.arange(n * per_frame, (n + 1) * per_frame).repeat_interleave(n + 1)
        kk = torch.cat([old, new, kk])
        jj = torch.cat([torch.full_like(old, n), torch.arange(n + 1).repeat(per_frame), jj])
    return kk // per_frame, jj, kk


# ----------------------------------------------------------------------------- corr / patchify
def corr_problem(graph, per_frame: int, channels: int = 128, height: int = HEIGHT, width: int = WIDTH,
                 seed: int = 0, dtype=torch.float32, device="cpu"):
    """Features and reprojected 3x3 patches for a graph: ``(gmap, fmap, coords, kk, jj)``.

    Patch centres are uniform in the map; in each target frame the patch lands near its
    source position (a few pixels of flow, a small scale change and sub-pixel jitter), as
    reprojections between nearby frames do.
    """
    ii, jj, kk = graph
    g = torch.Generator().manual_seed(seed)
    frames, patches, edges = int(ii.max()) + 1, int(kk.max()) + 1, kk.shape[0]
    gmap = torch.randn(1, patches, channels, 3, 3, generator=g) / 4
    fmap = torch.randn(1, frames, channels, height, width, generator=g) / 4
    centre = torch.rand(patches, 2, generator=g) * torch.tensor([width - 3.0, height - 3.0]) + 1
    flow = 3.0 * torch.randn(edges, 2, generator=g) * (jj - ii).abs().clamp(max=4)[:, None]
    scale = 1 + 0.05 * torch.randn(edges, 1, 1, 1, generator=g)
    grid = torch.stack(torch.meshgrid(torch.arange(-1.0, 2.0), torch.arange(-1.0, 2.0), indexing="xy"))
    coords = (centre[kk] + flow)[:, :, None, None] + scale * grid + 0.1 * torch.randn(edges, 2, 3, 3, generator=g)
    cast = dict(dtype=dtype, device=device)
    return gmap.to(**cast), fmap.to(**cast), coords[None].to(**cast), kk.to(device), jj.to(device)


def corr_flops(edges: int, channels: int, patch: int = 3, radius: int = 3) -> float:
    """Forward FLOPs of one correlation level: 2 per multiply-add of the (2r+2)² window dots."""
    return 2.0 * edges * patch * patch * (2 * radius + 2) ** 2 * channels


# ----------------------------------------------------------------------------- BA
def ba_problem(graph, per_frame: int, seed: int = 0, dtype=torch.float64, device="cpu",
               pose_noise: float = 0.01, depth_noise: float = 0.1, pixel_noise: float = 0.5,
               outliers: float = 0.05):
    """A synthetic BA problem on ``graph``: true geometry, noisy start, targets from the truth.

    The camera moves forward 0.1 per frame with small random rotations and sideways jitter;
    patch centres are uniform in the 1/4-res image with inverse depths in [0.2, 1]. Targets
    are the true projections plus Gaussian pixel noise, a fraction ``outliers`` of them moved
    by 30 px; weights are uniform in (0.1, 1). The start perturbs every pose but the first by
    ``pose_noise`` (tangent std) and every inverse depth by up to ``depth_noise`` (relative).

    Returns:
        dict with ``poses`` / ``patches`` (noisy start), ``true_poses`` / ``true_patches``,
        ``intrinsics``, ``targets``, ``weights``, ``ii``, ``jj``, ``kk``.
    """
    ii, jj, kk = graph
    g = torch.Generator().manual_seed(seed)
    frames, patches = int(ii.max()) + 1, int(kk.max()) + 1
    f64 = dict(dtype=torch.float64)
    xi = torch.cat([0.03 * torch.randn(frames, 3, generator=g, **f64),
                    0.02 * torch.randn(frames, 3, generator=g, **f64)], dim=1)
    xi[:, 2] += 0.1 * torch.arange(frames, **f64)
    xi[0] = 0
    camera_to_world = SE3.exp(xi)
    true_poses = camera_to_world.inv().data  # world-to-camera
    fx, fy, cx, cy = INTRINSICS
    centre = torch.stack([torch.rand(patches, generator=g, **f64) * (2 * cx - 3) + 1,
                          torch.rand(patches, generator=g, **f64) * (2 * cy - 3) + 1], dim=1)
    inv_depth = 0.2 + 0.8 * torch.rand(patches, generator=g, **f64)
    offsets = torch.arange(-1.0, 2.0, **f64)
    true_patches = torch.zeros(patches, 3, 3, 3, **f64)
    true_patches[:, 0] = centre[:, 0, None, None] + offsets[None, None, :]
    true_patches[:, 1] = centre[:, 1, None, None] + offsets[None, :, None]
    true_patches[:, 2] = inv_depth[:, None, None]
    intrinsics = torch.tensor(INTRINSICS, **f64).repeat(frames, 1)
    coords, _ = transform_patches(SE3(true_poses[None]), true_patches[None, :, :, 1:2, 1:2], intrinsics[None],
                                  ii, jj, kk)
    targets = coords[0, :, 0, 0] + pixel_noise * torch.randn(kk.shape[0], 2, generator=g, **f64)
    moved = torch.rand(kk.shape[0], generator=g) < outliers
    targets[moved] += 30.0
    weights = 0.1 + 0.9 * torch.rand(kk.shape[0], 2, generator=g, **f64)
    noise = pose_noise * torch.randn(frames, 6, generator=g, **f64)
    noise[0] = 0
    poses = (SE3.exp(noise) * SE3(true_poses)).data
    patches_start = true_patches.clone()
    patches_start[:, 2] *= 1 + depth_noise * (2 * torch.rand(patches, 1, 1, generator=g, **f64) - 1)
    cast = dict(dtype=dtype, device=device)
    out = dict(poses=poses, patches=patches_start, true_poses=true_poses, true_patches=true_patches,
               intrinsics=intrinsics, targets=targets, weights=weights)
    out = {k: v.to(**cast) for k, v in out.items()}
    out.update(ii=ii.to(device), jj=jj.to(device), kk=kk.to(device))
    return out


# ----------------------------------------------------------------------------- timing
def _median_time(fn: Callable[[], object], repeats: int) -> float:
    fn()  # warm-up (allocations, lazy registration)
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def _paired(fn: Callable[[], object], reference: Callable[[], object], repeats: int) -> tuple[float, float]:
    """Median times of two functions run alternately, so both see the same machine load."""
    fn(), reference()
    a, b = [], []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        a.append(time.perf_counter() - start)
        start = time.perf_counter()
        reference()
        b.append(time.perf_counter() - start)
    return statistics.median(a), statistics.median(b)


def _round(x: float, digits: int = 4) -> float:
    return float(f"{x:.{digits}g}") if math.isfinite(x) else x


def _mm_runner(size: int = 2048) -> tuple[Callable[[], object], float]:
    a = torch.randn(size, size, generator=torch.Generator().manual_seed(0))
    b = torch.randn(size, size, generator=torch.Generator().manual_seed(1))
    return (lambda: torch.mm(a, b)), 2.0 * size**3


# ----------------------------------------------------------------------------- benchmarks
def _bench_corr(graph, per_frame: int, repeats: int, reference: bool, mm_rates: list) -> dict:
    from autoloop.model.corr_block import feature_pyramid
    from autoloop.ops.corr import corr, corr_reference

    gmap, fmap, coords, kk, jj = corr_problem(graph, per_frame)
    mm, mm_flops = _mm_runner()
    out = {"edges": int(kk.shape[0]), "channels": int(fmap.shape[2]), "levels": {}}
    totals = {"flops_forward": 0.0, "ext_forward_s": 0.0, "ext_backward_s": 0.0,
              "ext_cl_forward_s": 0.0, "ext_cl_backward_s": 0.0}
    level_mm = []
    for level, level_fmap in zip((1, 4), feature_pyramid(fmap, (1, 4))):
        level_coords = coords / level
        flops = corr_flops(kk.shape[0], fmap.shape[2])
        entry = {"map": list(level_fmap.shape[-2:]), "flops_forward": flops}
        layouts = {"ext": level_fmap.contiguous(),
                   "ext_cl": level_fmap.permute(0, 1, 3, 4, 2).contiguous().permute(0, 1, 4, 2, 3)}
        for name, f2 in layouts.items():
            f1 = gmap.clone().requires_grad_(True)
            f2 = f2.detach().requires_grad_(True)

            def forward(f1=f1, f2=f2):
                with torch.no_grad():
                    return corr(f1, f2, level_coords, kk, jj, 3)

            result = corr(f1, f2, level_coords, kk, jj, 3)
            grad = torch.randn_like(result)

            def backward(f1=f1, f2=f2, result=result, grad=grad):
                return torch.autograd.grad(result, [f1, f2], grad, retain_graph=True)

            t_fwd, t_mm1 = _paired(forward, mm, repeats)
            t_bwd, t_mm2 = _paired(backward, mm, repeats)
            level_mm += [mm_flops / t_mm1 / 1e9, mm_flops / t_mm2 / 1e9]
            entry[f"{name}_forward_s"], entry[f"{name}_backward_s"] = _round(t_fwd), _round(t_bwd)
            entry[f"{name}_gflops"] = _round(3 * flops / (t_fwd + t_bwd) / 1e9)
            entry[f"{name}_fraction_of_mm"] = _round(3 * flops / (t_fwd + t_bwd) / 1e9
                                                     / statistics.median(level_mm[-2:]))
            totals[f"{name}_forward_s"] += t_fwd
            totals[f"{name}_backward_s"] += t_bwd
            del result, grad
        totals["flops_forward"] += flops
        if reference:
            f1 = gmap.clone().requires_grad_(True)
            f2 = level_fmap.detach().clone().requires_grad_(True)
            start = time.perf_counter()
            with torch.no_grad():
                corr_reference(f1, f2, level_coords, kk, jj, 3)
            entry["reference_forward_s"] = _round(time.perf_counter() - start)
            result = corr_reference(f1, f2, level_coords, kk, jj, 3)
            start = time.perf_counter()
            torch.autograd.grad(result, [f1, f2], torch.randn_like(result))
            entry["reference_backward_s"] = _round(time.perf_counter() - start)
            entry["speedup_forward"] = _round(entry["reference_forward_s"] / entry["ext_forward_s"])
            entry["speedup_backward"] = _round(entry["reference_backward_s"] / entry["ext_backward_s"])
            del result
        out["levels"][str(level)] = entry
    mm_rates += level_mm
    mm_here = statistics.median(level_mm)
    for name in ("ext", "ext_cl"):
        t = totals[f"{name}_forward_s"] + totals[f"{name}_backward_s"]
        totals[f"{name}_gflops"] = 3 * totals["flops_forward"] / t / 1e9
        totals[f"{name}_fraction_of_mm"] = totals[f"{name}_gflops"] / mm_here
    out["both_levels"] = {k: _round(v) for k, v in totals.items()}
    out["mm_gflops_during"] = _round(mm_here)
    return out


def _bench_patchify(frames: int, per_frame: int, repeats: int, reference: bool) -> dict:
    from autoloop.ops.patchify import patchify, patchify_reference

    g = torch.Generator().manual_seed(0)
    out = {"frames": frames, "patches_per_frame": per_frame}
    centres = torch.stack([torch.randint(1, WIDTH - 1, (frames, per_frame), generator=g),
                           torch.randint(1, HEIGHT - 1, (frames, per_frame), generator=g)], dim=-1).float()
    for name, channels, radius in (("gmap", 128, 1), ("imap", 384, 0)):
        fmap = torch.randn(frames, channels, HEIGHT, WIDTH, generator=g).requires_grad_(True)
        entry = {"channels": channels, "radius": radius}
        ops = {"ext": patchify, "reference": patchify_reference} if reference else {"ext": patchify}
        for op_name, op in ops.items():
            def forward(op=op):
                with torch.no_grad():
                    return op(fmap, centres, radius)

            result = op(fmap, centres, radius)
            grad = torch.randn_like(result)
            entry[f"{op_name}_forward_s"] = _round(_median_time(forward, repeats))
            entry[f"{op_name}_backward_s"] = _round(_median_time(
                lambda: torch.autograd.grad(result, [fmap], grad, retain_graph=True), repeats))
        if reference:
            entry["speedup_forward"] = _round(entry["reference_forward_s"] / entry["ext_forward_s"])
            entry["speedup_backward"] = _round(entry["reference_backward_s"] / entry["ext_backward_s"])
        out[name] = entry
    return out


def _bench_ba(graph, per_frame: int, config: dict, t0: int, repeats: int, reference: bool) -> dict:
    from autoloop.ops.ba import ba, ba_reference

    problem = ba_problem(graph, per_frame, dtype=torch.float32)
    keys = ("poses", "patches", "intrinsics", "targets", "weights", "ii", "jj", "kk")
    args = [problem[k] for k in keys]
    t1 = problem["poses"].shape[0]
    out = {"edges": int(problem["kk"].shape[0]), "free_poses": t1 - t0, "patches": int(problem["patches"].shape[0]),
           "config": {k: v for k, v in config.items()}}
    run_ext = lambda: ba(*args, t0, t1, **config)  # noqa: E731
    if not reference:
        out["ext_s"] = _round(_median_time(run_ext, repeats))
        return out
    run_ref = lambda: ba_reference(*args, t0, t1, **config)  # noqa: E731
    t_ext, t_ref = _paired(run_ext, run_ref, repeats)
    out.update(ext_s=_round(t_ext), reference_s=_round(t_ref), speedup=_round(t_ref / t_ext))
    # the differentiable reference (used in training) forward + backward, for scale
    targets = problem["targets"].clone().requires_grad_(True)
    weights = problem["weights"].clone().requires_grad_(True)

    def ref_grad():
        poses, patches = ba_reference(*args[:3], targets, weights, *args[5:], t0, t1, **config)
        torch.autograd.grad(poses.sum() + patches.sum(), [targets, weights])

    out["reference_forward_backward_s"] = _round(_median_time(ref_grad, repeats))
    out["ext_backward"] = "none: the kernel runs without autograd; training uses ba_reference"
    return out


def run(args) -> dict:
    """All kernel benchmarks; returns one JSON-ready dict (see the module docstring)."""
    from autoloop.ops._backend import backend_info, format_backend_info, load_extension

    if args.threads:
        torch.set_num_threads(args.threads)
    ext = load_extension()
    reference = not args.skip_reference
    sizes = [s.strip() for s in args.sizes.split(",") if s.strip()]
    unknown = set(sizes) - {"inference", "training"}
    if unknown:
        raise SystemExit(f"bench kernels: unknown --sizes {sorted(unknown)}; expected inference, training")
    mm, mm_flops = _mm_runner()
    mm_rates = [mm_flops / _median_time(mm, args.repeats) / 1e9]
    result = {
        "backend": format_backend_info(),
        "threads": torch.get_num_threads(),
        "openmp_compiled": bool(ext is not None and hasattr(ext, "openmp_compiled") and ext.openmp_compiled()),
        "extension_loaded": backend_info()["extension_loaded"],
        "repeats": args.repeats,
        "corr": {}, "patchify": {}, "ba": {}, "soft_agg": {},
    }
    training_ba = dict(iterations=1, ep=10.0, lmbda=1e-4, bounds=(-64.0, -64.0, WIDTH + 64.0, HEIGHT + 64.0),
                       max_residual=250.0, depth_update="clamp")
    inference_ba = dict(iterations=2, ep=1.0, lmbda=1e-4, bounds=None, max_residual=128.0, depth_update="reset")
    for size in sizes:
        graph, per_frame = (inference_graph(), 96) if size == "inference" else (training_graph(), 80)
        result["corr"][size] = _bench_corr(graph, per_frame, args.repeats, reference, mm_rates)
        frames = 1 if size == "inference" else int(graph[0].max()) + 1
        result["patchify"][size] = _bench_patchify(frames, per_frame, args.repeats, reference)
        config = inference_ba if size == "inference" else training_ba
        result["ba"][size] = _bench_ba(graph, per_frame, config, 1, args.repeats, reference)
        if reference:
            result["soft_agg"][size] = bench_soft_agg(graph, args.repeats, _paired, _round)
    if reference:
        result["instance_norm"] = bench_instance_norm(args.repeats, _paired, _round)
    mm_rates.append(mm_flops / _median_time(mm, args.repeats) / 1e9)
    mm_gflops = statistics.median(mm_rates)
    result["matmul_fp32_2048_gflops"] = _round(mm_gflops)
    result["matmul_fp32_2048_gflops_all"] = [_round(r, 3) for r in mm_rates]
    summary = {}
    for size, entry in result["corr"].items():
        summary[f"corr_{size}_fraction_of_mm"] = entry["both_levels"]["ext_fraction_of_mm"]
        summary[f"corr_{size}_fraction_of_mm_channels_last_input"] = entry["both_levels"]["ext_cl_fraction_of_mm"]
    for size, entry in result["ba"].items():
        if "speedup" in entry:
            summary[f"ba_{size}_speedup"] = entry["speedup"]
    result["summary"] = summary
    result["targets"] = {
        "corr_fraction_of_mm >= 0.20": all(v >= 0.2 for k, v in summary.items() if k.startswith("corr_")
                                           and "channels_last" not in k),
        "ba_inference_speedup >= 5": summary.get("ba_inference_speedup", 0.0) >= 5.0 if reference else None,
    }
    return result
