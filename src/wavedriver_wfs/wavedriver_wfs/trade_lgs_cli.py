"""``wavedriver trade lgs-wfs``: the paper's LGS WFS trade study (JSON + PNG into --out)."""
from __future__ import annotations

import argparse
import json
from pathlib import Path

from wavedriver_sim.engine import add_engine_arguments, point_map
from wavedriver_sim.errors import require
from wavedriver_wfs.noise_cli import add_magnitude_sweep_arguments, add_photometry_argument
from wavedriver_wfs.noise_study import PM
from wavedriver_wfs.trade_lgs import DEFAULT_AMPLITUDES, LgsTradeConfig, run_study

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
    try:
        amplitudes = tuple(float(a) for a in args.chop_amplitudes.split(",") if a.strip())
    except ValueError:
        require(False, f"chop-amplitudes must be comma-separated numbers, got {args.chop_amplitudes!r}")
    return LgsTradeConfig(frames=args.frames, pixels_per_pupil=args.pixels_per_pupil, mv_min=args.mv_min,
                          mv_max=args.mv_max, mv_step=args.mv_step, seeds=args.seeds, chop_amplitudes=amplitudes,
                          path=args.path, seed=args.seed, photometry=args.photometry)


def _crossings(curve: dict) -> dict:
    """The printed figures of one sigma_n vs mV curve."""
    keys = ("mv_at_sigma10", "mv_at_sigma10_total", "mv_at_sigma10_segment_normalised", "mv_at_ideal_sigma10",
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
        brief[key] = {photometry: _crossings(curve) for photometry, curve in
                      case.get("curves", {config.photometry: case}).items()}
    brief["low_order"] = {photometry: {k: res[k] for k in ("sigma_n_pm", "sigma_n_total_pm", "ideal_limit_pm",
                                                           "ideal_limit_total_pm", "ratio_to_ideal")}
                          for photometry, res in low.get("by_photometry", {config.photometry: low}).items()}
    brief["optimal_chop_rad_pv"] = {r: s["optimal_chop_amplitude_rad_pv"] for r, s in scan.items()}
    if args.json:
        print(json.dumps(brief, indent=2))
    else:
        for key, value in brief.items():
            print(f"{key}: {value}")
        print(f"wrote {out_dir / 'trade_lgs_wfs.json'} and {', '.join(summary['pngs'])}")
    return 0
