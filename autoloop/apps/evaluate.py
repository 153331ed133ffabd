"""``scripts/eval.py``: evaluate VO on a benchmark in its own layout: ATE (evo, Sim(3)), median of trials, FPS, paper tables.

    python scripts/eval.py --dataset kitti --root data/kitti/dataset --weights dpvo.pth
    python scripts/eval.py --dataset euroc --root data/euroc --weights dpvo.pth --trials 5 --out runs/euroc
    python scripts/eval.py --dataset tum --root data/tum --weights dpvo.pth --sequences rgbd_dataset_freiburg1_xyz
    python scripts/eval.py --dataset tartanair --root data/tartanair_test --split test --weights dpvo.pth
    python scripts/eval.py --dataset tartanair --root data/synthetic --sequences room_loop_000 --oracle --trials 1
    python scripts/eval.py --dataset tartanair --root data/heldout --baseline constant-velocity --trials 1
    python scripts/eval.py --dataset tartanair --root data/heldout --weights weights/dpvo_synthetic.pth \\
        --config configs/vo/synthetic.yaml          # the built-in model on generated 160x120 scenes
    torchrun --nproc_per_node 4 scripts/eval.py --dataset kitti ... --distributed     # 4 processes, one results
    python scripts/eval.py --dataset kitti ... --shard 2/8 --out runs/part2            # a scheduler array task
    python scripts/eval.py --dataset kitti ... --merge runs/part* --out runs/eval_kitti # gather the parts

Writes into --out: per-sequence trajectories (TUM, one per trial), results.json, results.csv,
results.md (the paper's table with DPVO's and AutoLoop's published numbers) and top-view PNGs.
Rerunning the same command resumes: finished trials are kept, failed ones retried.
Without --weights the network has random weights and the numbers are meaningless. The built-in
model for trying the tools, weights/dpvo_synthetic.pth (with configs/vo/synthetic.yaml), was
trained here on generated scenes only: it knows the generated worlds, not real images.
Exit status: 0 all sequences scored, 1 some sequence failed, 2 bad input, 130 interrupted.
"""

from __future__ import annotations

from pathlib import Path

from autoloop.utils.cli import make_parser, run_cli

__all__ = ["build_parser", "cli"]


def build_parser():
    p = make_parser(__doc__)
    p.add_argument("--dataset", required=True, choices=["kitti", "euroc", "tum", "icl-nuim", "tartanair"])
    p.add_argument("--root", type=Path, required=True, help="the benchmark's root folder (see README: layouts)")
    p.add_argument("--weights", type=Path, default=None, help="checkpoint (dpvo.pth or AutoLoop's; "
                   "weights/dpvo_synthetic.pth: the built-in model, generated scenes only); omitted = random weights")
    p.add_argument("--sequences", nargs="+", default=[], help="sequence names (default: the dataset config's)")
    p.add_argument("--trials", type=int, default=5, help="VO runs per sequence; ATE = their median (default 5)")
    p.add_argument("--seed", type=int, default=1234, help="trial k runs with seed + k (default 1234)")
    p.add_argument("--config", type=Path, default=Path("configs/vo/default.yaml"), help="VO config YAML")
    p.add_argument("--set", dest="vo_overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="VO config override, e.g. --set patches_per_frame=48 (repeatable)")
    p.add_argument("--dataset-config", type=Path, default=None,
                   help="dataset protocol YAML (default: configs/eval/<dataset>.yaml)")
    p.add_argument("--dataset-set", dest="dataset_overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="dataset config override (repeatable)")
    p.add_argument("--split", choices=["validation", "test"], default=None,
                   help="tartanair: DPVO's 32 validation trajectories (default) or the ECCV 2020 mono test split")
    p.add_argument("--out", type=Path, default=None, help="run folder (default: runs/eval/<dataset>)")
    p.add_argument("--oracle", action="store_true", help="ground-truth oracle update (generated data with depth)")
    p.add_argument("--baseline", choices=["constant-velocity"], default=None,
                   help="score a baseline instead of the network: constant-velocity = the motion model alone, "
                        "started from the first 8 frames' ground-truth poses (autoloop/eval/baselines.py)")
    p.add_argument("--stride", type=int, default=None, help="frame stride (default: the dataset's protocol)")
    p.add_argument("--max-frames", type=int, default=None, help="only the first N frames of each sequence")
    p.add_argument("--device", default="cpu", help="torch device (default cpu)")
    p.add_argument("--no-plots", action="store_true", help="no PNG plots")
    p.add_argument("--no-resume", action="store_true", help="rerun trials whose files exist")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    parts = p.add_argument_group("evaluating in parts (autoloop/eval/shards.py)")
    parts.add_argument("--shard", default=None, metavar="K/N",
                       help="run only shard K of N of the (sequence, trial) units; gather with --merge")
    parts.add_argument("--distributed", action="store_true",
                       help="under torchrun: rank r runs shard r/W into --out, then rank 0 writes the results")
    parts.add_argument("--merge", type=Path, nargs="+", default=None, metavar="DIR",
                       help="gather the trials of these shard folders into --out and write the results")
    return p


def cli(argv=None) -> int:
    """``scripts/eval.py``; returns the exit status."""
    args = build_parser().parse_args(argv)

    def body() -> int:
        from autoloop.eval import EvalConfig, main as eval_main

        if sum(map(bool, (args.shard, args.distributed, args.merge))) > 1:
            raise ValueError("--shard, --distributed and --merge exclude each other (--distributed shards by rank)")
        dataset_overrides = list(args.dataset_overrides)
        if args.split is not None:
            if args.dataset != "tartanair":
                raise ValueError("--split applies to --dataset tartanair only")
            dataset_overrides.append(f"split={args.split}")
        config = EvalConfig(
            dataset=args.dataset, root=args.root, out=args.out or Path("runs/eval") / args.dataset,
            weights=args.weights, sequences=list(args.sequences), trials=args.trials, seed=args.seed,
            vo_config=args.config, vo_overrides=list(args.vo_overrides), dataset_config=args.dataset_config,
            dataset_overrides=dataset_overrides, stride=args.stride, oracle=args.oracle,
            baseline=args.baseline, device=args.device, max_frames=args.max_frames, plots=not args.no_plots,
            resume=not args.no_resume,
            progress=not args.no_progress, shard=args.shard)
        if args.distributed or args.merge:
            from autoloop.eval.shards import evaluate_distributed, merge_shards

            run = evaluate_distributed(config) if args.distributed else merge_shards(config, args.merge)
            if run is None:  # a rank other than 0: rank 0 writes the results
                return 0
        else:
            run = eval_main(config)
        if config.shard is not None:
            return 1 if any(t.status != "ok" for s in run.sequences for t in s.trials) else 0
        return 1 if any(s.status != "ok" for s in run.sequences) else 0

    return run_cli(body, interrupted_message="interrupted: finished trials are saved; rerun the same command "
                                             "to resume")

