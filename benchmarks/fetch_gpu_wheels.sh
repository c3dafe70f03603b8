#!/usr/bin/env bash
# Fetch, here (with network), the wheels benchmarks/gpu_check.sh installs on an NVIDIA machine that
# has none: Taichi (56 MB) and dill, for that machine's Python 3.12 on x86_64. Everything else the
# check needs (numpy, pyyaml, rich, typer, pytest) is on the device image.
set -euo pipefail
cd "$(dirname "$0")/.."
grep -qx '/.whl/' .git/info/exclude 2>/dev/null || echo '/.whl/' >> .git/info/exclude
python3 -m pip download -q --no-deps --only-binary=:all: --python-version 3.12 --implementation cp \
    --platform manylinux_2_28_x86_64 --platform manylinux_2_27_x86_64 --platform manylinux_2_17_x86_64 \
    --platform manylinux2014_x86_64 -d .whl taichi==1.7.4 dill
ls -la .whl
