"""``wavedriver analyze BAG``: residual PSDs, integrated WFE, sigma_n, the loops' error transfer functions and the
sigma_10 verdict of a run.

Reads the bag with no ROS runtime, writes summary.json (with every loop's raw and log-binned PSDs and its measured
and modelled ETF) and the figures (etf_<loop>.png, psd_<loop>.png, timeseries.png, summary.png; see
wavedriver_sim.bag.figures) to --out (default: <BAG>_analysis next to the bag), with --report a self-contained
report.html (wavedriver_sim.bag.report), and prints a short summary (or the JSON with --json).  A missing,
truncated or corrupt bag is an error naming the problem (exit 2); a bag readable only in part is analysed as far
as it goes and the notes say what was lost.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from wavedriver_sim.atomic_file import write_text_atomic
from wavedriver_sim.bag.analysis import analyse, bag_topics, json_text, summary
from wavedriver_sim.bag.read import read_bag

REPORT = "report.html"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("bag", type=Path, metavar="BAG", help="rosbag2 bag directory (or a bare .mcap file)")
    parser.add_argument("--out", type=Path, help="directory for summary.json and the PNGs "
                        "(default: <BAG>_analysis next to the bag)")
    parser.add_argument("--json", action="store_true", help="print the JSON summary instead of the text summary")
    parser.add_argument("--skip", type=float, default=0.0, metavar="S",
                        help="leave out the first S seconds (simulated) of the run, e.g. the loops' start-up "
                        "(default 0)")
    parser.add_argument("--no-plots", action="store_true", help="no PNG files (summary.json; report.html with "
                        "--report)")
    parser.add_argument("--report", action="store_true", help=f"also write {REPORT}: one self-contained page of the "
                        "run (parameters, figures, tables, notes; figures embedded)")


def default_out(bag: Path) -> Path:
    bag = bag.resolve()
    stem = bag.with_suffix("").name if bag.is_file() else bag.name
    return bag.parent / f"{stem}_analysis"


def run(args: argparse.Namespace) -> int:
    print(f"[analyze] reading {args.bag}", file=sys.stderr)
    topics = bag_topics(args.bag)  # by role, from the manifest the recorder kept in the bag
    bag = read_bag(args.bag, topics.names())
    print(f"[analyze] read {', '.join(f'{t} ({s.n_frames})' for t, s in bag.streams.items()) or 'nothing'}; "
          "computing PSDs", file=sys.stderr)
    result = analyse(bag, args.skip, topics)
    out = args.out or default_out(args.bag)
    out.mkdir(parents=True, exist_ok=True)
    doc = summary(result, str(args.bag), psd=True)
    pngs = {}
    if args.report or not args.no_plots:
        from wavedriver_sim.bag.figures import render_figures, write_figures

        print("[analyze] drawing the figures", file=sys.stderr)
        pngs = render_figures(result)
        doc["plots"] = [] if args.no_plots else [str(p) for p in write_figures(pngs, out)]
    else:
        doc["plots"] = []
    doc["summary_json"] = str(out / "summary.json")
    doc["report"] = str(out / REPORT) if args.report else None
    if args.report:
        from wavedriver_sim.bag.report import write_report

        write_report(doc, pngs, out / REPORT)
    text = json_text(doc)
    write_text_atomic(out / "summary.json", text)
    if args.json:
        print(text, end="")
    else:
        print(text_summary(doc, out))
    return 0


def _fmt(x: float | None) -> str:
    return "n/a" if x is None else f"{x:.3g} pm"


def _hz(x: float | None) -> str:
    return "none" if x is None else f"{x:.3g} Hz"


def _db(peak: dict | None) -> str:
    return "n/a" if not peak or peak.get("db") is None else f"{peak['db']:+.2f} dB at {peak['f_hz']:.3g} Hz"


def text_summary(doc: dict, out: Path) -> str:
    sc = doc.get("scenario") or {}
    head = f"bag {doc['bag']}"
    if sc:
        head += f" (seed {sc.get('seed', '?')}, duration {sc.get('duration_s', '?')} s)"
    lines = [head, f"WFE per mode rms (mode-averaged PSD), sigma_10 = {doc['sigma10_pm']:g} pm; "
                   f"{doc['global_piston_convention']}:"]
    for name, lp in doc["loops"].items():
        verdict = "meets sigma_10" if lp["meets_sigma10"] else "does NOT meet sigma_10"
        lines.append(f"  {name:13s} {lp['rate_hz']:g} Hz, {lp['f_min_hz']:.3g}-{lp['f_max_hz']:.3g} Hz: "
                     f"closed {_fmt(lp['closed_loop_wfe_pm'])}, open {_fmt(lp['open_loop_wfe_pm'])}, "
                     f"sigma_n {_fmt(lp['sigma_n_pm'])} -> {verdict}")
        for g, gr in lp["groups"].items():
            with_piston = ""
            if gr.get("closed_loop_wfe_with_global_piston_pm") is not None:
                with_piston = (f" (with the global piston: closed {_fmt(gr['closed_loop_wfe_with_global_piston_pm'])}, "
                               f"open {_fmt(gr['open_loop_wfe_with_global_piston_pm'])})")
            lines.append(f"  {'':13s}   {g:8s} ({gr['n_modes']} modes): closed {_fmt(gr['closed_loop_wfe_pm'])}, "
                         f"open {_fmt(gr['open_loop_wfe_pm'])}, sigma_n {_fmt(gr['sigma_n_pm'])}{with_piston}")
            req = (lp.get("requirement_band") or {}).get(g)
            if req is not None and abs(req["f_max_hz"] - lp["f_max_hz"]) > 1e-9:
                lines.append(f"  {'':13s}   {'':8s} requirement band {req['f_min_hz']:.3g}-{req['f_max_hz']:.3g} Hz: "
                             f"closed {_fmt(req['closed_loop_wfe_pm'])}, open {_fmt(req['open_loop_wfe_pm'])} "
                             f"({req['from']})")
        if lp.get("global_piston"):
            gp = lp["global_piston"]
            lines.append(f"  {'':13s}   global piston (left out above; {gp['unit']}): "
                         f"closed {_fmt(gp['closed_loop_pm'])}, open {_fmt(gp['open_loop_pm'])}")
        lines.extend(f"  {'':13s}   note: {n}" for n in lp["notes"])
    for name, st in doc.get("strokes", {}).items():
        limit = ""
        if st["limit_pm"] is not None:
            limit = f"; range {st['limit_pm']:.4g} pm, at it {100 * st['fraction_at_limit']:.3g} % of the samples"
        lines.append(f"  stroke {name}: {st['topic']} rms {_fmt(st['rms_pm'])} (with the global piston "
                     f"{_fmt(st['rms_with_global_piston_pm'])}), peak {_fmt(st['peak_pm'])}, drift "
                     f"{st['drift_rate_pm_per_s']:.3g} pm/s, mean first / last tenth "
                     f"{_fmt(st['mean_first_tenth_pm'])} / {_fmt(st['mean_last_tenth_pm'])}{limit}")
    for key, e in doc.get("etf", {}).items():
        m, mod = e["measured"], e.get("modelled") or {}
        bw = m.get("bandwidth_hz")
        band = m.get("bandwidth_band_hz") or [None, None]
        line = (f"  etf {key}: 0 dB bandwidth measured {_hz(bw)}"
                + (f" [{band[0]:.3g}, {band[1]:.3g}]" if None not in band else "")
                + f", model {_hz(mod.get('bandwidth_hz'))}; peak measured {_db(m.get('peak'))}, "
                  f"model {_db(mod.get('peak'))}")
        td = mod.get("time_domain") or {}
        if td.get("loop_mismatch") is not None:
            line += f"; time domain: the model reproduces the loop to {td['loop_mismatch']:.1e} rms"
        if not mod:
            line += "; no model" + ("" if e.get("controller") else " (gain/leak not in the bag)")
        lines.append(line)
    for name, se in doc["sensors"].items():
        lines.append(f"  sensor {name}: sigma_n {_fmt(se['sigma_n_pm'])} per mode, "
                     f"{_fmt(se['sigma_n_total_pm'])} over {se['n_modes']} modes in quadrature ({se['rate_hz']:g} Hz)")
    lines.extend(f"note: {n}" for n in doc["notes"])
    if doc.get("report"):
        lines.append(f"report: {doc['report']}")
    lines.append(f"summary and plots in {out}")
    return "\n".join(lines)
