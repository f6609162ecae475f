"""``wavedriver sweep``: run the node graph over a parameter grid on dask.distributed.

Every point is one ``--composed`` launch plus its analysis, on a worker of the engine
(:mod:`wavedriver_sim.batch.engine`).  Writes to --out: ``results.csv``, ``results.json`` (the --json
document), ``wfe_vs_params.png`` (science-path closed-loop WFE vs each swept parameter, with the
sigma_10 line), ``cache/`` (finished points), ``logs/`` (each launch's output) and, with
--keep-bags, ``bags/``.  Exit code 0 when every point succeeded, 1 when some failed (their
errors are in the table), 2 on bad input (nothing run).
"""
from __future__ import annotations

import argparse
import contextlib
import csv
import io
import json
import math
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from wavedriver_sim.atomic_file import save_figure_atomic, write_text_atomic
from wavedriver_sim.batch.engine import (
    add_engine_arguments,
    check_engine_arguments,
    engine_info,
    open_client,
    run_points,
)
from wavedriver_sim.batch.sweep import (
    POINT_TIMEOUT_S,
    Axis,
    PointJob,
    closed_loop_wfe_pm,
    grid_points,
    load_cached,
    parse_grid,
    parse_seeds,
    point_key,
    run_point,
    science_loop,
    store_cached,
)
from wavedriver_sim.code_version import code_version
from wavedriver_sim.errors import require
from wavedriver_sim.graph.launch.runner import resolve_scenario
from wavedriver_sim.graph.manifest import load as load_manifest  # the graph's nodes and their parameter tables
from wavedriver_sim.graph.scenario import load_scenario
from wavedriver_sim.physics.conventions import SIGMA_10_PM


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
    parser.add_argument("--json", action="store_true", help="print the results document as JSON")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def resolve_point(scenario: Path, overrides: Sequence[str], duration_s: float | None) -> dict[str, Any]:
    """Every node's validated parameters for one point (InputError naming a bad value)."""
    return load_scenario(scenario, load_manifest().tables(), overrides, duration_s).nodes


def plan(scenario: Path, axes: Sequence[Axis], seeds: Sequence[int] | None, fixed: Sequence[str],
         duration_s: float | None, out: Path, keep_bags: bool, extra: str = "",
         timeout_s: float = POINT_TIMEOUT_S) -> list[PointJob]:
    """One job per grid point, every point validated first (InputError before anything runs)."""
    return [job_for(scenario, dict(point.params), (*fixed, *point.overrides), duration_s, out, keep_bags, extra,
                    timeout_s) for point in grid_points(axes, seeds)]


def job_for(scenario: Path, params: dict[str, Any], overrides: Sequence[str], duration_s: float | None, out: Path,
            keep_bag: bool = False, extra: str = "", timeout_s: float = POINT_TIMEOUT_S) -> PointJob:
    """The validated job of one point (``params``: what the point's table shows of it)."""
    resolved = resolve_point(scenario, overrides, duration_s)
    seed = int(next(iter(resolved.values()))["seed"])
    return PointJob(key=point_key(resolved, code_version(), extra), resolved=resolved,
                    scenario=str(scenario.resolve()), overrides=tuple(overrides), duration_s=duration_s,
                    out_dir=str(out.resolve()), keep_bag=keep_bag, params=params, seed=seed, extra=extra,
                    timeout_s=timeout_s)


def sweep(jobs: Sequence[PointJob], out: Path, workers: int | None = None, scheduler: str | None = None,
          progress: bool = True, client: Any = None) -> dict:
    """Run the jobs not in the cache; return the results document (points in grid order).

    ``client``: an open dask client to use (else one is opened from ``workers``/``scheduler``,
    only if some point is not cached).
    """
    records: list[dict | None] = [None] * len(jobs)
    todo = []
    for i, job in enumerate(jobs):
        cached = load_cached(out, job.key)
        if cached is not None:
            records[i] = {**cached, "params": job.params, "seed": job.seed, "cached": True}
        else:
            todo.append(i)
    engine = {"scheduler": None, "workers": 0}
    try:
        if todo:
            with contextlib.nullcontext(client) if client is not None else open_client(workers, scheduler) as cl:
                engine = engine_info(cl).to_json_dict()
                for j, record in run_points(cl, run_point, [jobs[i] for i in todo], description="sweep",
                                            already_done=len(jobs) - len(todo), progress=progress):
                    if record["key"] != jobs[todo[j]].key:
                        record["note"] = "sources changed while the sweep ran: cached under the code that ran"
                    if record["status"] == "ok":
                        store_cached(out, record)
                    records[todo[j]] = record
    finally:
        doc = {"points": [r for r in records if r is not None], "engine": engine,
               "code_version": code_version(), "sigma10_pm": SIGMA_10_PM,
               "complete": all(r is not None for r in records)}
        if doc["points"]:  # nothing half-written when no point finished (e.g. no scheduler to connect to)
            write_results(doc, out)
    return doc


SIGMA10_VERDICT: dict[bool | None, str] = {True: "meets", False: "fails"}  # table column, n/a when unknown
CSV_FIXED = ("status", "cached", "wall_s", "closed_loop_wfe_pm", "open_loop_wfe_pm", "sigma_n_pm", "meets_sigma10",
             "m1_closed_loop_wfe_pm", "error", "key", "analysis")


def write_results(doc: dict, out: Path) -> None:
    """results.json, results.csv and wfe_vs_params.png in ``out``."""
    out.mkdir(parents=True, exist_ok=True)
    write_text_atomic(out / "results.json", json.dumps(doc, indent=1) + "\n")
    keys = list(dict.fromkeys(k for p in doc["points"] for k in p["params"]))
    rows = io.StringIO(newline="")
    writer = csv.writer(rows)
    writer.writerow([*keys, "seed", *CSV_FIXED])
    for p in doc["points"]:
        loop = science_loop(p.get("analysis")) or {}
        m1 = ((p.get("analysis") or {}).get("loops") or {}).get("m1_metrology") or {}
        writer.writerow([*(p["params"].get(k) for k in keys), p["seed"], p["status"], p["cached"], p["wall_s"],
                         loop.get("closed_loop_wfe_pm"), loop.get("open_loop_wfe_pm"), loop.get("sigma_n_pm"),
                         loop.get("meets_sigma10"), m1.get("closed_loop_wfe_pm"), p["error"], p["key"],
                         json.dumps(p.get("analysis"))])
    write_text_atomic(out / "results.csv", rows.getvalue())
    if keys:
        plot_wfe(doc, keys, out / "wfe_vs_params.png")


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)


def plot_wfe(doc: dict, keys: Sequence[str], path: Path) -> None:
    """One panel per swept parameter: every finished point's closed-loop WFE, the median per value, sigma_10."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    measured = [(p, wfe) for p in doc["points"] if p["status"] == "ok" and (wfe := closed_loop_wfe_pm(p)) is not None]
    fig, axes = plt.subplots(1, len(keys), figsize=(4.5 * len(keys) + 0.8, 4), squeeze=False, layout="constrained")
    for ax, key in zip(axes[0], keys):
        values = list(dict.fromkeys(p["params"][key] for p in doc["points"]))
        numeric = all(_is_number(v) for v in values)
        xpos = {v: (float(v) if numeric else i) for i, v in enumerate(values)}
        xs = [xpos[p["params"][key]] for p, _ in measured]
        ys = [wfe for _, wfe in measured]
        ax.plot(xs, ys, "o", ms=4, alpha=0.6, label="points")
        medians = []
        for v in values:
            at = sorted(wfe for p, wfe in measured if p["params"][key] == v)
            if at:
                medians.append((xpos[v], at[len(at) // 2] if len(at) % 2 else 0.5 * (at[len(at) // 2 - 1]
                                                                                        + at[len(at) // 2])))
        if medians:
            medians.sort()
            ax.plot(*zip(*medians), "-", color="tab:blue", lw=1, label="median over the other axes and seeds")
        failed = [xpos[p["params"][key]] for p in doc["points"] if p["status"] != "ok"]
        if failed:
            ax.plot(failed, [SIGMA_10_PM] * len(failed), "x", color="red", label="failed")
        ax.axhline(SIGMA_10_PM, color="grey", ls="--", label=f"sigma_10 = {SIGMA_10_PM:g} pm")
        if not numeric:
            ax.set_xticks(list(xpos.values()), [str(v) for v in values])
        if ys and min(ys) > 0:
            ax.set_yscale("log")
        ax.set_xlabel(key)
        ax.set_ylabel("closed-loop WFE, pm rms per mode")
        ax.legend(fontsize=7)
    fig.suptitle("science-path closed-loop WFE (/telescope/residual) per sweep point", fontsize=10)
    save_figure_atomic(fig, path, dpi=110)
    plt.close(fig)


def text_table(doc: dict) -> str:
    keys = list(dict.fromkeys(k for p in doc["points"] for k in p["params"]))
    head = [*keys, "seed", "status", "cached", "wall [s]", "closed WFE [pm]", "sigma_10"]
    rows = []
    for p in doc["points"]:
        wfe = closed_loop_wfe_pm(p)
        loop = science_loop(p.get("analysis")) or {}
        rows.append([*(str(p["params"].get(k)) for k in keys), str(p["seed"]), p["status"],
                     "yes" if p["cached"] else "no", f"{p['wall_s']:.1f}", "n/a" if wfe is None else f"{wfe:.3g}",
                     SIGMA10_VERDICT.get(loop.get("meets_sigma10"), "n/a")])
    widths = [max(len(h), *(len(r[i]) for r in rows)) if rows else len(h) for i, h in enumerate(head)]
    lines = ["  ".join(h.rjust(w) for h, w in zip(head, widths))]
    lines += ["  ".join(c.rjust(w) for c, w in zip(r, widths)) for r in rows]
    for p in doc["points"]:
        if p["error"]:
            lines.append(f"point {p['params']} seed {p['seed']} failed: {p['error']}")
    eng = doc["engine"]
    lines.append(f"engine: {eng['workers']} worker(s) at {eng['scheduler']}" if eng["scheduler"]
                 else "engine: not started (every point from the cache)")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    check_engine_arguments(args)
    axes = [parse_grid(text) for text in args.grid]
    seeds = parse_seeds(args.seeds)
    scenario = resolve_scenario(args.scenario)
    require(not args.out.exists() or args.out.is_dir(), f"--out {args.out} exists and is not a directory")
    require(args.point_timeout > 0, f"--point-timeout must be > 0 s, got {args.point_timeout!r}")
    jobs = plan(scenario, axes, seeds, args.overrides, args.duration, args.out, args.keep_bags,
                timeout_s=args.point_timeout)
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
