#!/usr/bin/env bash
# The metric's speed on a GPU machine that has Python and numpy but no network (issue 2).
#
# Here, once (a machine with the project's .venv and the package registries):
#   bash benchmarks/device_check.sh prepare      # .device/: cp312 wheels of drjit and flip, saved pairs
# There, from the repository root, with .device carried along:
#   bash benchmarks/device_check.sh run          # installs the wheels, times 512² and 1024² pairs
# (PYTHON, SIZES and REPEATS override python3, "512 1024" and 3).
# The run prints bench_distance.py's table (backend "cuda" when Dr.Jit finds the GPU) and
# writes it to $OUT/bench_distance.txt when $OUT is set.
set -euo pipefail
cd "$(dirname "$0")/.."
D=.device
PY=${PYTHON:-python3}
SIZES=${SIZES:-512 1024}
REPEATS=${REPEATS:-3}

case "${1:-}" in
  prepare)
    mkdir -p "$D/wheels" "$D/pairs"
    for pkg in "drjit==$(.venv/bin/python -c 'import drjit; print(drjit.__version__)')" flip-evaluator; do
      .venv/bin/python -m pip download -q "$pkg" --no-deps --only-binary=:all: --python-version 3.12 \
        --platform manylinux_2_28_x86_64 --platform manylinux_2_17_x86_64 -d "$D/wheels"
    done
    .venv/bin/python benchmarks/bench_distance.py --sizes 512 1024 --repeats 1 --save-pairs "$D/pairs" >/dev/null
    du -sh "$D"
    ;;
  run)
    [ -d "$D/wheels" ] && [ -d "$D/pairs" ] || { echo "device_check: run 'prepare' first and carry $D" >&2; exit 2; }
    "$PY" -m pip install -q --no-index --no-deps --target "$D/site" "$D"/wheels/*.whl
    export PYTHONPATH="$PWD:$PWD/$D/site${PYTHONPATH:+:$PYTHONPATH}"
    nvidia-smi --query-gpu=name,memory.total --format=csv,noheader || true
    "$PY" benchmarks/bench_distance.py --pairs "$D/pairs" --sizes $SIZES --repeats "$REPEATS" | tee "${OUT:-/tmp}/bench_distance.txt"
    ;;
  *)
    echo "usage: bash benchmarks/device_check.sh prepare|run" >&2
    exit 2
    ;;
esac
