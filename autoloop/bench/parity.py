"""``bench.py parity``: every kernel on CUDA against the same kernel on the CPU, values and gradients.

The kernel tests compare each kernel with its pure-PyTorch twin on one device; this check
compares the two halves of the extension with each other on identical inputs (drawn on the
CPU in float32, then copied), at inference-like sizes, so a CUDA kernel that agrees with
the reference only loosely, or differently from the CPU kernel, shows up. Reported per op:
the largest absolute and relative differences of the outputs and of the input gradients
(for a fixed random upstream gradient), the backend each side ran, and ``ok`` against the
tolerance (float32: relative 1e-4 of the output's scale).

``--device cpu`` compares the CPU kernel with itself (a dry run of the check: zeros).
"""

from __future__ import annotations

import argparse
from typing import Callable, Sequence

import torch

__all__ = ["add_arguments", "run", "compare"]

#: float32 tolerance on the largest difference, relative to the largest magnitude
TOLERANCE = 1e-4


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--device", default="cuda", help="device compared with the CPU (cuda; cpu = dry run)")
    parser.add_argument("--seed", type=int, default=0)


def _difference(a: torch.Tensor, b: torch.Tensor) -> dict:
    a, b = a.detach().double().cpu(), b.detach().double().cpu()
    scale = max(float(a.abs().max()), float(b.abs().max()), 1e-30) if a.numel() else 1.0
    diff = float((a - b).abs().max()) if a.numel() else 0.0
    return {"max_abs": diff, "max_rel": diff / scale}


def compare(fn: Callable[..., torch.Tensor | Sequence[torch.Tensor]], inputs: Sequence, grad_inputs: Sequence[int],
            device: str, seed: int = 0) -> dict:
    """``fn(*inputs)`` on the CPU and on ``device``: output and gradient differences.

    Args:
        fn: the op; tensors among ``inputs`` are moved to the device.
        inputs: CPU arguments.
        grad_inputs: positions of the float inputs whose gradients are compared ([] for none).
    """
    def run_on(dev: str):
        args = [x.detach().clone().to(dev).requires_grad_(k in grad_inputs) if isinstance(x, torch.Tensor)
                and x.is_floating_point() else (x.to(dev) if isinstance(x, torch.Tensor) else x)
                for k, x in enumerate(inputs)]
        out = fn(*args)
        outs = list(out) if isinstance(out, (tuple, list)) else [out]
        grads = []
        if grad_inputs:
            g = torch.Generator().manual_seed(seed)
            upstream = [torch.randn(o.shape, generator=g, dtype=o.dtype).to(dev) for o in outs]
            grads = torch.autograd.grad(outs, [args[k] for k in grad_inputs], upstream, allow_unused=True)
        return outs, grads

    cpu_out, cpu_grads = run_on("cpu")
    dev_out, dev_grads = run_on(device)
    result = {"outputs": [_difference(a, b) for a, b in zip(cpu_out, dev_out)],
              "gradients": [_difference(a, b) for a, b in zip(cpu_grads, dev_grads) if a is not None]}
    worst = max([d["max_rel"] for d in result["outputs"] + result["gradients"]] or [0.0])
    result.update(worst_rel=worst, ok=worst <= TOLERANCE)
    return result


def run(args: argparse.Namespace) -> dict:
    from autoloop.bench.kernels import ba_problem, corr_problem, inference_graph
    from autoloop.ops import backend_info
    from autoloop.ops.ba import ba
    from autoloop.ops.corr import corr
    from autoloop.ops.instance_norm import instance_norm
    from autoloop.ops.patchify import patchify
    from autoloop.ops.soft_agg import soft_agg

    torch.manual_seed(args.seed)
    device = args.device
    graph = inference_graph(frames=6, per_frame=32)
    g = torch.Generator().manual_seed(args.seed)
    report: dict = {"device": device, "backend": backend_info(), "tolerance_rel": TOLERANCE, "ops": {}}

    gmap, fmap, coords, kk, jj = corr_problem(graph, per_frame=32, channels=32, height=60, width=80,
                                              seed=args.seed)
    report["ops"]["corr"] = compare(lambda a, b, c, i, j: corr(a, b, c, i, j, 3), [gmap, fmap, coords, kk, jj],
                                    [0, 1], device, args.seed)
    centres = torch.stack([torch.randint(1, 79, (6, 32), generator=g),
                           torch.randint(1, 59, (6, 32), generator=g)], dim=-1).float()
    for name, radius in (("patchify_gmap", 1), ("patchify_imap", 0)):
        maps = torch.randn(6, 16, 60, 80, generator=g)
        report["ops"][name] = compare(lambda m, c, r=radius: patchify(m, c, r), [maps, centres], [0], device,
                                      args.seed)
    problem = ba_problem(graph, per_frame=32, seed=args.seed, dtype=torch.float32)
    names = ("poses", "patches", "intrinsics", "targets", "weights", "ii", "jj", "kk")
    report["ops"]["ba"] = compare(lambda *a: ba(*a, 1, 6), [problem[n] for n in names], [], device, args.seed)
    values, scores = torch.randn(1, 400, 24, generator=g), torch.randn(1, 400, 24, generator=g)
    groups = torch.randint(0, 50, (400,), generator=g)
    report["ops"]["soft_agg"] = compare(lambda v, s, k: soft_agg(v, s, k, 50), [values, scores, groups], [0, 1],
                                        device, args.seed)
    x = torch.randn(2, 16, 30, 40, generator=g)
    report["ops"]["instance_norm"] = compare(instance_norm, [x], [], device, args.seed)
    report["ok"] = all(entry["ok"] for entry in report["ops"].values())
    return report
