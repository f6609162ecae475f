"""Benchmark of ``wavedriver sweep``: the same 4-point sweep on 1 and on 2 local dask workers.

Prints the speed-up (wall time with 1 worker / with 2) and the engine's overhead per point: the
1-worker sweep's wall time minus the points' own wall time (launch + analysis, measured on the
worker), per point, also as a fraction of a 30 s point.  Each run starts from an empty cache.

    python benchmarks/sweep.py [--scenario default] [--duration 60] [--json]
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

from wavedriver_sim.batch.sweep import parse_grid, plan, sweep
from wavedriver_sim.graph.launch.plan import resolve_scenario

GRID = "hbdm_loop.gain=0.8,1.0,1.2,1.4"
REFERENCE_POINT_S = 30.0


def timed_sweep(scenario: Path, duration: float, workers: int, root: Path) -> tuple[float, dict]:
    out = root / f"workers-{workers}"
    jobs = plan(scenario, [parse_grid(GRID)], None, (), duration, out, keep_bags=False)
    t0 = time.perf_counter()
    doc = sweep(jobs, out, workers=workers, progress=False)
    wall = time.perf_counter() - t0
    failed = [p["error"] for p in doc["points"] if p["status"] != "ok"]
    if failed:
        sys.exit(f"benchmark sweep with {workers} worker(s) had failing points: {failed}")
    return wall, doc


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="default", help="scenario (default: default)")
    parser.add_argument("--duration", type=float, default=60.0, help="simulated seconds per point (default 60)")
    parser.add_argument("--json", action="store_true", help="print the figures as JSON")
    args = parser.parse_args()
    scenario = resolve_scenario(args.scenario)
    with tempfile.TemporaryDirectory(prefix="wavedriver-bench-sweep-") as tmp:
        wall1, doc1 = timed_sweep(scenario, args.duration, 1, Path(tmp))
        wall2, doc2 = timed_sweep(scenario, args.duration, 2, Path(tmp))
    points = len(doc1["points"])
    point_s = [p["wall_s"] for p in doc1["points"]]
    overhead = (wall1 - sum(point_s)) / points
    figures = {
        "grid": GRID, "scenario": scenario.stem, "duration_s": args.duration, "points": points,
        "wall_1_worker_s": round(wall1, 2), "wall_2_workers_s": round(wall2, 2), "speed_up": round(wall1 / wall2, 3),
        "mean_point_wall_s": round(sum(point_s) / points, 2),
        "engine_overhead_per_point_s": round(overhead, 3),
        "overhead_fraction_of_30s_point": round(overhead / REFERENCE_POINT_S, 4),
        "overhead_fraction_of_mean_point": round(overhead / (sum(point_s) / points), 4),
        "same_results": [p["analysis"]["loops"] for p in doc1["points"]] == [p["analysis"]["loops"]
                                                                              for p in doc2["points"]],
    }
    if args.json:
        print(json.dumps(figures, indent=1))
    else:
        print(f"sweep benchmark: {points} points of {scenario.stem}, {args.duration:g} s simulated each ({GRID})")
        print(f"  1 worker : {wall1:7.1f} s wall (points themselves: mean {figures['mean_point_wall_s']:.1f} s)")
        print(f"  2 workers: {wall2:7.1f} s wall -> speed-up {figures['speed_up']:.2f}x (target >= 1.7x on 2 cores)")
        print(f"  engine overhead per point: {overhead:.2f} s = {100 * overhead / REFERENCE_POINT_S:.1f} % of a 30 s "
              f"point (target < 5 %), {100 * figures['overhead_fraction_of_mean_point']:.1f} % of this run's points")
        print(f"  same results with 1 and 2 workers: {figures['same_results']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
