"""Real-time factor of the node graph: separate processes and composed, default scenario.

Usage: ./wavedriver is not needed; run inside the environment:
    set +u; source tools/env.sh; python benchmarks/graph.py [--duration 60] [--scenario default]
Prints, per mode, the steady-state lockstep time per frame and the real-time factor (from the
telescope's own log: time from frame 0 to the last frame), and the whole wall time incl. start-up.
``--recording-cost`` also runs each mode without the recorder (``launch --no-record``), the runs
alternating, and prints the real-time factor recorded / not recorded.
"""
from __future__ import annotations

import argparse
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

PATTERN = re.compile(r"(\d+) frames, ([\d.]+) s simulated in ([\d.]+) s wall after start-up")


def run_once(scenario: str, duration: float, composed: bool, extra: list[str], record: bool = True) -> dict:
    """One launch; its bag and logs are deleted afterwards (a 600 s bag is about 240 MB)."""
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")  # the launcher claims a free domain
    with tempfile.TemporaryDirectory(prefix="wd-bench-") as tmp:
        env["TMPDIR"] = tmp  # the launcher's log directory goes there too
        cmd = [sys.executable, "-m", "wavedriver_sim.cli", "launch", scenario, "--duration", str(duration),
               *(["--bag", str(Path(tmp) / "bag")] if record else ["--no-record"]), *extra]
        t0 = time.monotonic()
        out = subprocess.run(cmd + (["--composed"] if composed else []), env=env, capture_output=True, text=True)
        wall = time.monotonic() - t0
        if out.returncode != 0:
            raise SystemExit(out.stderr)
        run_dir = Path(re.search(r"logs in (\S+)", out.stderr).group(1))
        log = (run_dir / ("composed.log" if composed else "telescope.log")).read_text()
    frames, sim, steady = PATTERN.search(log).groups()
    return {"frames": int(frames), "sim_s": float(sim), "steady_s": float(steady), "total_s": wall}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenario", default="default")
    parser.add_argument("--duration", type=float, default=60.0, help="simulated seconds per run")
    parser.add_argument("--set", dest="overrides", action="append", default=[],
                        help="NODE.PARAM=VALUE passed to every launch; repeatable")
    parser.add_argument("--mode", choices=("both", "separate", "composed"), default="both")
    parser.add_argument("--repeat", type=int, default=1, help="runs per mode (the VM's timings scatter)")
    parser.add_argument("--recording-cost", action="store_true",
                        help="also run each mode without the recorder and print recorded / not recorded")
    args = parser.parse_args()
    extra = [a for s in args.overrides for a in ("--set", s)]
    print(f"scenario {args.scenario}, {args.duration:g} s simulated per run, {os.cpu_count()} cores")
    modes = {"both": (False, True), "separate": (False,), "composed": (True,)}[args.mode]
    records = (True, False) if args.recording_cost else (True,)
    factors: dict[tuple[bool, bool], list[float]] = {}
    for composed in [m for m in modes for _ in range(args.repeat)]:
        for record in records:
            r = run_once(args.scenario, args.duration, composed, extra, record)
            factors.setdefault((composed, record), []).append(r["sim_s"] / r["steady_s"])
            label = ("composed (one process)" if composed else "separate processes    ") + ("" if record else
                                                                                          ", no recorder")
            print(f"{label}: {1e3 * r['steady_s'] / r['frames']:.2f} ms per lockstep frame, "
                  f"real-time factor {r['sim_s'] / r['steady_s']:.1f}x steady "
                  f"({r['sim_s'] / r['total_s']:.1f}x incl. {r['total_s'] - r['steady_s']:.1f} s start-up/shutdown)")
    if args.repeat > 1:  # the VM's speed scatters: the spread says how far one figure can be trusted
        for (composed, record), values in factors.items():
            label = ("composed" if composed else "separate") + ("" if record else ", no recorder")
            print(f"{label}: median {statistics.median(values):.1f}x of {len(values)} runs "
                  f"({min(values):.1f}-{max(values):.1f}x)")
    if args.recording_cost:
        for composed in modes:
            with_rec, without = (sum(factors[(composed, r)]) / len(factors[(composed, r)]) for r in (True, False))
            print(f"recording cost, {'composed' if composed else 'separate'}: real-time factor {with_rec:.1f}x "
                  f"recorded / {without:.1f}x not = {with_rec / without:.3f} (mean of {args.repeat})")


if __name__ == "__main__":
    main()
