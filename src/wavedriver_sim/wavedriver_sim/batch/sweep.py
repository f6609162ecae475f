"""Parameter sweeps of the node graph: grid points, their cache keys, and running one point.

A sweep is the Cartesian product of ``--grid NODE.PARAM=V1,V2,...`` axes (x seeds).  One point is
one ``wavedriver launch --composed`` run plus its bag analysis (:func:`run_point`, executed on a
dask worker; the launcher claims a free ROS_DOMAIN_ID per run with its file locks, and discovery
stays on loopback).  A finished point is cached as ``DIR/cache/<key>.json``; the key hashes the
point's fully resolved parameters (every node's, after the scenario, the overrides and the
defaults) and the code version (:func:`code_version`), so a rerun or an interrupted sweep skips it.

This module does not import rclpy; validating a point against the node tables is the caller's
job (the tables import the nodes).
"""
from __future__ import annotations

import contextlib
import csv
import hashlib
import importlib
import io
import itertools
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from wavedriver_sim.atomic_file import save_figure_atomic, write_text_atomic
from wavedriver_sim.batch.engine import engine_info, open_client, run_points
from wavedriver_sim.code_version import code_version
from wavedriver_sim.errors import InputError, require
from wavedriver_sim.graph.launch.supervisor import die_with_parent
from wavedriver_sim.graph.manifest import load as load_manifest
from wavedriver_sim.graph.scenario import load_scenario
from wavedriver_sim.physics.conventions import SIGMA_10_PM

SEED_KEY = "/**.seed"
REPORTS = "reports"  # DIR/reports/<key>.html: each point's report
ERROR_TAIL_LINES = 12
POINT_TIMEOUT_S = 3600.0  # default wall-clock limit of one point's launch, s


@dataclass(frozen=True)
class Axis:
    """One swept parameter: ``key`` is ``NODE.PARAM`` (NODE a node name or ``/**``), values parsed as YAML."""

    key: str
    values: tuple[Any, ...]
    texts: tuple[str, ...]   # the values as given (what --set receives)


def parse_grid(text: str) -> Axis:
    """``NODE.PARAM=V1,V2,...`` -> Axis; InputError naming the problem."""
    key, sep, raw = text.partition("=")
    node, dot, param = key.rpartition(".")
    require(bool(sep and dot and node and param and raw),
            f"--grid expects NODE.PARAM=V1,V2,... (NODE a node name or '/**'), got {text!r}")
    texts = tuple(t.strip() for t in raw.split(","))
    require(all(texts), f"--grid {text!r}: empty value in the list")
    values = []
    for t in texts:
        try:
            values.append(yaml.safe_load(t))
        except yaml.YAMLError as exc:
            raise InputError(f"--grid {key}: value {t!r} is not valid YAML: {exc}") from exc
    require(len(set(texts)) == len(texts), f"--grid {key}: repeated value in {raw!r}")
    return Axis(key, tuple(values), texts)


def parse_seeds(text: str | None) -> tuple[int, ...] | None:
    """``1,2,3`` -> (1, 2, 3); None when not given."""
    if text is None:
        return None
    try:
        seeds = tuple(int(s) for s in text.split(","))
    except ValueError:
        raise InputError(f"--seeds expects comma-separated integers, got {text!r}") from None
    require(len(set(seeds)) == len(seeds), f"--seeds {text!r}: repeated seed")
    return seeds


@dataclass(frozen=True)
class Point:
    """One grid point: its swept values, seed (None: the scenario's) and ``--set`` overrides."""

    params: dict[str, Any]
    seed: int | None
    overrides: tuple[str, ...]


def grid_points(axes: Sequence[Axis], seeds: Sequence[int] | None) -> list[Point]:
    """Cartesian product of the axes (first axis slowest) x seeds (fastest)."""
    keys = [a.key for a in axes]
    require(len(set(keys)) == len(keys), f"--grid names a parameter twice: {', '.join(keys)}")
    require(not (seeds and SEED_KEY in keys), f"give the seeds either as --seeds or as --grid {SEED_KEY}=..., "
            "not both")
    points = []
    for combo in itertools.product(*[list(zip(a.values, a.texts)) for a in axes]):
        params = {a.key: v for a, (v, _) in zip(axes, combo)}
        overrides = tuple(f"{a.key}={t}" for a, (_, t) in zip(axes, combo))
        for seed in (seeds or (None,)):
            extra = () if seed is None else (f"{SEED_KEY}={seed}",)
            points.append(Point(params, seed, overrides + extra))
    return points


def point_key(resolved: Mapping[str, Any], code: str, extra: str = "") -> str:
    """Cache key: sha256 (20 hex) of the point's resolved per-node parameters, the code version and
    the name of the extra analysis (if any) the record holds."""
    text = json.dumps({"params": resolved, "code": code, "extra": extra}, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:20]


@dataclass(frozen=True)
class PointJob:
    """What a worker needs to run one point (plain data: it is pickled to the worker)."""

    key: str                 # the point's key at the client's code version (names its bag and log)
    resolved: dict[str, Any]  # every node's resolved parameters (the key's input)
    scenario: str            # scenario file, absolute path
    overrides: tuple[str, ...]
    duration_s: float | None
    out_dir: str             # the sweep's DIR
    keep_bag: bool
    params: dict[str, Any] = field(default_factory=dict)
    seed: int = 0
    extra: str = ""          # "module:function" called with the bag path; its JSON-ready result -> record["extra"]
    timeout_s: float = POINT_TIMEOUT_S  # wall-clock limit of the launch; then it is stopped and the point fails
    report: bool = False     # write the point's report.html (DIR/reports/<key>.html) from its analysis


def cache_path(out_dir: Path, key: str) -> Path:
    return Path(out_dir) / "cache" / f"{key}.json"


def load_cached(out_dir: Path, key: str) -> dict | None:
    """The cached record of a finished point, None if absent or unreadable (then it is rerun)."""
    path = cache_path(out_dir, key)
    try:
        record = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return record if record.get("status") == "ok" and record.get("key") == key else None


def store_cached(out_dir: Path, record: Mapping[str, Any]) -> None:
    """Cache a finished point's record under its key (written by the client, so a cluster whose
    workers do not share the client's filesystem still fills the client's cache)."""
    write_text_atomic(cache_path(out_dir, record["key"]), json.dumps(record, indent=1) + "\n")


def launch_env() -> dict[str, str]:
    """Environment of a point's launch: loopback discovery, no ROS_DOMAIN_ID (the launcher claims one)."""
    env = dict(os.environ)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.pop("ROS_DOMAIN_ID", None)
    env.setdefault("MPLBACKEND", "Agg")
    return env


def launch_failure(code: int, log: Path, lines: int = ERROR_TAIL_LINES) -> str:
    """What went wrong in a failed launch: its last ``error:`` line (if any), then the log's tail."""
    try:
        text = log.read_text(errors="replace").strip().splitlines()
    except OSError:
        text = []
    errors = [line.strip() for line in text if "error:" in line]
    head = f"launch exited with code {code}" + (f": {errors[-1]}" if errors else "")
    return head + f"\nlast lines of {log}:\n" + "\n".join(text[-lines:])


def _stop(proc: subprocess.Popen) -> None:
    """SIGINT a launch (it stops its graph and closes the bag), SIGKILL it after 30 s."""
    proc.send_signal(signal.SIGINT)
    try:
        proc.wait(timeout=30)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


def run_point(job: PointJob) -> dict:
    """Launch the point's graph and analyse its bag, on a worker; never raises.

    Returns the point record: key, params, seed, status ('ok'|'failed'), error, cached (False),
    wall_s (launch + analysis), analysis (the ``analyze --json`` summary without its curves, None on
    failure), code_version, ``report`` (with job.report: the point's report.html, relative to DIR, written
    from the same analysis, so it exists whether or not the bag is kept) and ``extra`` when the job names
    an extra analysis.  The key and code version are this worker's, read as the launch starts: if the
    sources changed since the sweep was set up, the record is cached under the code that ran.  Bag (with
    keep_bag), launch log and report are written under the job's DIR on the worker's host.
    """
    t0 = time.monotonic()
    out = Path(job.out_dir)
    code = code_version()
    record: dict[str, Any] = {"key": point_key(job.resolved, code, job.extra), "params": job.params,
                              "seed": job.seed, "status": "failed", "error": None, "cached": False, "wall_s": 0.0,
                              "analysis": None, "code_version": code}
    bag = out / "bags" / job.key
    log = out / "logs" / f"{job.key}.log"
    try:
        shutil.rmtree(bag, ignore_errors=True)  # left over by an interrupted run
        bag.parent.mkdir(parents=True, exist_ok=True)
        log.parent.mkdir(parents=True, exist_ok=True)
        argv = [sys.executable, "-m", "wavedriver_sim.cli", "launch", job.scenario, "--composed", "--bag", str(bag)]
        if job.duration_s is not None:
            argv += ["--duration", repr(job.duration_s)]
        for text in job.overrides:
            argv += ["--set", text]
        with open(log, "wb") as fh:
            proc = subprocess.Popen(argv, stdout=fh, stderr=subprocess.STDOUT, env=launch_env(),
                                    preexec_fn=die_with_parent)
            try:
                exit_code = proc.wait(timeout=job.timeout_s)
            except subprocess.TimeoutExpired:
                _stop(proc)
                raise RuntimeError(f"launch gave no result within {job.timeout_s:g} s wall: stopped; last lines of "
                                   f"{log}:\n" + "\n".join(log.read_text(errors="replace").splitlines()[-5:])) from None
            except BaseException:
                _stop(proc)
                raise
        if exit_code != 0:
            raise RuntimeError(launch_failure(exit_code, log))
        from wavedriver_sim.bag.analysis import analyse, bag_topics, summary
        from wavedriver_sim.bag.read import read_bag

        topics = bag_topics(bag)
        result = analyse(read_bag(bag, topics.names()), topics=topics)
        record["analysis"] = json.loads(json.dumps(summary(result, str(bag), etf_curves=False), default=float))
        if job.report:
            from wavedriver_sim.bag.figures import render_figures
            from wavedriver_sim.bag.report import write_report

            relative = Path(REPORTS) / f"{record['key']}.html"
            write_report(summary(result, str(bag)), render_figures(result), out / relative)
            record["report"] = str(relative)
        if job.extra:
            module, _, name = job.extra.partition(":")
            record["extra"] = json.loads(json.dumps(getattr(importlib.import_module(module), name)(bag),
                                                    default=float))
        record["status"] = "ok"
    except Exception as exc:  # a failing point is a result, not a crash of the sweep
        record["error"] = f"{type(exc).__name__}: {exc}" if not isinstance(exc, (RuntimeError, InputError)) \
            else str(exc)
    finally:
        if not job.keep_bag:
            shutil.rmtree(bag, ignore_errors=True)
    record["wall_s"] = round(time.monotonic() - t0, 3)
    return record


def science_loop(analysis: Mapping[str, Any] | None) -> dict | None:
    """The science-path loop of an analysis summary: 'hbdm' (HBDM on) else 'science' (M1 only)."""
    loops = (analysis or {}).get("loops", {})
    return loops.get("hbdm") or loops.get("science")


def closed_loop_wfe_pm(record: Mapping[str, Any]) -> float | None:
    loop = science_loop(record.get("analysis"))
    return None if loop is None else loop.get("closed_loop_wfe_pm")


# ---- a sweep: its points planned, run on the engine (cached), and its results written ----

def resolve_point(scenario: Path, overrides: Sequence[str], duration_s: float | None) -> dict[str, Any]:
    """Every node's validated parameters for one point (InputError naming a bad value)."""
    return load_scenario(scenario, load_manifest().tables(), overrides, duration_s).nodes


def plan(scenario: Path, axes: Sequence[Axis], seeds: Sequence[int] | None, fixed: Sequence[str],
         duration_s: float | None, out: Path, keep_bags: bool, extra: str = "",
         timeout_s: float = POINT_TIMEOUT_S, report: bool = False) -> list[PointJob]:
    """One job per grid point, every point validated first (InputError before anything runs)."""
    return [job_for(scenario, dict(point.params), (*fixed, *point.overrides), duration_s, out, keep_bags, extra,
                    timeout_s, report) for point in grid_points(axes, seeds)]


def job_for(scenario: Path, params: dict[str, Any], overrides: Sequence[str], duration_s: float | None, out: Path,
            keep_bag: bool = False, extra: str = "", timeout_s: float = POINT_TIMEOUT_S,
            report: bool = False) -> PointJob:
    """The validated job of one point (``params``: what the point's table shows of it)."""
    resolved = resolve_point(scenario, overrides, duration_s)
    seed = int(next(iter(resolved.values()))["seed"])
    return PointJob(key=point_key(resolved, code_version(), extra), resolved=resolved,
                    scenario=str(scenario.resolve()), overrides=tuple(overrides), duration_s=duration_s,
                    out_dir=str(out.resolve()), keep_bag=keep_bag, params=params, seed=seed, extra=extra,
                    timeout_s=timeout_s, report=report)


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
        if cached is not None and job.report and not (cached.get("report") and (out / cached["report"]).is_file()):
            cached = None  # asked for a report the cached point has not got: run it again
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


CSV_FIXED = ("status", "cached", "wall_s", "closed_loop_wfe_pm", "open_loop_wfe_pm", "sigma_n_pm", "meets_sigma10",
             "m1_closed_loop_wfe_pm", "error", "key", "report", "analysis")


def index_html(doc: dict, keys: Sequence[str]) -> str:
    """index.html: one row per point (parameters, seed, status, science-path closed-loop WFE, verdict) linking its
    report where it has one."""
    import html

    def cell(text: Any) -> str:
        return f"<td>{html.escape('' if text is None else str(text))}</td>"

    rows = []
    for p in doc["points"]:
        loop = science_loop(p.get("analysis")) or {}
        wfe = loop.get("closed_loop_wfe_pm")
        link = (f'<td><a href="{html.escape(p["report"])}">report</a></td>' if p.get("report")
                else "<td>no report</td>")
        rows.append("<tr>" + "".join(cell(p["params"].get(k)) for k in keys) + cell(p["seed"]) + cell(p["status"])
                    + cell("n/a" if wfe is None else f"{wfe:.4g}")
                    + cell({True: "meets", False: "fails"}.get(bool(loop["meets_sigma10"]), "n/a")
                           if loop.get("meets_sigma10") is not None else "n/a") + link
                    + cell(p.get("error") or "") + "</tr>")
    head = "".join(f"<th>{html.escape(h)}</th>" for h in (*keys, "seed", "status", "closed WFE [pm]",
                                                            f"sigma_10 = {SIGMA_10_PM:g} pm", "report", "error"))
    return ("<!DOCTYPE html><html lang=en><head><meta charset=utf-8><title>WaveDriver sweep</title><style>"
            "body{font-family:system-ui,sans-serif;margin:1.5em}table{border-collapse:collapse}"
            "td,th{border:1px solid #ccc;padding:.2em .5em}</style></head><body><h1>WaveDriver sweep</h1>"
            f"<p>code version {html.escape(str(doc.get('code_version')))}; {len(doc['points'])} points; "
            "<a href=results.csv>results.csv</a>, <a href=results.json>results.json</a>, "
            "<a href=wfe_vs_params.png>wfe_vs_params.png</a></p>"
            f"<table><thead><tr>{head}</tr></thead><tbody>{''.join(rows)}</tbody></table></body></html>\n")


def write_results(doc: dict, out: Path) -> None:
    """results.json, results.csv, index.html (each point's report linked) and wfe_vs_params.png in ``out``."""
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
                         p.get("report"), json.dumps(p.get("analysis"))])
    write_text_atomic(out / "results.csv", rows.getvalue())
    write_text_atomic(out / "index.html", index_html(doc, keys))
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

