#!/usr/bin/env bash
# Optional extra: PyTorch (CPU) for the neural-network controllers.  NN=0 skips it.
# TORCH is the pinned version (a local wheel on the project's machines; `make lock` pins the same).
set -euo pipefail
cd "$(dirname "$0")/.."
TORCH=2.13.0
[ "${1:-1}" = "1" ] || { echo "[setup] NN=0: PyTorch not installed; NN tests will be skipped" >&2; exit 0; }
# Installed already when the pinned version's metadata is there: reading it takes 0.1 s, importing torch 2 s.
if .venv/bin/python -c "import importlib.metadata as m, sys; sys.exit(m.version('torch').split('+')[0] != '$TORCH')" \
    2>/dev/null; then exit 0; fi
echo "[setup] installing optional PyTorch $TORCH (CPU) for the NN controllers" >&2
if ! .venv/bin/pip install --disable-pip-version-check -q -c constraints.txt "torch==$TORCH" 2>&1 | grep -v "is ignored" >&2; then :; fi
.venv/bin/python -c 'import torch' 2>/dev/null \
  || echo "[setup] WARNING: PyTorch could not be installed; NN controllers and their tests are unavailable (run with NN=0 to silence)" >&2
