"""``wavedriver analyze BAG``: residual PSDs, integrated WFE, sigma_n and the sigma_10 verdict of a run.

Reads the bag with rosbags only (no ROS runtime), writes summary.json and PNG plots to --out
(default: <BAG>_analysis next to the bag) and prints a short summary (or the JSON with --json).
A missing, truncated or corrupt bag is an error naming the problem (exit 2); a bag readable only
in part is analysed as far as it goes and the notes say what was lost.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from wavedriver_sim.atomic_file import save_figure_atomic, write_text_atomic
from wavedriver_sim.bag.analysis import (
    Analysis,
    analyse,
    bag_topics,
    cumulative_wfe,
    flat_level,
    summary,
)
from wavedriver_sim.bag.read import read_bag
from wavedriver_sim.physics.conventions import SIGMA_10_M

GROUP_COLOURS = {"all": "black", "segment": "tab:blue", "ttf": "tab:orange"}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("bag", type=Path, metavar="BAG", help="rosbag2 bag directory (or a bare .mcap file)")
    parser.add_argument("--out", type=Path, help="directory for summary.json and the PNGs "
                        "(default: <BAG>_analysis next to the bag)")
    parser.add_argument("--json", action="store_true", help="print the JSON summary instead of the text summary")
    parser.add_argument("--skip", type=float, default=0.0, metavar="S",
                        help="leave out the first S seconds (simulated) of the run, e.g. the loops' start-up "
                        "(default 0)")
    parser.add_argument("--no-plots", action="store_true", help="write summary.json only")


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
    doc = summary(result, str(args.bag))
    doc["plots"] = [] if args.no_plots else [str(p) for p in write_plots(result, out)]
    doc["summary_json"] = str(out / "summary.json")
    write_text_atomic(out / "summary.json", json.dumps(doc, indent=2) + "\n")
    if args.json:
        print(json.dumps(doc, indent=2))
    else:
        print(text_summary(doc, out))
    return 0


def _fmt(x: float | None) -> str:
    return "n/a" if x is None else f"{x:.3g} pm"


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
    for name, se in doc["sensors"].items():
        lines.append(f"  sensor {name}: sigma_n {_fmt(se['sigma_n_pm'])} per mode, "
                     f"{_fmt(se['sigma_n_total_pm'])} over {se['n_modes']} modes in quadrature ({se['rate_hz']:g} Hz)")
    lines.extend(f"note: {n}" for n in doc["notes"])
    lines.append(f"summary and plots in {out}")
    return "\n".join(lines)


def write_plots(result: Analysis, out: Path) -> list[Path]:
    """PSD + cumulative WFE per loop, residual time series, summary bars; returns the PNG paths."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    for name, lp in result.loops.items():
        fig, (ax, axc) = plt.subplots(2, 1, figsize=(7.5, 8), sharex=True)
        fig.subplots_adjust(left=0.13, right=0.97, top=0.95, bottom=0.07, hspace=0.08)
        in_band = []
        for g, gr in lp.groups.items():
            c = GROUP_COLOURS.get(g, None)
            sel = (gr.f >= lp.band.f_min * (1 - 1e-9)) & (gr.f > 0)
            ax.loglog(gr.f[sel], gr.open_psd[sel], "--", color=c, lw=0.8, alpha=0.7, label=f"{g} open")
            ax.loglog(gr.f[sel], gr.closed_psd[sel], "-", color=c, lw=1.0, label=f"{g} closed")
            in_band.extend([gr.open_psd[sel], gr.closed_psd[sel]])
            axc.semilogx(gr.f[sel], 1e12 * cumulative_wfe(gr.f, gr.closed_psd, lp.band.f_min)[sel], color=c,
                         label=f"{g} closed")
        if lp.global_piston is not None:
            gp = lp.global_piston
            sel = (gp.f >= lp.band.f_min * (1 - 1e-9)) & (gp.f > 0)
            ax.loglog(gp.f[sel], gp.open_psd[sel], "--", color="grey", lw=0.6, label="global piston open (left out)")
            ax.loglog(gp.f[sel], gp.closed_psd[sel], "-", color="grey", lw=0.6, label="global piston closed (left out)")
        lvl = flat_level(SIGMA_10_M, lp.band)
        ax.axhline(lvl, color="grey", ls=":", label="flat PSD integrating to 10 pm")
        for se in result.sensors.values():
            if name == "hbdm":
                sel = se.f >= se.band.f_min * (1 - 1e-9)
                ax.loglog(se.f[sel], se.mean_psd[sel], ":", lw=0.8, label=f"{se.topic} noise")
        positive = np.concatenate(in_band)
        positive = positive[positive > 0]
        if positive.size:  # keep the loop's PSDs in view (a noise PSD may dip far below them)
            ax.set_ylim(0.1 * min(positive.min(), lvl), 10 * positive.max())
        axc.axhline(10.0, color="grey", ls=":", label="sigma_10 = 10 pm")
        ax.set_ylabel("mode-averaged PSD (m$^2$/Hz)")
        ax.set_title(f"loop {name}: {lp.closed_topic} (closed) vs open loop")
        ax.legend(fontsize=7, ncol=2)
        axc.set_xlabel("frequency (Hz)")
        axc.set_ylabel("integrated closed-loop WFE from f_min (pm rms per mode)")
        axc.legend(fontsize=7)
        paths.append(out / f"psd_{name}.png")
        save_figure_atomic(fig, paths[-1], dpi=110)
        plt.close(fig)

    if result.loops:
        fig, axes = plt.subplots(len(result.loops), 1, figsize=(8, 3 * len(result.loops)), squeeze=False)
        fig.subplots_adjust(left=0.1, right=0.97, top=0.93, bottom=0.12, hspace=0.45)
        for ax, (name, lp) in zip(axes[:, 0], result.loops.items()):
            shown = [g for g in lp.groups if g != "all"] or ["all"]
            for g in shown:
                c = GROUP_COLOURS.get(g)
                ax.plot(lp.time, 1e12 * lp.open_rms[g], color=c, lw=0.5, alpha=0.35, label=f"{g} open")
                ax.plot(lp.time, 1e12 * lp.closed_rms[g], color=c, lw=0.8, label=f"{g} closed")
            ax.set_title(f"loop {name}: per-frame rms over modes", fontsize=9)
            ax.set_ylabel("pm rms")
            ax.legend(fontsize=7, ncol=3)
        axes[-1, 0].set_xlabel("simulated time (s)")
        paths.append(out / "timeseries.png")
        save_figure_atomic(fig, paths[-1], dpi=110)
        plt.close(fig)

    labels: list[str] = []
    bars: dict[str, list[float]] = {"open loop": [], "closed loop": [], "sigma_n": []}  # pm rms per loop
    for name, lp in result.loops.items():
        labels.append(name)
        bars["open loop"].append(1e12 * lp.open_wfe)
        bars["closed loop"].append(1e12 * lp.closed_wfe)
        bars["sigma_n"].append(np.nan if lp.sigma_n is None else 1e12 * lp.sigma_n)
    if labels:
        fig, ax = plt.subplots(figsize=(6.5, 4))
        fig.subplots_adjust(left=0.13, right=0.97, top=0.95, bottom=0.1)
        x = np.arange(len(labels))
        for i, (kind, vals) in enumerate(bars.items()):
            ax.bar(x + (i - 1) * 0.27, vals, width=0.27, label=kind)
        ax.axhline(10.0, color="red", ls="--", label="sigma_10 = 10 pm")
        ax.set_xticks(x, labels)
        ax.set_yscale("log")
        ax.set_ylabel("WFE, pm rms per mode")
        ax.legend(fontsize=8)
        paths.append(out / "summary.png")
        save_figure_atomic(fig, paths[-1], dpi=110)
        plt.close(fig)
    return paths
