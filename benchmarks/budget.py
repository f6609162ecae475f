"""Speed of the 1D error budget: one ``grid`` evaluation, one ``refine``, and the requirements curve.

    PYTHONPATH=src/wavedriver_sim:src/wavedriver_wfs:src/wavedriver_control OMP_NUM_THREADS=1 \
        python benchmarks/budget.py [--repeat 200] [--n-f0 16]

Prints wall times (the reference hwo1dGUI takes about 0.15 s per evaluation on a 2-core machine).
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from wavedriver_control.model.budget import BudgetParams, optimize
from wavedriver_control.model.requirements import requirements_curve


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=200, help="grid evaluations to time (default 200)")
    ap.add_argument("--n-f0", type=int, default=16, help="f0 values in the requirements curve (default 16)")
    args = ap.parse_args()

    params = BudgetParams()
    result = optimize(params)                     # warm-up (imports, caches)
    times = []
    for _ in range(args.repeat):
        t = time.perf_counter()
        optimize(params)
        times.append(time.perf_counter() - t)
    times = np.array(times) * 1e3
    print(f"grid optimize, paper defaults ({result.output_wfe_pm:.2f} pm): median {np.median(times):.2f} ms, "
          f"min {times.min():.2f} ms, p90 {np.percentile(times, 90):.2f} ms over {args.repeat} runs")

    t = time.perf_counter()
    refined = optimize(params, "refine")
    print(f"refine optimize: {time.perf_counter() - t:.2f} s ({refined.output_wfe_pm:.2f} pm)")

    t = time.perf_counter()
    curve = requirements_curve(np.logspace(-2, 1, args.n_f0))
    reached = sum(p.ts_s is not None for p in curve.points)
    print(f"requirements curve, {args.n_f0} f0 values (mV {curve.mv:g}, Ts at tau {curve.tau_search_s * 1e3:g} ms):"
          f" {time.perf_counter() - t:.2f} s, {reached} reachable")


if __name__ == "__main__":
    main()
