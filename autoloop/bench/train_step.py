"""``bench.py train-step``: cost of one training forward + backward, and FLOPs per iteration.

Three measurements, printed as one JSON object:

1. **Small CPU configuration** (default: a 10-frame 96×128 synthetic clip, 16 patches per
   frame, 12 iterations, frames added from iteration 8): wall time and peak resident memory
   of one full training forward (all iterations, DPVO's flow loss) plus backward, after one
   untimed warm-up step.
2. **FLOPs at that configuration**, counted with ``torch.utils.flop_counter.FlopCounterMode``
   over the whole clip (forward and backward counted separately), divided by the number of
   iterations (so the encoders, which run once per clip, are amortised).
3. **Where the time goes** (``autoloop.bench.step_profile``), at the small configuration and
   at a mid-size CPU configuration (default 12 frames of 192×256, 32 patches per frame, 12
   iterations): per stage (encoders, correlation, update operator, BA, losses, backward,
   the rest of the forward) in wall and CPU seconds, and one profiled step splitting the CPU
   time into matrix products / convolutions and everything else (target: the rest at most
   0.5 × the products), next to the FLOP floor (the step's counted FLOPs at this machine's
   fp32 ``torch.mm`` rate, which is measured in the same run, before and after).
4. **FLOPs at DPVO's training configuration** (15 frames of 480×640, 80 patches per frame, 18
   iterations): the encoders counted on the ``meta`` device (no memory, no time), and ONE
   update/BA iteration counted for real on the complete 15-frame graph (18,000 edges, the
   graph of the last iterations) with random feature maps (values do not change FLOPs) and the
   scene geometry of a rendered clip. Per iteration = that iteration + encoders ÷ 18; the
   clip-average variant scales the iteration's FLOPs linearly with the mean edge count of
   DPVO's growth schedule (update operator and correlation are linear in the edges; the BA's
   dense solves are negligible).

``FlopCounterMode`` counts matrix products and convolutions only (2 FLOPs per multiply-add);
element-wise work (norms, activations, soft-max, gathers) is not counted. The extension's
correlation op is counted with its own formula (2·C FLOPs per tap, 8×8 taps per patch pixel,
twice that in backward: one product per feature map, over the edges kept by the gradient
dropout); its reference twin is counted through its ``bmm`` calls.
"""

from __future__ import annotations

import argparse
import resource
import sys
import tempfile
import time

import torch
from torch.utils.flop_counter import FlopCounterMode

from autoloop.geometry import SE3
from autoloop.losses import FLOW_WEIGHT, flow_loss as losses_flow_loss

#: AutoLoop paper, FLOPs per training iteration.
PAPER_FORWARD = 7.68e11
PAPER_BACKWARD = 8.14e11
PAPER_TOTAL = 1.58e12


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of ``bench.py train-step``."""
    parser.add_argument("--frames", type=int, default=10, help="clip length of the small configuration")
    parser.add_argument("--height", type=int, default=96, help="image height of the small configuration")
    parser.add_argument("--width", type=int, default=128, help="image width of the small configuration")
    parser.add_argument("--patches", type=int, default=16, help="patches per frame (small configuration)")
    parser.add_argument("--iterations", type=int, default=12, help="update/BA iterations (small configuration)")
    parser.add_argument("--warmup", type=int, default=1, help="untimed steps before the timed one")
    parser.add_argument("--mid-frames", type=int, default=12, help="clip length of the mid-size CPU configuration")
    parser.add_argument("--mid-height", type=int, default=192)
    parser.add_argument("--mid-width", type=int, default=256)
    parser.add_argument("--mid-patches", type=int, default=32)
    parser.add_argument("--mid-iterations", type=int, default=12)
    parser.add_argument("--skip-mid", action="store_true", help="skip the mid-size configuration")
    parser.add_argument("--precision", default="fp32", choices=("fp32", "bf16", "fp16", "auto"),
                        help="autocast of encoders and update operator (auto: bf16 only on native-bf16 CPUs)")
    parser.add_argument("--full-frames", type=int, default=15, help="clip length of DPVO's training configuration")
    parser.add_argument("--full-height", type=int, default=480)
    parser.add_argument("--full-width", type=int, default=640)
    parser.add_argument("--full-patches", type=int, default=80)
    parser.add_argument("--full-iterations", type=int, default=18)
    parser.add_argument("--skip-full", action="store_true", help="skip the FLOP count at DPVO's configuration")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--device", default="cpu", help="torch device for the small configuration")
    parser.add_argument("--threads", type=int, default=None,
                        help="torch CPU threads (default: torch's); 1 is far faster on a machine loaded by other jobs")


# ------------------------------------------------------------------ helpers
def synthetic_clip(frames: int, height: int, width: int, seed: int, device) -> dict:
    """Render a clip with ``autoloop.data.synthetic`` and return the network's inputs (B = 1)."""
    from autoloop.data.synthetic import SyntheticConfig, generate
    from autoloop.data.tartanair import TartanAirSequence

    with tempfile.TemporaryDirectory() as folder:
        seq = TartanAirSequence(generate(folder, SyntheticConfig(frames=frames, width=width, height=height, seed=seed))[0])
        images = torch.stack([torch.from_numpy(seq.load_image(i)).permute(2, 0, 1).float() for i in range(frames)])
        depth = torch.stack([torch.from_numpy(seq.load_depth(i)) for i in range(frames)])
        poses = seq.camera_to_world.inv().float().data
        intrinsics = seq.intrinsics_tensor().expand(frames, 4).clone()
    return {
        "images": images[None].to(device), "poses": poses[None].to(device),
        "disps": (1.0 / depth)[None].to(device), "intrinsics": intrinsics[None].to(device),
    }


def flow_loss(outputs) -> torch.Tensor:
    """DPVO's weighted flow term of a forward (``FLOW_WEIGHT · losses.flow_loss``): what the bench backpropagates."""
    return FLOW_WEIGHT * losses_flow_loss(outputs)


def _corr_flop_formulas() -> dict:
    """FlopCounterMode formulas for the extension's correlation ops (when it registered them)."""
    ops = getattr(torch.ops, "autoloop", None)
    mapping = {}
    try:
        forward, backward = ops.corr_forward, ops.corr_backward
    except (AttributeError, RuntimeError):
        return mapping

    def forward_flops(fmap1, fmap2, coords, ii, jj, radius, kept_edges=None, *args, out_shape=None, **kwargs):
        B, _, C, P, _ = fmap1
        return 2 * B * ii[0] * P * P * (2 * radius + 2) ** 2 * C

    def backward_flops(grad, fmap1, fmap2, coords, ii, jj, radius, kept_edges=None, *args, out_shape=None, **kwargs):
        B, _, C, P, _ = fmap1
        edges = kept_edges[0] if kept_edges is not None else ii[0]
        return 2 * 2 * B * edges * P * P * (2 * radius + 2) ** 2 * C

    mapping[forward] = forward_flops
    mapping[backward] = backward_flops
    return mapping


def _counter() -> FlopCounterMode:
    return FlopCounterMode(display=False, custom_mapping=_corr_flop_formulas())


def encoder_flops(frames: int, height: int, width: int) -> tuple[int, int]:
    """Forward and backward FLOPs of both encoders on a clip, counted on the ``meta`` device.

    As in training, the images need no gradient (the first convolutions compute only their
    weight gradients).
    """
    from autoloop.model.patchifier import Patchifier

    with torch.device("meta"):
        patchifier = Patchifier()
        images = torch.empty(1, frames, 3, height, width)
    forward, backward = _counter(), _counter()
    with forward:
        fmap, imap = patchifier.encode(images)
    with backward:
        (fmap.sum() + imap.sum()).backward()
    return forward.get_total_flops(), backward.get_total_flops()


def _peak_rss_mb() -> float:
    scale = 1.0 if sys.platform == "darwin" else 1024.0  # bytes on macOS, KiB on Linux
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * scale / 2**20


def growth_schedule(frames: int, iterations: int, initial: int = 8) -> list[int]:
    """Active frame count n at each iteration (one frame added per iteration from ``initial``)."""
    n, out = min(initial, frames), []
    for it in range(iterations):
        if it >= initial and n < frames:
            n += 1
        out.append(n)
    return out


# ------------------------------------------------------------------ measurements
def small_config(args, net, device, frames=None, height=None, width=None, patches=None, iterations=None) -> dict:
    """Time, memory, FLOPs and the stage breakdown of one step (small configuration by default)."""
    from autoloop.bench.step_profile import matmul_share, step_breakdown

    frames, height, width = frames or args.frames, height or args.height, width or args.width
    patches, iterations = patches or args.patches, iterations or args.iterations
    clip = synthetic_clip(frames, height, width, args.seed, device)
    options = dict(iterations=iterations, patches_per_image=patches)

    def one_step(counter_forward=None, counter_backward=None):
        g = torch.Generator(device=device).manual_seed(args.seed)
        net.zero_grad(set_to_none=True)
        if counter_forward is None:
            loss = flow_loss(net(**clip, generator=g, **options))
            loss.backward()
            return
        with counter_forward:
            loss = flow_loss(net(**clip, generator=g, **options))
        with counter_backward:
            loss.backward()

    rss_before = _peak_rss_mb()  # model and clip loaded, no step run yet
    breakdown = step_breakdown(net, clip, options, args.seed, flow_loss, warmup=args.warmup)
    wall = breakdown["step_wall_s"]
    peak = _peak_rss_mb()

    fwd, bwd = _counter(), _counter()
    one_step(fwd, bwd)
    forward, backward = fwd.get_total_flops(), bwd.get_total_flops()
    encoder_forward, encoder_backward = encoder_flops(frames, height, width)
    share = matmul_share(net, clip, options, args.seed, flow_loss)
    return {
        "config": {"frames": frames, "height": height, "width": width, "precision": net.precision,
                   "patches_per_frame": patches, "iterations": iterations, "device": str(device),
                   "threads": torch.get_num_threads()},
        "wall_time_s": wall,
        "cpu_time_s": breakdown["step_cpu_s"],
        "breakdown": breakdown,
        "products_vs_rest": share,
        "peak_rss_mb": peak,
        "peak_rss_before_first_step_mb": rss_before,
        "peak_rss_note": "process-wide peak resident set (getrusage maxrss) after the warm-up and timed steps",
        "flops_clip": {"forward": forward, "backward": backward,
                       "encoder_forward": encoder_forward, "encoder_backward": encoder_backward},
        "flops_per_iteration": {"forward": forward / iterations, "backward": backward / iterations,
                                "total": (forward + backward) / iterations,
                                "how": "whole clip counted, divided by the iteration count (encoders amortised)"},
    }


def _add_flop_floor(measured: dict, fp32_rate: float) -> None:
    """The step's FLOP floor at ``fp32_rate`` (FLOP per CPU second) into ``measured``."""
    clip = measured["flops_clip"]
    floor = (clip["forward"] + clip["backward"]) / fp32_rate
    share = measured["products_vs_rest"]
    share["flop_floor_cpu_s"] = floor
    share["flop_floor_how"] = ("counted matmul/conv FLOPs of the step / fp32 torch.mm GFLOP per CPU second "
                               "(the higher of the rates measured before and after)")
    share["step_cpu_over_floor"] = measured["cpu_time_s"] / floor


def full_config(args, net) -> dict:
    N, H, W, M = args.full_frames, args.full_height, args.full_width, args.full_patches
    e_f, e_b = encoder_flops(N, H, W)  # shapes only, on the meta device
    # one iteration on the complete N-frame graph, real tensors (random features)
    start = time.perf_counter()
    clip = synthetic_clip(N, H, W, args.seed, "cpu")
    g = torch.Generator().manual_seed(args.seed)
    h, w = H // 4, W // 4
    fmap = torch.randn(1, N, 128, h, w, generator=g).requires_grad_()
    imap = torch.randn(1, N, net.DIM, h, w, generator=g).requires_grad_()
    centroids = net.patchify.select_centroids(clip["images"], (h, w), M, generator=g)
    disps = clip["disps"][:, :, 1::4, 1::4]
    gmap, imap_patches, patches_gt, _ = net.patchify.extract(fmap, imap, centroids, disps)
    index = torch.arange(N).repeat_interleave(M)
    state = net.init_state(fmap, gmap, imap_patches, patches_gt, index, SE3(clip["poses"]), clip["intrinsics"] / 4,
                           frames=N, generator=g)
    state.net = torch.randn(state.net.shape, generator=g).requires_grad_()  # carried hidden state
    edges = int(state.ii.shape[0])
    it_fwd, it_bwd = _counter(), _counter()
    with it_fwd:
        loss = flow_loss([net.step(state, args.full_iterations - 1)])
    with it_bwd:
        loss.backward()
    iteration_seconds = time.perf_counter() - start

    schedule = growth_schedule(N, args.full_iterations)
    mean_edges = sum(M * n * n for n in schedule) / len(schedule)  # complete graph over n frames
    it_f, it_b = it_fwd.get_total_flops(), it_bwd.get_total_flops()
    iters = args.full_iterations
    last = {"forward": it_f + e_f / iters, "backward": it_b + e_b / iters}
    mean = {"forward": it_f * mean_edges / edges + e_f / iters, "backward": it_b * mean_edges / edges + e_b / iters}
    every = {"forward": it_f + e_f, "backward": it_b + e_b}  # if the encoders ran every iteration
    for d in (last, mean, every):
        d["total"] = d["forward"] + d["backward"]
    return {
        "config": {"frames": N, "height": H, "width": W, "patches_per_frame": M, "iterations": iters},
        "encoders_per_clip": {"forward": e_f, "backward": e_b},
        "complete_graph_iteration": {"edges": edges, "forward": it_f, "backward": it_b,
                                     "wall_time_s_incl_render": iteration_seconds},
        "growth_schedule_active_frames": schedule,
        "mean_edges_per_iteration": mean_edges,
        "per_iteration_last": last,
        "per_iteration_clip_mean": mean,
        "per_iteration_last_with_encoders_every_iteration": every,
        "ratio_to_paper": {
            "how": "ours / paper; 'last' = complete-graph iteration + encoders/18, 'mean' = clip average",
            "last": {"forward": last["forward"] / PAPER_FORWARD, "backward": last["backward"] / PAPER_BACKWARD,
                     "total": last["total"] / PAPER_TOTAL},
            "mean": {"forward": mean["forward"] / PAPER_FORWARD, "backward": mean["backward"] / PAPER_BACKWARD,
                     "total": mean["total"] / PAPER_TOTAL},
            "encoders_every_iteration": {"forward": every["forward"] / PAPER_FORWARD,
                                         "backward": every["backward"] / PAPER_BACKWARD,
                                         "total": every["total"] / PAPER_TOTAL},
        },
    }


def run(args: argparse.Namespace) -> dict:
    """Run the benchmark (see the module docstring); returns the JSON-ready result."""
    from autoloop.bench.step_profile import higher_rate, mm_rates
    from autoloop.model.network import AutoLoopNet
    from autoloop.model.precision import autocast_dtype, cpu_has_native_bf16
    from autoloop.ops._backend import backend_info

    torch.manual_seed(args.seed)
    if args.threads:
        torch.set_num_threads(args.threads)
    device = torch.device(args.device)
    net = AutoLoopNet(precision=args.precision).to(device).train()
    # the rates of the precisions the step runs in: float32, and the autocast dtype if any
    compute_dtype = autocast_dtype(args.precision, device)
    rates_before = mm_rates(compute_dtype)
    result = {
        "benchmark": "train-step",
        "backend": backend_info(),
        "precision": {"chosen": args.precision, "autocast_dtype": str(autocast_dtype(args.precision, device)),
                      "cpu_native_bf16": cpu_has_native_bf16()},
        "paper_flops_per_iteration": {"forward": PAPER_FORWARD, "backward": PAPER_BACKWARD, "total": PAPER_TOTAL},
        "counting": "torch.utils.flop_counter.FlopCounterMode: matmul/conv FLOPs (2 per multiply-add), "
                    "element-wise ops not counted; extension correlation by its own formula",
        "small": small_config(args, net, device),
    }
    if not args.skip_mid:
        result["mid"] = small_config(args, net, device, args.mid_frames, args.mid_height, args.mid_width,
                                     args.mid_patches, args.mid_iterations)
    result["mm_rate_before"] = rates_before
    result["mm_rate_after"] = mm_rates(compute_dtype)
    fp32_rate = higher_rate(rates_before, result["mm_rate_after"])
    for name in ("small", "mid"):
        if name in result:
            _add_flop_floor(result[name], fp32_rate)
    if not args.skip_full:
        result["full"] = full_config(args, AutoLoopNet().train())
    return result
