#!/usr/bin/env bash
# The test suite (run scripts/setup.sh once first).
set -euo pipefail
cd "$(dirname "$0")/.."
exec .venv/bin/python -m pytest -q "$@"
