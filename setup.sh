#!/usr/bin/env bash
# Set up deburr on a fresh machine: a virtual environment .venv/ at the repository root with every
# dependency at the versions pinned in pyproject.toml, and the package itself (editable), including its
# native extension deburr.native._native (C++, csrc/), compiled against the pinned pin/crocoddyl wheels.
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
# build tools of the native extension (pinned as in pyproject.toml's build extra)
.venv/bin/python -m pip install --quiet "setuptools>=68" wheel "cmeel==0.62.0" "cmeel-eigen==3.4.1"
# every pinned runtime dependency first (the extension compiles against their headers and libraries) ...
DEBURR_SKIP_NATIVE=1 .venv/bin/python -m pip install --quiet --no-build-isolation -e ".[test,build,ray]"
# ... then the package again, this time compiling the extension (a few minutes on 2 cores)
build_start=$(date +%s)
.venv/bin/python -m pip install --quiet --no-build-isolation --no-deps -e .
echo "deburr: native extension compiled in $(( $(date +%s) - build_start )) s"
.venv/bin/python -c "import deburr.native" || { echo "deburr: the native extension does not import" >&2; exit 1; }
echo "deburr: set up in $(( $(date +%s) - start )) s; run it with .venv/bin/deburr run"
