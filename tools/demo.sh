#!/usr/bin/env bash
# The main job: the default WaveDriver scenario (10 simulated minutes) through the node graph,
# then its analysis.  The graph runs composed (all nodes in one process: same messages and bag,
# ~13x faster than real time here); DEMO_COMPOSED=0 starts every node as its own process
# (~4x), DEMO_DURATION=S shortens the run.
set -euo pipefail
duration=${DEMO_DURATION:-600}
mode=(--composed)
[ "${DEMO_COMPOSED:-1}" = 0 ] && mode=()
mkdir -p out
bag=out/demo-bag-$(date +%Y%m%d-%H%M%S)
echo "[demo] default scenario, ${duration} s simulated, ${mode[*]:-separate processes}"
python -m wavedriver_sim.cli launch default --duration "$duration" --bag "$bag" "${mode[@]}" >/dev/null
python -m wavedriver_sim.cli analyze "$bag" --out "$bag-analysis"
echo "[demo] bag: $bag    plots and JSON: $bag-analysis/"
