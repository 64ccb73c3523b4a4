#!/usr/bin/env bash
# One-command set-up on a fresh Debian 12/13 machine (Python 3.11, root):
# a virtual environment in .venv with the package and its test extras, libLLVM 19
# when the machine's LLVM cannot run Dr.Jit's kernels, then the main job on the
# bundled data (skip it with MONITOR_SETUP_NO_RUN=1).
set -euo pipefail
cd "$(dirname "$0")/.."

PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
fi
.venv/bin/python -m pip install -q --upgrade pip
.venv/bin/python -m pip install -q -e '.[test,ray]'

llvm_problem() {
  .venv/bin/python -c 'import sys; from monitor.backend import llvm_error; e = llvm_error(); print(e or ""); sys.exit(1 if e else 0)'
}
if ! msg=$(llvm_problem); then
  echo "setup: $msg" >&2
  if command -v apt-get >/dev/null 2>&1 && [ "$(id -u)" = 0 ]; then
    echo "setup: installing libllvm19" >&2
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libllvm19 >/dev/null
  else
    echo "setup: run 'apt-get install libllvm19' as root, then this script again" >&2
    exit 1
  fi
  msg=$(llvm_problem) || { echo "setup: $msg" >&2; exit 1; }
fi

if [ "${MONITOR_SETUP_NO_RUN:-0}" != 1 ]; then
  .venv/bin/monitor demo --force
  echo "setup: done; pictures in out/demo/"
fi
