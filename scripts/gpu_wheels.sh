#!/usr/bin/env bash
# Download, on a machine with pip and network, the wheels that scripts/gpu_check.sh installs on a
# GPU machine without network: what this project needs beyond that machine's image (it has
# torch, numpy, scipy, opencv, matplotlib, pandas, seaborn, tensorboard, pyyaml, tqdm, pytest),
# at the versions of constraints.txt, for its Python (default 3.12), into .whl/ (git-ignored).
#   bash scripts/gpu_wheels.sh [PYTHON_VERSION]
set -euo pipefail
cd "$(dirname "$0")/.."
VERSION="${1:-3.12}"
NAMES="kornia kornia-rs evo argcomplete natsort numexpr rosbags apsw backports-zstd lz4 ruamel-yaml"
grep -qx '/.whl/' .git/info/exclude 2>/dev/null || echo '/.whl/' >> .git/info/exclude
mkdir -p .whl
for name in $NAMES; do
    pin=$(grep -i "^${name}==" constraints.txt || true)
    [ -n "$pin" ] || { echo "gpu_wheels: $name is not in constraints.txt" >&2; exit 1; }
    python3 -m pip download -q --no-deps --only-binary=:all: --python-version "$VERSION" --implementation cp \
        --platform manylinux_2_28_x86_64 --platform manylinux_2_27_x86_64 --platform manylinux_2_17_x86_64 \
        --platform manylinux2014_x86_64 --platform manylinux1_x86_64 --platform any -d .whl "$pin"
done
ls -la .whl
