"""``wavedriver sweep``: run the node graph over a parameter grid on dask.distributed.

Every point is one ``--composed`` launch plus its analysis, on a worker of the engine
(:mod:`wavedriver_sim.batch.engine`).  Writes to --out: ``results.csv``, ``results.json`` (the --json
document), ``index.html`` (every point, linking its report), ``wfe_vs_params.png`` (science-path
closed-loop WFE vs each swept parameter, with the sigma_10 line), ``reports/`` (each point's report.html,
written by its worker from the analysis it makes, so with or without --keep-bags; --no-reports skips them),
``cache/`` (finished points), ``logs/`` (each launch's output) and, with --keep-bags, ``bags/``.  Exit code
0 when every point succeeded, 1 when some failed (their errors are in the table), 2 on bad input (nothing run).
"""
from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path

from wavedriver_sim.batch.engine import (
    add_engine_arguments,
    check_engine_arguments,
)
from wavedriver_sim.batch.sweep import (
    POINT_TIMEOUT_S,
    closed_loop_wfe_pm,
    parse_grid,
    parse_seeds,
    plan,
    science_loop,
    sweep,
)
from wavedriver_sim.code_version import code_version
from wavedriver_sim.errors import require
from wavedriver_sim.graph.launch.plan import resolve_scenario


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scenario", nargs="?", help="scenario YAML file or installed name (default: default)")
    parser.add_argument("--grid", action="append", default=[], required=True, metavar="NODE.PARAM=V1,V2,...",
                        help="one swept parameter and its values (NODE a node name or '/**', as for launch --set); "
                             "repeatable: the sweep is the Cartesian product")
    parser.add_argument("--seeds", metavar="1,2,3", help="seeds to run every grid point with (default: the "
                        "scenario's seed)")
    parser.add_argument("--duration", type=float, metavar="S", help="simulated seconds per point (default: the "
                        "scenario's duration_s)")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="NODE.PARAM=VALUE",
                        help="a fixed override applied to every point; repeatable")
    parser.add_argument("--out", type=Path, required=True, metavar="DIR",
                        help="results, plot, cache (a rerun into the same DIR resumes) and logs")
    parser.add_argument("--point-timeout", type=float, default=POINT_TIMEOUT_S, metavar="S",
                        help=f"wall-clock limit of one point's launch, s; then it is stopped and the point fails "
                             f"(default {POINT_TIMEOUT_S:g})")
    add_engine_arguments(parser)
    parser.add_argument("--keep-bags", action="store_true", help="keep every point's bag under DIR/bags")
    parser.add_argument("--no-reports", action="store_true", help="no report.html per point (DIR/reports/<key>.html "
                        "otherwise, linked from DIR/index.html)")
    parser.add_argument("--json", action="store_true", help="print the results document as JSON")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


SIGMA10_VERDICT: dict[bool | None, str] = {True: "meets", False: "fails"}  # table column, n/a when unknown


def text_table(doc: dict) -> str:
    keys = list(dict.fromkeys(k for p in doc["points"] for k in p["params"]))
    head = [*keys, "seed", "status", "cached", "wall [s]", "closed WFE [pm]", "sigma_10", "report"]
    rows = []
    for p in doc["points"]:
        wfe = closed_loop_wfe_pm(p)
        loop = science_loop(p.get("analysis")) or {}
        rows.append([*(str(p["params"].get(k)) for k in keys), str(p["seed"]), p["status"],
                     "yes" if p["cached"] else "no", f"{p['wall_s']:.1f}", "n/a" if wfe is None else f"{wfe:.3g}",
                     SIGMA10_VERDICT.get(loop.get("meets_sigma10"), "n/a"), p.get("report") or "-"])
    widths = [max(len(h), *(len(r[i]) for r in rows)) if rows else len(h) for i, h in enumerate(head)]
    lines = ["  ".join(h.rjust(w) for h, w in zip(head, widths))]
    lines += ["  ".join(c.rjust(w) for c, w in zip(r, widths)) for r in rows]
    for p in doc["points"]:
        if p["error"]:
            lines.append(f"point {p['params']} seed {p['seed']} failed: {p['error']}")
    eng = doc["engine"]
    lines.append(f"engine: {eng['workers']} worker(s) at {eng['scheduler']}" if eng["scheduler"]
                 else "engine: not started (every point from the cache)")
    if any(p.get("report") for p in doc["points"]):
        lines.append("reports (relative to the sweep's directory) are linked from index.html")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    check_engine_arguments(args)
    axes = [parse_grid(text) for text in args.grid]
    seeds = parse_seeds(args.seeds)
    scenario = resolve_scenario(args.scenario)
    require(not args.out.exists() or args.out.is_dir(), f"--out {args.out} exists and is not a directory")
    require(args.point_timeout > 0, f"--point-timeout must be > 0 s, got {args.point_timeout!r}")
    jobs = plan(scenario, axes, seeds, args.overrides, args.duration, args.out, args.keep_bags,
                timeout_s=args.point_timeout, report=not args.no_reports)
    print(f"[sweep] {len(jobs)} point(s) of {scenario.stem}, code version {code_version()}, results in {args.out}",
          file=sys.stderr)
    doc = sweep(jobs, args.out, args.workers, args.scheduler, progress=not args.no_progress)
    print(json.dumps(doc, indent=1) if args.json else text_table(doc))
    return 0 if all(p["status"] == "ok" for p in doc["points"]) else 1


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m wavedriver_sim.cli.sweep``: the same as ``wavedriver sweep``."""
    from wavedriver_sim.errors import InputError

    parser = argparse.ArgumentParser(prog="wavedriver sweep", description=__doc__.splitlines()[0])
    add_arguments(parser)
    args = parser.parse_args(argv)
    try:
        return run(args)
    except InputError as exc:
        print(f"wavedriver sweep: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("wavedriver sweep: interrupted (finished points are cached; rerun to resume)", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
