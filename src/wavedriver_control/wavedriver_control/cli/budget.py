"""``wavedriver budget``: the 1D AO temporal error budget for one set of parameters."""
from __future__ import annotations

import argparse
import json
import sys

from wavedriver_control.model.budget import BudgetParams, BudgetResult, optimize

_D = BudgetParams()


def add_parameter_arguments(parser: argparse.ArgumentParser) -> None:
    """The model flags shared by ``budget`` and ``gui`` (paper defaults)."""
    parser.add_argument("--ts", type=float, default=_D.ts, help=f"WFS frame period Ts, s (default {_D.ts})")
    parser.add_argument("--tau", type=float, default=_D.tau, help=f"loop latency tau, s (default {_D.tau})")
    parser.add_argument("--wfe-in", type=float, default=_D.wfe_in_pm,
                        help=f"input WFE between 1/(10 min) and 5 Hz, pm rms (default {_D.wfe_in_pm:g})")
    parser.add_argument("--f0", type=float, default=_D.f0, help=f"input PSD spectral break, Hz (default {_D.f0:g})")
    parser.add_argument("--alpha", type=float, default=_D.alpha,
                        help=f"input PSD power law, < 0: PSD ~ (f^2+f0^2)^alpha (default {_D.alpha:g})")
    parser.add_argument("--mv", type=float, default=_D.mv, help=f"source V magnitude (default {_D.mv:g})")
    parser.add_argument("--beta", type=float, default=_D.beta,
                        help=f"WFS sensitivity beta in (0, 1], 0.5 = ZWFS (default {_D.beta:g})")


def params_from_args(args: argparse.Namespace) -> BudgetParams:
    return BudgetParams(ts=args.ts, tau=args.tau, wfe_in_pm=args.wfe_in, f0=args.f0, alpha=args.alpha,
                        mv=args.mv, beta=args.beta)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_parameter_arguments(parser)
    parser.add_argument("--optimizer", choices=("grid", "refine"), default="grid",
                        help="grid: the reference hwo1dGUI 20x20 search (paper-compatible); refine: continuous "
                             "(gain, leak) with exact discrete-loop stability (default grid)")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    parser.add_argument("--grid", action="store_true", help="with --json: include the gain x leak WFE grid")
    parser.add_argument("--plot", metavar="FILE.png", help="write the three-panel figure to FILE.png")


def _fmt(x, spec: str, none: str = "n/a") -> str:
    return none if x is None else format(x, spec)


def summary(result: BudgetResult) -> str:
    """Human-readable lines for a result."""
    p = result.params
    lines = [f"1D error budget ({result.optimizer}): Ts {p.ts:g} s, tau {p.tau:g} s, WFE_in {p.wfe_in_pm:g} pm, "
             f"f0 {p.f0:g} Hz, alpha {p.alpha:g}, mV {p.mv:g}, beta {p.beta:g}"]
    if not result.stable:
        lines.append(result.message)
        return "\n".join(lines)
    gm = "inf" if result.gain_margin is None or result.gain_margin == float("inf") else f"{result.gain_margin:.2f}"
    lines += [
        f"  output WFE      {result.output_wfe_pm:8.2f} pm rms   (no correction: {result.open_loop_wfe_pm:.2f} pm rms)",
        f"  gain, leak      {result.gain:8.4f}  {result.leak:.6f}",
        f"  0 dB bandwidth  {_fmt(result.bandwidth_hz, '8.3f')} Hz",
        f"  margins         gain {gm}, phase {result.phase_margin_deg:.1f} deg",
        f"  stable pairs    {result.stable_pairs} of {result.gains.size * result.leaks.size}",
    ]
    if result.refine:
        r = result.refine
        lines.append(f"  vs grid         {_fmt(r.get('grid_output_wfe_pm'), '.2f')} pm rms; improvement "
                     f"{_fmt(r.get('improvement_pm'), '+.2f')} pm (over the best grid pair passing the exact "
                     f"criterion: {_fmt(r.get('improvement_over_best_discrete_grid_pm'), '+.2f')} pm)")
        d = r["stability_disagreement"]
        lines.append(f"  grid rule vs exact loop: {d['grid_stable_discrete_unstable']} pairs stable only by the "
                     f"grid rule, {d['grid_unstable_discrete_stable']} only by the exact loop")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    params = params_from_args(args)
    if args.optimizer == "refine" and not args.json:
        print("refine: checking the exact discrete loop on the grid, then COBYLA ...", file=sys.stderr)
    result = optimize(params, args.optimizer)
    if args.plot:
        from wavedriver_control.cli.budget_plot import save_budget_figure

        save_budget_figure(result, args.plot)
    if args.json:
        print(json.dumps(result.to_json_dict(include_grid=args.grid), allow_nan=False))
    else:
        print(summary(result))
        if args.plot:
            print(f"  figure          {args.plot}")
    if not result.stable:
        print(f"wavedriver budget: {result.message}", file=sys.stderr)
        return 1
    return 0
