#!/usr/bin/env bash
# Optional extra: aotpy, for `wavedriver export --aot` (the Adaptive Optics Telemetry standard).  AOT=0 skips it.
# AOTPY is the pinned version (constraints.txt pins it and its dependencies: astropy, pyerfa, astropy-iers-data,
# numpy, packaging, PyYAML, which the venv already holds for hcipy: installing it changes no other package).
# VENV: the venv to install into (default .venv).
set -euo pipefail
cd "$(dirname "$0")/.."
AOTPY=3.2.1
VENV=${VENV:-.venv}
[ "${1:-1}" = "1" ] || { echo "[setup] AOT=0: aotpy not installed; the AOT export and its tests will be skipped" >&2; exit 0; }
if "$VENV/bin/python" -c "import importlib.metadata as m, sys; sys.exit(m.version('aotpy') != '$AOTPY')" 2>/dev/null; then
  exit 0
fi
echo "[setup] installing optional aotpy $AOTPY (AOT export)" >&2
if ! "$VENV/bin/pip" install --disable-pip-version-check -q -c constraints.txt "aotpy==$AOTPY" 2>&1 | grep -v "is ignored" >&2; then :; fi
"$VENV/bin/python" -c 'import aotpy' 2>/dev/null \
  || echo "[setup] WARNING: aotpy could not be installed; 'wavedriver export --aot' and its tests are unavailable (run with AOT=0 to silence)" >&2
