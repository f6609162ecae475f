#!/usr/bin/env bash
# Optional extra `fpga`: rule4ml, for rule4ml's FPGA resource/latency predictions of the NN controller
# (wavedriver_control.controllers.rule4ml_estimate).  FPGA=0 skips it.
# rule4ml 0.2.0 requires tensorflow, keras, keras_tuner, torch, torch-geometric, optuna, pandas and
# scikit-learn: 48 more packages, about 2.6 GB more in .venv (TensorFlow alone 2.1 GB, a 635 MB download).
# PyTorch must be installed first (install_torch.sh, the local CPU wheel): with no torch installed,
# rule4ml's plain `torch` requirement would take a CUDA build of several GB.
# Pins: constraints.txt (none of its versions changes) plus constraints-fpga.txt (the packages the
# extra adds; `make lock-fpga` regenerates it).  RULE4ML is the pinned version (setup.py's extra pins the same).
set -euo pipefail
cd "$(dirname "$0")/.."
RULE4ML=0.2.0
[ "${1:-0}" = "1" ] || exit 0
# Installed already when the pinned version's metadata is there (importing rule4ml's predictors takes seconds).
if .venv/bin/python -c "import importlib.metadata as m, sys; sys.exit(m.version('rule4ml') != '$RULE4ML')" \
    2>/dev/null; then exit 0; fi
if ! .venv/bin/python -c "import importlib.metadata as m; m.version('torch')" 2>/dev/null; then
  echo "[setup] WARNING: FPGA=1 needs PyTorch first (NN=1): rule4ml not installed, its tests will be skipped" >&2
  exit 0
fi
echo "[setup] installing optional rule4ml $RULE4ML (with TensorFlow, ~2.6 GB) for the FPGA predictions" >&2
if ! .venv/bin/pip install --disable-pip-version-check -q -c constraints.txt -c constraints-fpga.txt \
    "rule4ml==$RULE4ML" 2>&1 | grep -v "is ignored" >&2; then :; fi
.venv/bin/python -c "import importlib.metadata as m, sys; sys.exit(m.version('rule4ml') != '$RULE4ML')" 2>/dev/null \
  || echo "[setup] WARNING: rule4ml could not be installed; FPGA predictions and their tests are unavailable" >&2
