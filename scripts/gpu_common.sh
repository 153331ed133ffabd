# Shared by scripts/gpu_check.sh and scripts/gpu_pretrain.sh (sourced, never run): the timed
# stages, the carried wheels, the CUDA build and the packing of what comes back.
#
# The sourcing script sets DRY (1: GPU-only stages skipped), OUT (what comes back), PY
# (python), TAG (its name in messages) and runs in the repository. A device call brings back
# at most 8 files of $OUT, so the bulky work (generated scenes, runs, checkpoints) goes to
# $WORK outside it and every stage's log to $LOGS, packed into $OUT/logs.tar.gz at the end.

WORK="${AUTOLOOP_GPU_WORK:-$(mktemp -d "${TMPDIR:-/tmp}/autoloop-$TAG.XXXXXX")}"
LOGS="$WORK/logs"
STAGES="$OUT/stages.tsv"
mkdir -p "$WORK" "$LOGS"
echo "[$TAG] work folder: $WORK"
: > "$STAGES"
export PYTHONPATH="$REPO${PYTHONPATH:+:$PYTHONPATH}:/tmp/autoloop-site" PYTHONUNBUFFERED=1 OMP_WAIT_POLICY=PASSIVE
mkdir -p /tmp/autoloop-site

# stage NAME GPU_ONLY TIMEOUT_S COMMAND...: run, time and record one stage (log: $LOGS/NAME.log)
stage() {
    local name=$1 gpu_only=$2 limit=$3
    shift 3
    if [ "$DRY" = 1 ] && [ "$gpu_only" = 1 ]; then
        printf '%s\tskipped (dry)\t0\n' "$name" >> "$STAGES"
        echo "[$TAG] $name: skipped (dry run)"
        return 0
    fi
    echo "[$TAG] $name ..."
    local start end rc
    start=$(date +%s.%N)
    if declare -F "$1" > /dev/null; then  # a function of the script: timeout runs programs only
        timeout "$limit" bash -c "$*" > "$LOGS/$name.log" 2>&1
    else
        timeout "$limit" "$@" > "$LOGS/$name.log" 2>&1
    fi
    rc=$?
    end=$(date +%s.%N)
    local status="passed"
    [ "$rc" -eq 124 ] && status="timed out (${limit} s)"
    [ "$rc" -ne 0 ] && [ "$rc" -ne 124 ] && status="FAILED (exit $rc)"
    printf '%s\t%s\t%s\n' "$name" "$status" "$(awk "BEGIN { printf \"%.1f\", $end - $start }")" >> "$STAGES"
    echo "[$TAG] $name: $status"
}

# The stages table as markdown, then the last lines of each failed stage's log.
stages_markdown() {
    "$PY" - "$STAGES" "$LOGS" <<'PYEOF'
import sys
from pathlib import Path
stages, logs = Path(sys.argv[1]), Path(sys.argv[2])
rows = [line.split("\t") for line in stages.read_text().splitlines() if line.strip()]
lines = ["| stage | status | seconds |", "|---|---|---|"]
lines += [f"| {name} | {status} | {seconds} |" for name, status, seconds in rows]
lines.append(f"| total | | {sum(float(r[2]) for r in rows):.1f} |")
for name, status, _ in rows:
    log = logs / f"{name}.log"
    if status.startswith(("FAILED", "timed out")) and log.is_file():
        tail = log.read_text(errors="replace").splitlines()[-25:]
        lines += ["", f"### {name}: the last lines of its log", "", "```", *tail, "```"]
print("\n".join(lines))
PYEOF
}

# Every stage's log, in one file that comes back.
pack_logs() {
    tar -czf "$OUT/logs.tar.gz" -C "$WORK" logs
}

# success (exit 0) when any stage failed or timed out
any_stage_failed() {
    grep -qP '\t(FAILED|timed out)' "$STAGES"
}

deps() {
    if [ "$DRY" = 0 ] && compgen -G ".whl/*.whl" > /dev/null; then  # wheels for the GPU machine's Python
        "$PY" -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade \
            --target /tmp/autoloop-site .whl/*.whl || return 1
    fi
    "$PY" - <<'PYEOF'
import importlib, sys
missing = []
for name in ("torch", "numpy", "scipy", "cv2", "kornia", "evo", "yaml", "tqdm", "tensorboard", "matplotlib", "pytest"):
    try:
        module = importlib.import_module(name)
        print(f"{name} {getattr(module, '__version__', '')}")
    except Exception as err:  # noqa: BLE001
        missing.append(f"{name} ({type(err).__name__}: {err})")
import torch
print("cuda available:", torch.cuda.is_available(), torch.version.cuda,
      torch.cuda.get_device_name(0) if torch.cuda.is_available() else "")
if missing:
    sys.exit("missing: " + ", ".join(missing) + " (bring them as wheels in .whl/, see scripts/gpu_check.sh)")
PYEOF
}

# The CUDA half of autoloop._C for the visible GPU's architecture (in place).
build() {
    local arch
    arch=$("$PY" -c "import torch; print('%d.%d' % torch.cuda.get_device_capability())") || return 1
    echo "TORCH_CUDA_ARCH_LIST=$arch"
    AUTOLOOP_FORCE_CUDA=1 TORCH_CUDA_ARCH_LIST="$arch" MAX_JOBS="$(nproc)" "$PY" setup.py build_ext --inplace
}

# 0 when autoloop._C's CUDA half loads (a warm machine that ran gpu_check already has it)
has_cuda_kernels() {
    "$PY" -c "import sys, autoloop; sys.exit(0 if autoloop.backend_info().get('cuda_kernels') else 1)"
}

export DRY REPO OUT PY WORK LOGS TAG
export -f deps build has_cuda_kernels
