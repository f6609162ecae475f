"""``wavedriver reproduce --out DIR``: run every paper result and write a report comparing ours with the paper's.

Each study (see :mod:`wavedriver_sim.batch.reproduce`) runs the same ``wavedriver`` commands a user would,
one study per worker of the engine (a local dask cluster, or ``--scheduler``).  Writes to DIR:
``REPORT.md`` (one row per paper result: paper, ours, ratio, verdict, reason, command, and the report.html of
each graph run behind it: ``analyze --report``, a sweep's ``reports/``),
``reproduce.json`` (the ``--json`` document), ``ratios.png`` and one directory per study with its
own JSON, figures and ``log.txt``.  ``--quick`` runs fewer frames and coarser grids, stated per
study in the report.  Exit code 0 when every row was computed, 1 when a study failed (its rows say
why), 2 on bad input.
"""
from __future__ import annotations

import argparse
import datetime
import json
import sys
import time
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
from wavedriver_sim.batch.reproduce import Row, Study, StudyJob, discover, order_rows, row_from_json, run_study, select
from wavedriver_sim.code_version import code_version
from wavedriver_sim.errors import require


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", type=Path, metavar="DIR", help="report, figures and every study's output")
    parser.add_argument("--quick", action="store_true",
                        help="fewer frames, shorter runs and coarser grids (the report says which)")
    parser.add_argument("--only", metavar="ID,...", help="only the studies holding these row ids or study names")
    parser.add_argument("--list", action="store_true", help="list the studies and their row ids, run nothing")
    parser.add_argument("--json", action="store_true", help="also print the JSON document to stdout")
    add_engine_arguments(parser, serial=True)


def _fmt(value: Any, unit: str = "") -> str:
    if value is None:
        return "–"
    if isinstance(value, float):
        text = f"{value:.4g}"
    else:
        text = str(value)
    return f"{text} {unit}".strip() if unit and isinstance(value, (int, float)) else text


def _ratio_text(row: Row) -> str:
    if row.ratio is not None:
        return f"{row.ratio:.3g}"
    if row.difference is not None:
        return f"{row.difference:+.2f} {row.unit}"
    return "–"


def _cell(text: str) -> str:
    return text.replace("|", "\\|").replace("\n", " ")


MAX_REPORT_LINKS = 3  # a row links this many run reports at most; the rest are in "Run reports"


def _report_links(reports: Sequence[str]) -> str:
    if not reports:
        return "–"
    if len(reports) > MAX_REPORT_LINKS:
        return f"{len(reports)} runs: see Run reports"
    return ", ".join(f"[{Path(r).parent.name if Path(r).name == 'report.html' else Path(r).stem}]({r})"
                     for r in reports)


def report_markdown(rows: Sequence[Row], studies: Sequence[Study], meta: dict[str, Any]) -> str:
    """REPORT.md: the summary table (each row linking the run reports of its study), the commands, the quick-mode
    settings, the figures and the run reports."""
    reports: dict[str, list[str]] = meta.get("reports", {})
    study_of = {rid: s.name for s in studies for rid in s.row_ids}
    counts = {v: sum(r.verdict == v for r in rows) for v in ("agrees", "differs", "failed")}
    lines = [
        "# WaveDriver: the paper's results, reproduced",
        "",
        f"- mode: **{meta['mode']}**; {meta['engine']['workers']} worker(s) at {meta['engine']['scheduler']}; "
        f"wall time {meta['wall_time_s']:.0f} s; code {meta['code_version'][:12]}; {meta['date']}",
        f"- {counts['agrees']} rows agree with the paper within their tolerance, {counts['differs']} differ, "
        f"{counts['failed']} failed.",
        "- *ours* is first principles (this code's default); *ours, paper's convention* is the same quantity "
        "under the convention named in the row's reason, where the two differ. Ratio is ours / paper "
        "(a difference for magnitudes).",
        "",
        "| id | quantity | paper | ours | ratio | tolerance | verdict | ours, paper's convention | verdict there "
        "| reason | run report |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        paper = r.paper_text or _fmt(r.paper, r.unit)
        tol = r.tolerance.describe(r.unit) if r.tolerance else "–"
        reason = r.reason + (f". Paper's convention: {r.convention}" if r.convention else "")
        if r.error:
            reason = f"failed: {r.error.splitlines()[0]}"
        lines.append("| " + " | ".join(_cell(c) for c in (
            f"`{r.id}`", r.quantity, paper, _fmt(r.ours, r.unit), _ratio_text(r), tol, f"**{r.verdict}**",
            _fmt(r.ours_paper_convention, r.unit), r.verdict_paper_convention or "–", reason,
            _report_links(reports.get(study_of.get(r.id, ""), [])))) + " |")
    lines += ["", "## Commands", "", "DIR is this report's directory.", "", "| id | command |", "|---|---|"]
    lines += [f"| `{r.id}` | `{_cell(r.command)}` |" for r in rows]
    if meta["mode"] == "quick":
        lines += ["", "## What --quick changes", ""]
        lines += [f"- **{s.name}**: {s.quick_note}" for s in studies if s.quick_note]
    for r in rows:
        table = r.details.get("convergence_table") if not r.error else None
        if table:
            lines += ["", f"## Numerical convergence (`{r.id}`)", "",
                      "Each figure with the default numerics and with every resolution refined; a figure that moves "
                      "by more than the tolerance is unconverged, one with a mode below the SVD cutoff is not sensed.",
                      "", "| " + " | ".join(k.replace("_pm", " (pm)").replace("_", " ") for k in table[0]) + " |",
                      "|" + "---|" * len(table[0])]
            lines += ["| " + " | ".join(_cell(_fmt(v)) for v in t.values())
                      + " |" for t in table]
    lines += ["", "## Figures", "", "![ours against the paper](ratios.png)", ""]
    for name, files in meta["figures"].items():
        if files:
            lines.append(f"- {name}: " + ", ".join(f"[{Path(f).name}]({f})" for f in files))
    if any(reports.values()):
        lines += ["", "## Run reports", "", "One page per graph run (`wavedriver analyze --report`): its scenario, "
                  "loops against sigma_10, error transfer functions measured against their models, PSDs and notes.",
                  ""]
        for name, files in reports.items():
            if files:
                lines.append(f"- {name}: " + ", ".join(f"[{f}]({f})" for f in files))
    failed = [r for r in rows if r.error]
    if failed:
        lines += ["", "## Failures", ""]
        for r in failed:
            lines += [f"### `{r.id}`", "", "```", r.error, "```", ""]
    return "\n".join(lines) + "\n"


def plot_ratios(rows: Sequence[Row], path: Path) -> None:
    """ours / paper (log axis) and ours - paper for magnitudes, coloured by verdict, tolerance bands shaded."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colours = {"agrees": "tab:green", "differs": "tab:red", "failed": "tab:gray"}
    ratio_rows = [r for r in rows if r.ratio is not None and r.ratio > 0]
    diff_rows = [r for r in rows if r.difference is not None]
    fig, axes = plt.subplots(1, 2, figsize=(12, 0.45 * max(len(ratio_rows), len(diff_rows), 4) + 1.5),
                             gridspec_kw={"width_ratios": [3, 2]})
    for ax, picked, value, xlabel, ref in (
            (axes[0], ratio_rows, lambda r: r.ratio, "ours / paper", 1.0),
            (axes[1], diff_rows, lambda r: r.difference, "ours - paper (mag)", 0.0)):
        for i, r in enumerate(picked):
            tol = r.tolerance.value if r.tolerance else 0.0
            lo, hi = (ref - tol, ref + tol) if r.tolerance and r.tolerance.kind == "absolute" else (1 - tol, 1 + tol)
            ax.plot([lo, hi], [i, i], color="0.85", lw=8, solid_capstyle="butt")
            ax.plot(value(r), i, "o", color=colours[r.verdict])
            if r.ours_paper_convention is not None and isinstance(r.paper, (int, float)) and r.paper:
                conv = (r.ours_paper_convention / r.paper if r.ratio is not None
                        else r.ours_paper_convention - r.paper)
                if conv > 0 or r.ratio is None:
                    ax.plot(conv, i, "D", mfc="none", color=colours[r.verdict_paper_convention or "failed"])
        ax.axvline(ref, color="k", lw=0.8)
        ax.set_yticks(range(len(picked)), [r.id for r in picked])
        ax.invert_yaxis()
        ax.set_xlabel(xlabel)
        ax.grid(axis="x", alpha=0.3)
    axes[0].set_xscale("log")
    axes[0].set_title("dots: first principles; diamonds: paper's convention")
    axes[1].set_title("magnitudes")
    fig.tight_layout()
    save_figure_atomic(fig, path, dpi=110)
    plt.close(fig)


def study_figures(out: Path, studies: Sequence[Study]) -> dict[str, list[str]]:
    """PNGs each study wrote, relative to ``out``."""
    return {s.name: sorted(str(p.relative_to(out)) for p in (out / s.name).rglob("*.png")) for s in studies}


def study_reports(out: Path, studies: Sequence[Study]) -> dict[str, list[str]]:
    """The run reports each study left (``report.html`` of ``analyze --report``, a sweep's ``reports/*.html``),
    relative to ``out``."""
    found = {}
    for s in studies:
        base = out / s.name
        files = set(base.rglob("report.html")) | {p for p in base.rglob("*.html") if p.parent.name == "reports"}
        found[s.name] = sorted(str(p.relative_to(out)) for p in files)
    return found


def text_summary(rows: Sequence[Row]) -> str:
    width = max(len(r.id) for r in rows)
    lines = []
    for r in rows:
        paper = r.paper_text or _fmt(r.paper, r.unit)
        lines.append(f"{r.id:<{width}}  {r.verdict:<7}  paper {paper:<14} ours {_fmt(r.ours, r.unit):<14} "
                     f"{_ratio_text(r)}")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    check_engine_arguments(args)
    studies = discover()
    only = [x.strip() for x in args.only.split(",") if x.strip()] if args.only else None
    chosen = select(studies, only)
    if args.list:
        for s in studies:
            print(f"{s.name}: {', '.join(s.row_ids)}")
        return 0
    require(args.out is not None, "--out DIR is required (where the report and the studies' outputs go)")
    out: Path = args.out.resolve()
    out.mkdir(parents=True, exist_ok=True)
    mode = "quick" if args.quick else "full"
    jobs = [StudyJob(s.name, str(out / s.name), args.quick) for s in sorted(chosen, key=lambda s: -s.weight)]
    print(f"[reproduce] {mode}: {len(jobs)} studies, {sum(len(s.row_ids) for s in chosen)} rows -> {out}",
          file=sys.stderr)
    t0 = time.monotonic()
    results: list[dict[str, Any]] = []
    if args.serial:
        engine = {"scheduler": "in-process", "workers": 1}
        for job in jobs:
            print(f"[reproduce] {job.name}", file=sys.stderr)
            results.append(run_study(job))
    else:
        with open_client(args.workers, args.scheduler) as client:
            engine = engine_info(client).to_json_dict()
            for _, result in run_points(client, run_study, jobs, description="studies"):
                results.append(result)
                print(f"[reproduce] {result['study']} done in {result['wall_time_s']:.0f} s", file=sys.stderr)
    rows = order_rows([row_from_json(d) for res in results for d in res["rows"]], studies)
    meta = {"mode": mode, "engine": engine, "wall_time_s": time.monotonic() - t0, "code_version": code_version(),
            "date": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
            "figures": study_figures(out, chosen), "reports": study_reports(out, chosen),
            "studies": {res["study"]: {"wall_time_s": res["wall_time_s"], "commands": res["commands"]}
                        for res in results}}
    plot_ratios(rows, out / "ratios.png")
    write_text_atomic(out / "REPORT.md", report_markdown(rows, chosen, meta))
    doc = {"rows": [r.to_json_dict() for r in rows], "mode": mode,
           "quick_notes": {s.name: s.quick_note for s in chosen}, **meta}
    write_text_atomic(out / "reproduce.json", json.dumps(doc, indent=1, allow_nan=False))
    print(text_summary(rows), file=sys.stderr)
    print(f"[reproduce] report: {out / 'REPORT.md'} ({doc['wall_time_s']:.0f} s)", file=sys.stderr)
    if args.json:
        print(json.dumps(doc, allow_nan=False))
    return 1 if any(r.verdict == "failed" for r in rows) else 0


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="wavedriver reproduce", description=__doc__.splitlines()[0])
    add_arguments(parser)
    return run(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
