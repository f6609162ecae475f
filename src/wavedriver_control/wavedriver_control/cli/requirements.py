"""``wavedriver requirements``: slowest frame period and largest latency reaching the target vs f0."""
from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from wavedriver_control.model.requirements import M1_LIMIT_TS_S, RequirementCurve, requirements_curve
from wavedriver_control.studies import requirements_e2e
from wavedriver_sim.atomic_file import save_figure_atomic
from wavedriver_sim.errors import require
from wavedriver_sim.physics.conventions import SIGMA_10_PM

F0_MARK_HZ = 2.0      # Potier et al. 2022 spectral break, marked as in the paper


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--wfe-in", type=float, default=100.0, help="input WFE, pm rms (default 100)")
    parser.add_argument("--alpha", type=float, default=-2.0, help="input PSD power law (default -2)")
    parser.add_argument("--mv", type=float, default=-15.0,
                        help="source V magnitude (default -15, the reference GUI's brightest: noise negligible)")
    parser.add_argument("--beta", type=float, default=0.5, help="WFS sensitivity (default 0.5, ZWFS)")
    parser.add_argument("--f0-min", type=float, default=0.01, help="smallest f0, Hz (default 0.01)")
    parser.add_argument("--f0-max", type=float, default=10.0, help="largest f0, Hz (default 10)")
    parser.add_argument("--n-f0", type=int, default=16, help="number of log-spaced f0 values (default 16)")
    parser.add_argument("--target", type=float, default=SIGMA_10_PM,
                        help=f"output WFE target, pm rms (default sigma_10 = {SIGMA_10_PM:g})")
    parser.add_argument("--tau-search", type=float, default=1.5e-3,
                        help="latency used while searching the slowest Ts, s (default 1.5e-3, the paper's)")
    parser.add_argument("--ts-per-decade", type=int, default=20,
                        help="frame-period candidates per decade, 1e-4 to 1 s (default 20)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--plot", metavar="FILE.png", help="write the limits figure to FILE.png")
    requirements_e2e.add_arguments(parser)


def run(args: argparse.Namespace) -> int:
    if args.end_to_end:
        return requirements_e2e.run(args)
    require(0 < args.f0_min <= args.f0_max, f"--f0-min/--f0-max must satisfy 0 < min <= max, got "
            f"{args.f0_min!r}, {args.f0_max!r}")
    require(1 <= args.n_f0 <= 500, f"--n-f0 must be in [1, 500], got {args.n_f0!r}")
    f0s = np.logspace(np.log10(args.f0_min), np.log10(args.f0_max), args.n_f0)
    if args.f0_min <= F0_MARK_HZ <= args.f0_max:          # the paper's f0 = 2 Hz is always evaluated
        f0s = np.union1d(f0s, [F0_MARK_HZ])

    def progress(i: int, n: int) -> None:
        print(f"\rrequirements: f0 {i}/{n}", end="" if i < n else "\n", file=sys.stderr, flush=True)

    curve = requirements_curve(f0s, args.wfe_in, args.alpha, args.mv, args.beta, args.target, args.tau_search,
                               args.ts_per_decade, progress=progress)
    if args.plot:
        save_requirements_figure(curve, args.plot)
    if args.json:
        print(json.dumps(curve.to_json_dict(), allow_nan=False))
        return 0
    print(f"requirements for {curve.target_pm:g} pm rms: WFE_in {curve.wfe_in_pm:g} pm, alpha {curve.alpha:g}, "
          f"mV {curve.mv:g}, beta {curve.beta:g}; Ts searched at tau = {curve.tau_search_s * 1e3:g} ms")
    print(f"{'f0 [Hz]':>9} {'Ts [ms]':>9} {'rate [Hz]':>10} {'Ts limit [ms]':>14} {'max tau [ms]':>13}")
    for p in curve.points:
        if p.ts_s is None or p.ts_limit_s is None or p.tau_s is None:  # all None together: target unreachable
            print(f"{p.f0_hz:9.3g} {'unreachable':>9}")
        else:
            print(f"{p.f0_hz:9.3g} {p.ts_s * 1e3:9.3g} {p.frame_rate_hz:10.4g} {p.ts_limit_s * 1e3:14.4g} "
                  f"{p.tau_s * 1e3:13.4g}")
    if args.plot:
        print(f"figure: {args.plot}")
    return 0


def save_requirements_figure(curve: RequirementCurve, path: str, f0_mark: float = F0_MARK_HZ) -> None:
    """Frame rate (left, teal) and latency (right, orange) vs f0, with the 10 Hz M1 limit and f0 = 2 Hz."""
    from matplotlib.figure import Figure

    teal, orange = "#1b9e9e", "#e6750a"
    fig = Figure(figsize=(8, 5), dpi=110)
    ax = fig.add_axes((0.11, 0.12, 0.76, 0.78))
    f0 = np.array([p.f0_hz for p in curve.points])
    rate = np.array([np.nan if p.ts_s is None else 1.0 / p.ts_s for p in curve.points])
    tau = np.array([np.nan if p.tau_s is None else p.tau_s * 1e3 for p in curve.points])
    ax.loglog(f0, rate, color=teal, lw=2, marker="o", ms=3, label="slowest frame rate 1/T$_s$")
    ax.axhline(1.0 / M1_LIMIT_TS_S, color=teal, ls="--", label="10 Hz HWO M1 limit")
    at_mark = rate[np.isclose(f0, f0_mark)]
    if at_mark.size and np.isfinite(at_mark[0]):
        ax.axhline(at_mark[0], color=teal, ls=":", label=f"needed at f$_0$={f0_mark:g} Hz: {at_mark[0]:.0f} Hz")
    ax.axvline(f0_mark, color="k", lw=1)
    ax.set_xlabel("input PSD spectral break f$_0$ [Hz]")
    ax.set_ylabel("slowest AO frame rate 1/T$_s$ [Hz]", color=teal)
    ax2 = ax.twinx()
    ax2.loglog(f0, tau, color=orange, lw=2, marker="s", ms=3, label="largest latency $\\tau$ at that T$_s$")
    ax2.set_ylabel("largest latency $\\tau$ [ms]", color=orange)
    lines = ax.get_lines() + ax2.get_lines()
    lines = [ln for ln in lines if not str(ln.get_label()).startswith("_")]
    ax.legend(lines, [str(ln.get_label()) for ln in lines], loc="upper left", fontsize=8)
    ax.set_title(f"reaching {curve.target_pm:g} pm rms: WFE$_{{in}}$={curve.wfe_in_pm:g} pm, "
                 f"$\\alpha$={curve.alpha:g}, m$_V$={curve.mv:g}, $\\beta$={curve.beta:g}, "
                 f"T$_s$ at $\\tau$={curve.tau_search_s * 1e3:g} ms", fontsize=9)
    save_figure_atomic(fig, path)
