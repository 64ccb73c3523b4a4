#!/usr/bin/env bash
# The metric's and the whole render's speed on a GPU machine that has Python and numpy but no
# network (issues 2 and 18).
#
# Here, once (a machine with the project's .venv and the package registries):
#   bash benchmarks/device_check.sh prepare      # .device/wheels: cp312 wheels of drjit, mitsuba, OpenEXR, flip
# There, from the repository root, with .device carried along:
#   bash benchmarks/device_check.sh run          # unpacks the wheels; times the metric and a whole render
# (PYTHON, SIZES, REPEATS and WHOLE_REPEATS override python3, "512 1024", 3 and 3).
# The run prints bench_distance.py's table (backend "cuda" when Dr.Jit finds the GPU; its pairs
# rendered there) and whole_render.py's JSON (monitor render against mi.render at the same spp,
# both on the variant monitor picks), and writes both to $OUT when it is set.
#
# Mitsuba's wheel is carried without the variants the project never sets (it keeps cuda_ad_rgb
# and llvm_ad_rgb) and without the RGB-to-spectrum table only spectral variants read, so that the
# wheels stay under what one device call carries.
set -euo pipefail
cd "$(dirname "$0")/.."
D=.device
PY=${PYTHON:-python3}
SIZES=${SIZES:-512 1024}
REPEATS=${REPEATS:-3}
WHOLE_REPEATS=${WHOLE_REPEATS:-3}

version() { .venv/bin/python -c "import importlib.metadata as m; print(m.version('$1'))"; }

case "${1:-}" in
  prepare)
    rm -rf "$D" && mkdir -p "$D/wheels"
    for pkg in "drjit==$(version drjit)" "mitsuba==$(version mitsuba)" "OpenEXR==$(version OpenEXR)" \
               "flip-evaluator==$(version flip-evaluator)"; do
      .venv/bin/python -m pip download -q "$pkg" --no-deps --only-binary=:all: --python-version 3.12 \
        --platform manylinux_2_28_x86_64 --platform manylinux_2_27_x86_64 --platform manylinux_2_17_x86_64 \
        -d "$D/wheels"
    done
    .venv/bin/python - "$D"/wheels/mitsuba-*.whl <<'EOF'
import re, sys, zipfile
from pathlib import Path

wheel = Path(sys.argv[1])
keep = {"cuda_ad_rgb", "llvm_ad_rgb"}  # monitor.backend.VARIANTS


def dropped(name: str) -> bool:
    variant = re.match(r"mitsuba/((?:scalar|llvm|cuda)_[a-z_]+)\.cpython", name)
    return (variant is not None and variant[1] not in keep) or name == "mitsuba/data/srgb.coeff"


stripped = wheel.with_suffix(".stripped")
with zipfile.ZipFile(wheel) as z, zipfile.ZipFile(stripped, "w", zipfile.ZIP_DEFLATED) as out:
    for info in z.infolist():
        if dropped(info.filename):
            continue
        data = z.read(info.filename)
        if info.filename.endswith(".dist-info/RECORD"):
            data = b"".join(l for l in data.splitlines(keepends=True) if not dropped(l.split(b",")[0].decode()))
        out.writestr(info, data)
stripped.replace(wheel)
EOF
    du -sh "$D"/wheels/* "$D"
    ;;
  run)
    [ -d "$D/wheels" ] || { echo "device_check: run 'prepare' first and carry $D" >&2; exit 2; }
    for w in "$D"/wheels/*.whl; do "$PY" -m zipfile -e "$w" "$D/site"; done  # a wheel is a zip: no pip needed
    export PYTHONPATH="$PWD:$PWD/$D/site${PYTHONPATH:+:$PYTHONPATH}" PYTHONUNBUFFERED=1
    nvidia-smi --query-gpu=name,memory.total --format=csv,noheader || true
    out=${OUT:-/tmp}
    "$PY" benchmarks/bench_distance.py --sizes $SIZES --repeats "$REPEATS" | tee "$out/bench_distance.txt"
    "$PY" benchmarks/whole_render.py --resolution 512 --repeats "$WHOLE_REPEATS" | tee "$out/whole_render_512.json"
    ;;
  *)
    echo "usage: bash benchmarks/device_check.sh prepare|run" >&2
    exit 2
    ;;
esac
