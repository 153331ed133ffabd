#!/usr/bin/env bash
# One prepared check of the CUDA path, for a GPU machine that has its own CUDA PyTorch and nvcc
# but no network.  Usage:
#
#   bash scripts/gpu_check.sh OUT_DIR          # on the GPU machine (about 6-8 min on one H100)
#   bash scripts/gpu_check.sh --dry OUT_DIR    # on a CPU machine: the GPU stages are skipped
#
# It uses the machine's python3 (PYTHON=... to choose) and its torch. Python packages the
# machine lacks travel as wheels in .whl/ (kornia, kornia_rs and evo with its needs, for the
# GPU image of this workplace); download them beforehand on a machine with pip, for the GPU
# machine's Python (README, "GPU check"):
#   python3 -m pip download --no-deps --only-binary=:all: --python-version 3.12 --implementation cp \
#       --platform manylinux_2_28_x86_64 --platform manylinux2014_x86_64 -d .whl kornia==V kornia_rs==V evo==V ...
#
# Stages (each timed, each with its own log; a failing stage does not stop the later ones): deps,
# build (CUDA half for the visible architecture), backend, pytest-cuda (ops, model, inference),
# pytest-train (trainer tests), parity (every kernel CUDA vs CPU), vo-precision (480x640 VO in
# fp32 and fp16), finetune-cuda (30-step tiny run), torchrun-nccl (the same under torchrun
# --nproc_per_node 1, NCCL). OUT_DIR gets five files, so that a device call (at most 8 files
# back) returns them all: report.md (the stages, figures and the tail of each failed stage's
# log), stages.tsv, parity.json, vo_precision.json and logs.tar.gz (every stage's log). The
# generated scenes and runs go to a work folder outside OUT_DIR (AUTOLOOP_GPU_WORK, default a
# new folder under /tmp).
# Exit status: 0 when every stage that ran passed, 1 otherwise, 2 usage.

set -uo pipefail
DRY=0
if [ "${1:-}" = "--dry" ]; then DRY=1; shift; fi
if [ $# -ne 1 ]; then
    echo "usage: bash scripts/gpu_check.sh [--dry] OUT_DIR" >&2
    exit 2
fi
REPO="$(cd "$(dirname "$0")/.." && pwd)"
OUT="$(mkdir -p "$1" && cd "$1" && pwd)"
PY="${PYTHON:-python3}"
TAG=gpu_check
cd "$REPO"
source "$REPO/scripts/gpu_common.sh"

backend() {
    "$PY" -c "
import json, sys, autoloop
info = autoloop.backend_info()
print(json.dumps(info, indent=2, default=str))
sys.exit(0 if $DRY or info.get('cuda_kernels') else 'the CUDA half of autoloop._C did not load')"
}

training_data() {  # two small generated scenes with revisits and their loop database
    [ -f "$WORK/loops.db" ] && return 0
    "$PY" - "$WORK" <<'EOF'
import sys
from pathlib import Path
from autoloop.config import load_config
from autoloop.data.synthetic import SyntheticConfig, generate
from autoloop.loops.build import main
from autoloop.loops.config import LoopConfig
work = Path(sys.argv[1])
for k, (world, path) in enumerate([("room", "loop"), ("street", "back_and_forth")]):
    generate(work / "data" / f"s{k}", SyntheticConfig(frames=100, width=160, height=120, seed=20 + k, world=world,
                                                      path=path, laps=2))
cfg = load_config(LoopConfig, "configs/loops.yaml", ["retrieval.min_frame_gap=20", "descriptor.codebook_frames=16"])
main(cfg, work / "data", work / "loops.db", workers=4, report=False, progress=False)
EOF
}

finetune_cuda() {
    training_data || return 1
    rm -rf "$WORK/finetune"
    "$PY" scripts/finetune.py --config configs/finetune_tiny.yaml --data-root "$WORK/data" --loops "$WORK/loops.db" \
        --out "$WORK/finetune" --steps 30 --set model.device=cuda --set diagnostics.every=10 --no-progress
}

torchrun_nccl() {
    training_data || return 1
    rm -rf "$WORK/torchrun"
    "$PY" -m torch.distributed.run --standalone --nproc_per_node 1 scripts/finetune.py \
        --config configs/finetune_tiny.yaml --data-root "$WORK/data" --loops "$WORK/loops.db" \
        --out "$WORK/torchrun" --steps 30 --set model.device=auto --no-progress
}

export -f backend training_data finetune_cuda torchrun_nccl
if [ "$DRY" = 1 ]; then
    PARITY_DEVICE=cpu
else
    PARITY_DEVICE=cuda
fi

stage deps 0 120 deps
stage build 1 300 build
stage backend 0 60 backend
stage pytest-cuda 1 240 "$PY" -m pytest --device cuda tests/ops tests/model tests/inference -q -p no:cacheprovider
stage pytest-train 1 180 "$PY" -m pytest tests/train/test_step.py tests/train/test_validation_diagnostics.py -q \
    -p no:cacheprovider -k "overfitting or diagnostics"
stage parity 0 120 bash -c "'$PY' scripts/bench.py parity --device $PARITY_DEVICE > '$OUT/parity.json' && \
    '$PY' -c \"import json,sys; sys.exit(0 if json.load(open('$OUT/parity.json'))['ok'] else 'parity above tolerance')\""
stage vo-precision 1 240 bash -c "'$PY' scripts/bench.py vo-precision --device cuda --frames 60 > '$OUT/vo_precision.json'"
stage finetune-cuda 1 240 finetune_cuda
stage torchrun-nccl 1 180 torchrun_nccl

{
    echo "# GPU check$([ "$DRY" = 1 ] && echo ' (dry run: GPU stages skipped)')"
    echo
    stages_markdown
    "$PY" - "$OUT" "$WORK" <<'EOF'
import json, sys
from pathlib import Path
out, work = Path(sys.argv[1]), Path(sys.argv[2])
lines = []
def load(name):
    try:
        return json.loads((out / name).read_text())
    except (OSError, ValueError):
        return None
parity = load("parity.json")
if parity:
    lines += ["", f"## Kernel parity ({parity['device']} against cpu, tolerance {parity['tolerance_rel']:g} relative)", "",
              "| op | worst relative difference (outputs, gradients) | ok |", "|---|---|---|"]
    lines += [f"| {op} | {entry['worst_rel']:.2e} | {entry['ok']} |" for op, entry in parity["ops"].items()]
vo = load("vo_precision.json")
if vo:
    keys = [k for k in vo if isinstance(vo[k], dict) and "fps" in vo[k]]
    lines += ["", f"## VO at {vo['size'][0]}x{vo['size'][1]}, {vo['frames']} frames, {vo['weights']}", ""]
    for key in keys:
        lines.append(f"- {key}: {vo[key]['fps']:.1f} frames/s (ATE against the truth: {vo[key]['ate_vs_truth']})")
    lines.append(f"- speed-up {vo['speedup']:.2f}x; second vs first: ATE {vo['ate_second_vs_first']}, "
                 f"largest position difference {vo['max_position_difference']:.3g}")
for run in ("finetune", "torchrun"):
    metrics = work / run / "metrics.jsonl"
    if metrics.is_file():
        records = [json.loads(l) for l in metrics.read_text().splitlines() if l.strip()]
        times = sorted(r["step_time"] for r in records)
        lines.append(f"- {run}: {len(records)} steps, median step {times[len(times) // 2]:.3f} s, "
                     f"last loss {records[-1]['loss']:.4g}, skipped {records[-1]['skipped_total']}")
print("\n".join(lines))
EOF
} > "$OUT/report.md"
cat "$OUT/report.md"
pack_logs
any_stage_failed && exit 1
exit 0
