"""``wavedriver trade lgs-wfs``: the paper's LGS WFS trade study (JSON + PNG into --out)."""
from __future__ import annotations

import argparse
import json
from pathlib import Path

from wavedriver_sim.batch.engine import add_engine_arguments, point_map
from wavedriver_sim.errors import number_list
from wavedriver_wfs.cli.noise import add_magnitude_sweep_arguments, add_photometry_argument
from wavedriver_wfs.studies.noise import PM
from wavedriver_wfs.studies.trade_lgs import DEFAULT_AMPLITUDES, LgsTradeConfig, run_study

DEFAULT = LgsTradeConfig()


def add_arguments(parser: argparse.ArgumentParser) -> None:
    amplitudes = ",".join(f"{a:g}" for a in DEFAULT_AMPLITUDES)
    parser.add_argument("--out", required=True, help="output directory for trade_lgs_wfs.json and PNGs")
    add_magnitude_sweep_arguments(parser, DEFAULT)
    parser.add_argument("--pixels-per-pupil", type=int, default=DEFAULT.pixels_per_pupil,
                        help=f"pupil sampling for the EAC cases (default {DEFAULT.pixels_per_pupil})")
    parser.add_argument("--seeds", type=int, default=DEFAULT.seeds,
                        help=f"error seeds per chop amplitude (default {DEFAULT.seeds})")
    parser.add_argument("--chop-amplitudes", default=amplitudes,
                        help=f"PCWFS chop amplitudes to scan, rad PV (default {amplitudes})")
    parser.add_argument("--path", choices=("optical", "linear"), default=DEFAULT.path, help="sensor path")
    parser.add_argument("--seed", type=int, default=DEFAULT.seed, help=f"master seed (default {DEFAULT.seed})")
    add_photometry_argument(parser)
    parser.add_argument("--json", action="store_true", help="also print the summary JSON to stdout")
    add_engine_arguments(parser, serial=True)


def config_from_args(args: argparse.Namespace) -> LgsTradeConfig:
    """The study's config from the parsed flags; InputError on a bad value."""
    amplitudes = number_list(args.chop_amplitudes, "--chop-amplitudes")
    return LgsTradeConfig(frames=args.frames, pixels_per_pupil=args.pixels_per_pupil, mv_min=args.mv_min,
                          mv_max=args.mv_max, mv_step=args.mv_step, seeds=args.seeds, chop_amplitudes=amplitudes,
                          path=args.path, seed=args.seed, photometry=args.photometry)


def _crossings(curve: dict) -> dict:
    """The printed figures of one sigma_n vs mV curve."""
    keys = ("mv_at_sigma10", "mv_at_sigma10_total", "mv_at_sigma10_segment_normalised", "ideal_mv_at_sigma10",
            "mv_at_129pm", "ratio_to_ideal_median")
    return {**{k: curve[k] for k in keys if k in curve},
            "sigma_n_pm_at_mv0": float(10 ** (curve["fit_log10_sigma_n_m"]["intercept"]) * PM)}


def run(args: argparse.Namespace) -> int:
    config = config_from_args(args)
    out_dir = Path(args.out)
    with point_map(args, "trade lgs-wfs") as map_points:
        summary = run_study(config, out_dir, map_points)
    sweep, low, scan = summary["magnitude_sweep"], summary["low_order_check"], summary["chop_scan"]
    brief: dict = {"photometry": config.photometry}
    for key, case in sweep.items():
        brief[key] = {**_crossings(case), **({"curves": {p: _crossings(c) for p, c in case["curves"].items()}}
                                             if "curves" in case else {})}
    low_keys = ("sigma_n_pm", "sigma_n_total_pm", "ideal_limit_pm", "ideal_limit_total_pm", "ratio_to_ideal")
    brief["low_order"] = {k: low[k] for k in low_keys}
    if "by_photometry" in low:
        brief["low_order"]["by_photometry"] = {p: {k: r[k] for k in low_keys} for p, r in low["by_photometry"].items()}
    brief["optimal_chop_rad_pv"] = {r: s["optimal_chop_amplitude_rad_pv"] for r, s in scan.items()}
    if args.json:
        print(json.dumps(brief, indent=2))
    else:
        print(_text(brief, config.photometry))
        print(f"wrote {out_dir / 'trade_lgs_wfs.json'} and {', '.join(summary['pngs'])}")
    return 0


def _text(brief: dict, photometry: str) -> str:
    """The brief as lines: sigma_10 crossings per configuration and photometry, the low-order check, the chop."""
    lines = [f"photometry: {photometry} (modes normalised over the full pupil unless said)"]
    for key, case in brief.items():
        if not isinstance(case, dict) or "mv_at_sigma10" not in case:
            continue
        for name, c in case.get("curves", {photometry: case}).items():
            lines.append(f"{key:11s} {name:16s} sigma_10 at mV {c['mv_at_sigma10']:6.2f} per mode, "
                         f"{c['mv_at_sigma10_total']:6.2f} quadrature total, "
                         f"{c.get('mv_at_sigma10_segment_normalised', float('nan')):6.2f} segment-normalised; "
                         f"CRB floor at {c['ideal_mv_at_sigma10']:6.2f}; sigma/CRB {c['ratio_to_ideal_median']:.2f}; "
                         f"129 pm at mV {c['mv_at_129pm']:.2f}")
    low = brief["low_order"]
    for name, r in low.get("by_photometry", {photometry: low}).items():
        lines.append(f"low-order ZWFS, 15 Zernikes, mV 3, {name}: {r['sigma_n_pm']:.2f} pm per mode, "
                     f"{r['sigma_n_total_pm']:.2f} pm quadrature total (CRB {r['ideal_limit_pm']:.2f} / "
                     f"{r['ideal_limit_total_pm']:.2f} pm; ratio {r['ratio_to_ideal']:.2f}); paper 25 pm")
    lines.append(f"optimal PCWFS chop (rad PV): {brief['optimal_chop_rad_pv']}")
    return "\n".join(lines)
