"""Real-time factor of the node graph: separate processes and composed, default scenario.

Usage: ./wavedriver is not needed; run inside the environment:
    set +u; source tools/env.sh; python benchmarks/graph.py [--duration 60] [--scenario default]
Prints, per mode, the steady-state lockstep time per frame and the real-time factor (from the
telescope's own log: time from frame 0 to the last frame), the start-up and shutdown time, the physics of
a frame alone (``benchmarks/physics.py``: the nodes' library objects in a plain loop, measured before and
after the runs) and the graph's overhead (its time per frame over the physics'); with ``--mode both`` the
two modes alternate run by run.  Each mode also runs without the recorder (``launch --no-record``), the runs
alternating, for the recording cost: the median of the pairs' real-time factor recorded / not recorded, with a
distribution-free interval of that median (order statistics of the pairs, at least 90 % coverage from 5 pairs
on; ``--no-recording-cost`` skips those runs).
``--json`` prints the figures as one JSON document on stdout (the run-by-run lines go to stderr), with the
machine and the date: docs/performance.md is written from it.
``--against REV`` also runs the commit REV of this repository (built in a temporary git worktree that
shares this tree's .venv), alternating with this tree run by run (ABBA), and prints this tree / REV and the
pairs' start-up and shutdown differences: the machine's speed drifts by tens of percent within minutes, so only
runs interleaved like this compare two codes.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import platform
import re
import signal
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator, Mapping
from contextlib import contextmanager
from pathlib import Path

from physics import physics_ms_per_frame  # benchmarks/physics.py

PATTERN = re.compile(r"(\d+) frames, ([\d.]+) s simulated in ([\d.]+) s wall after start-up")
REPO = Path(__file__).resolve().parents[1]
THIS = "this tree"


def run_once(scenario: str, duration: float, composed: bool, extra: list[str], record: bool = True,
             env: Mapping[str, str] | None = None) -> dict:
    """One launch in ``env`` (default: this process's); its bag and logs are deleted afterwards (a 600 s bag
    is about 240 MB)."""
    env = dict(os.environ if env is None else env, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")  # free domain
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
        log_path = run_dir / ("composed.log" if composed else "telescope.log")
        log = log_path.read_text()
        found = PATTERN.search(log)
        if found is None:  # the telescope's "run complete" line changed, or the run did not log it
            tail = "\n".join(log.splitlines()[-10:])
            raise SystemExit(f"graph benchmark: no run-complete line in {log_path.name}; its last lines:\n{tail}")
    frames, sim, steady = found.groups()
    if float(steady) <= 0:  # the telescope logs its wall time to 10 ms
        raise SystemExit(f"graph benchmark: {frames} frames ran in under 10 ms of wall time; use a longer --duration")
    return {"frames": int(frames), "sim_s": float(sim), "steady_s": float(steady), "total_s": wall}


def _run(cmd: list[str], cwd: Path, what: str) -> str:
    """``cmd``'s output; on Ctrl-C its whole process group (colcon's workers too) is ended before returning."""
    proc = subprocess.Popen(cmd, cwd=cwd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    try:
        out, err = proc.communicate()
    except BaseException:
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
        raise
    if proc.returncode != 0:
        raise SystemExit(f"graph.py: {what} failed:\n{(out + err)[-3000:]}")
    return out


@contextmanager
def reference_tree(rev: str) -> Iterator[dict[str, str]]:
    """The environment of commit ``rev`` built in a temporary worktree (removed afterwards)."""
    commit = _run(["git", "rev-parse", "--verify", f"{rev}^{{commit}}"], REPO, f"git rev-parse {rev}").strip()
    with tempfile.TemporaryDirectory(prefix="wd-bench-ref-") as tmp:
        tree = Path(tmp) / "tree"
        _run(["git", "worktree", "add", "--detach", str(tree), commit], REPO, f"git worktree add {rev}")
        try:
            (tree / ".venv").symlink_to(REPO / ".venv")  # the same Python packages; only the workspace differs
            print(f"building {rev} ({commit[:10]}) in {tree} ...", file=sys.stderr, flush=True)  # stdout: the JSON
            _run(["bash", "-c", 'source .venv/bin/activate && AMENT_PREFIX_PATH="$VIRTUAL_ENV" '
                  "colcon build --merge-install --symlink-install --base-paths src"], tree, f"building {rev}")
            dump = _run(["bash", "-c", "set +u; source tools/env.sh && env -0"], tree, f"sourcing {rev}'s env")
            env = dict(item.split("=", 1) for item in dump.split("\0") if "=" in item)
            yield env
        finally:
            subprocess.run(["git", "worktree", "remove", "--force", str(tree)], cwd=REPO, capture_output=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenario", default="default")
    parser.add_argument("--duration", type=float, default=60.0, help="simulated seconds per run")
    parser.add_argument("--set", dest="overrides", action="append", default=[],
                        help="NODE.PARAM=VALUE passed to every launch; repeatable")
    parser.add_argument("--mode", choices=("both", "separate", "composed"), default="both")
    parser.add_argument("--repeat", type=int, default=1, help="runs per mode (the VM's timings scatter)")
    parser.add_argument("--no-recording-cost", action="store_true",
                        help="skip the runs without the recorder (the recording cost)")
    parser.add_argument("--json", action="store_true", help="print the figures as JSON (lines on stderr)")
    parser.add_argument("--against", metavar="REV",
                        help="also run commit REV (built in a temporary worktree), alternating with this tree, "
                             "and print this tree / REV")
    args = parser.parse_args()
    if args.repeat < 1 or args.duration <= 0:
        parser.error("--repeat must be >= 1 and --duration > 0")
    extra = [a for s in args.overrides for a in ("--set", s)]
    out = sys.stderr if args.json else sys.stdout
    if args.against is None:
        doc = measure(args, extra, {THIS: None}, out)
    else:
        with reference_tree(args.against) as env:
            doc = measure(args, extra, {THIS: None, args.against: env}, out)
    if args.json:
        print(json.dumps(doc, indent=1))


def machine() -> dict:
    """What the figures were measured on: cores, CPU model, kernel, Python; and the date (UTC)."""
    cpu = next((line.split(":", 1)[1].strip() for line in Path("/proc/cpuinfo").read_text().splitlines()
                if line.startswith("model name")), platform.processor()) if Path("/proc/cpuinfo").exists() else ""
    return {"cores": os.cpu_count(), "cpu": cpu, "kernel": platform.release(), "python": platform.python_version(),
            "date": time.strftime("%Y-%m-%d", time.gmtime())}


def measure(args: argparse.Namespace, extra: list[str], trees: dict[str, dict[str, str] | None], out) -> dict:
    """Run every mode ``args.repeat`` times, each run on every tree in turn, print the figures to ``out`` and
    return them as a JSON document."""
    def say(text: str) -> None:
        print(text, file=out, flush=True)

    doc: dict = {"machine": machine(), "scenario": args.scenario, "duration_s": args.duration, "runs": [],
                 "summary": []}
    say(f"scenario {args.scenario}, {args.duration:g} s simulated per run, {os.cpu_count()} cores")
    modes = {"both": (False, True), "separate": (False,), "composed": (True,)}[args.mode]
    records = (True,) if args.no_recording_cost else (True, False)
    physics = [physics_ms_per_frame(args.scenario, overrides=tuple(args.overrides))["total_ms"]]
    say(f"physics of a frame alone (no ROS): {physics[0]:.3f} ms")
    factors: dict[tuple[str, bool, bool], list[float]] = {}
    # the modes alternate run by run, so a slow spell of the machine falls on both
    runs = [(i, m) for i in range(args.repeat) for m in modes]
    for i, composed in runs:
        for record in (records if i % 2 == 0 else records[::-1]):  # recorded first in one pair, second in the next
            # ABBA order: a drift of the machine's speed within a pair does not favour one tree
            for tree, env in (list(trees.items()) if i % 2 == 0 else list(trees.items())[::-1]):
                r = run_once(args.scenario, args.duration, composed, extra, record, env)
                factors.setdefault((tree, composed, record), []).append(r["sim_s"] / r["steady_s"])
                doc["runs"].append({"tree": tree, "mode": _mode(composed), "recorded": record,
                                    "ms_per_frame": 1e3 * r["steady_s"] / r["frames"],
                                    "real_time_factor": r["sim_s"] / r["steady_s"],
                                    "real_time_factor_with_startup": r["sim_s"] / r["total_s"],
                                    "startup_shutdown_s": r["total_s"] - r["steady_s"]})
                label = ("composed (one process)" if composed else "separate processes    ") + \
                    _qualifiers(record, tree, trees)
                say(f"{label}: {1e3 * r['steady_s'] / r['frames']:.2f} ms per lockstep frame, "
                    f"real-time factor {r['sim_s'] / r['steady_s']:.1f}x steady "
                    f"({r['sim_s'] / r['total_s']:.1f}x incl. {r['total_s'] - r['steady_s']:.1f} s "
                    "start-up/shutdown)")
    physics.append(physics_ms_per_frame(args.scenario, overrides=tuple(args.overrides))["total_ms"])
    physics_ms = sum(physics) / len(physics)
    doc["physics_ms_per_frame"] = {"before": physics[0], "after": physics[1], "mean": physics_ms}
    say(f"physics of a frame alone (no ROS): {physics[1]:.3f} ms after the runs ({physics[0]:.3f} before)")
    for (tree, composed, record), values in factors.items():
        if tree != THIS or not record:
            continue
        ms = [r["ms_per_frame"] for r in doc["runs"] if r["tree"] == tree and r["mode"] == _mode(composed)
              and r["recorded"]]
        overhead = statistics.median(ms) / physics_ms
        doc.setdefault("overhead", []).append({"mode": _mode(composed), "ms_per_frame_median": statistics.median(ms),
                                               "graph_over_physics": overhead})
        say(f"{_mode(composed)}: {statistics.median(ms):.3f} ms a frame = {overhead:.2f} x the physics alone")
    if args.repeat > 1:  # the VM's speed scatters: the spread says how far one figure can be trusted
        for (tree, composed, record), values in factors.items():
            label = _mode(composed) + _qualifiers(record, tree, trees)
            doc["summary"].append({"tree": tree, "mode": _mode(composed), "recorded": record, "runs": len(values),
                                   "median": statistics.median(values), "min": min(values), "max": max(values)})
            say(f"{label}: median {statistics.median(values):.1f}x of {len(values)} runs "
                f"({min(values):.1f}-{max(values):.1f}x)")
    if not args.no_recording_cost:
        for tree in trees:
            for composed in modes:
                pairs = [a / b for a, b in zip(factors[(tree, composed, True)], factors[(tree, composed, False)])]
                ratio, interval = statistics.median(pairs), median_interval(pairs)
                doc.setdefault("recording_cost", []).append({
                    "tree": tree, "mode": _mode(composed), "recorded_over_unrecorded": ratio, "pair_ratios": pairs,
                    "interval": None if interval is None else {"low": interval[0], "high": interval[1],
                                                               "coverage": interval[2]}})
                bounds = ("" if interval is None else
                          f", {100 * interval[2]:.0f} % interval {interval[0]:.3f}-{interval[1]:.3f}, so the cost is "
                          f"{100 * (1 - interval[1]):.0f}-{100 * (1 - interval[0]):.0f} %")
                say(f"recording cost, {_mode(composed)}{_qualifiers(True, tree, trees)}: real-time factor recorded / "
                    f"not = {ratio:.3f} (median of {len(pairs)} pairs{bounds}; pair by pair "
                    f"{', '.join(f'{p:.2f}' for p in pairs)})")
    if len(trees) > 1:
        reference = list(trees)[1]
        for composed in modes:
            for record in records:
                ours, theirs = factors[(THIS, composed, record)], factors[(reference, composed, record)]
                pairs = ", ".join(f"{a / b:.2f}" for a, b in zip(ours, theirs))
                ratio = statistics.median(ours) / statistics.median(theirs)
                doc.setdefault("against", []).append({"reference": reference, "mode": _mode(composed),
                                                      "recorded": record, "median_ratio": ratio,
                                                      "pair_ratios": [a / b for a, b in zip(ours, theirs)]})
                say(f"{_mode(composed)}{'' if record else ', no recorder'}: this tree / "
                    f"{reference} = {ratio:.2f} (medians; run by run {pairs})")
                ours_s, theirs_s = (_startups(doc, tree, composed, record) for tree in (THIS, reference))
                gains = [a - b for a, b in zip(ours_s, theirs_s)]
                doc["against"][-1]["startup_shutdown_s_pair_differences"] = gains
                say(f"{_mode(composed)}{'' if record else ', no recorder'}: start-up and shutdown, this tree - "
                    f"{reference} = {statistics.median(gains):+.2f} s (median; run by run "
                    f"{', '.join(f'{g:+.2f}' for g in gains)})")
        if args.repeat < 3:  # docs/performance.md: one pair of the same commit gave 0.89
            say("(fewer than 3 pairs: a single pair's ratio scatters by 10 % or more on a busy or virtual "
                "machine; use --repeat 3 or more)")
    return doc


def median_interval(values: list[float], coverage: float = 0.9) -> tuple[float, float, float] | None:
    """(low, high, achieved coverage): the narrowest order-statistic interval (k-th smallest to k-th largest) that
    holds the median of the values' distribution with probability >= ``coverage`` whatever that distribution
    (binomial with p = 1/2); None when ``values`` are too few for that coverage (fewer than 5 for 90 %)."""
    n, ordered, best = len(values), sorted(values), None
    for k in range(1, n // 2 + 1):  # [x_(k), x_(n-k+1)] misses the median when fewer than k values lie below it
        achieved = 1 - 2 * sum(math.comb(n, j) for j in range(k)) / 2 ** n
        if achieved < coverage:
            break
        best = (ordered[k - 1], ordered[n - k], achieved)
    return best


def _startups(doc: dict, tree: str, composed: bool, record: bool) -> list[float]:
    """Start-up and shutdown times (s) of ``tree``'s runs of that mode, in run order."""
    return [r["startup_shutdown_s"] for r in doc["runs"]
            if r["tree"] == tree and r["mode"] == _mode(composed) and r["recorded"] == record]


def _mode(composed: bool) -> str:
    return "composed" if composed else "separate"


def _qualifiers(record: bool, tree: str, trees: Mapping[str, object]) -> str:
    """', no recorder' and the tree's name where they tell runs apart."""
    return ("" if record else ", no recorder") + ("" if len(trees) == 1 else f", {tree}")


if __name__ == "__main__":
    try:
        main()
    except KeyboardInterrupt:  # the launch in progress got the same Ctrl-C and stopped its graph
        print("graph benchmark: interrupted", file=sys.stderr)
        sys.exit(130)
