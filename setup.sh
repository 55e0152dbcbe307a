#!/usr/bin/env bash
# Set up deburr on a fresh machine: a virtual environment .venv/ at the repository root with every
# dependency at the versions pinned in pyproject.toml, and the package itself (editable).
set -euo pipefail
cd "$(dirname "$0")"
start=$(date +%s)
PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
fi
.venv/bin/python -m pip install --quiet --upgrade pip
# torch first, CPU build, so that nothing pulls a CUDA build in as a dependency
.venv/bin/python -m pip install --quiet "torch==2.13.0"
.venv/bin/python -m pip install --quiet -e ".[test]"
echo "deburr: set up in $(( $(date +%s) - start )) s; run it with .venv/bin/deburr run"
