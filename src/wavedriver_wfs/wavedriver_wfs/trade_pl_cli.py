"""``wavedriver trade pl``: photonic lantern vs achromatic ZWFS on tip/tilt/focus (JSON + PNG into --out)."""
from __future__ import annotations

import argparse
import json
from pathlib import Path

from wavedriver_sim.engine import add_engine_arguments, point_map
from wavedriver_sim.errors import require
from wavedriver_wfs.noise_cli import add_magnitude_sweep_arguments
from wavedriver_wfs.trade_pl import PlTradeConfig, bpm_numerics, run_study

DEFAULT = PlTradeConfig()


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", required=True, help="output directory for trade_pl.json and PNGs")
    add_magnitude_sweep_arguments(parser, DEFAULT)
    parser.add_argument("--image-mv", type=float, default=DEFAULT.image_mv,
                        help=f"magnitude of the noisy-image figure (default {DEFAULT.image_mv:g})")
    parser.add_argument("--loop-mv", type=float, default=DEFAULT.loop_mv,
                        help=f"star of the loop-rate argument (default {DEFAULT.loop_mv:g})")
    parser.add_argument("--f-number", type=float, default=DEFAULT.f_number,
                        help=f"injection f-number of the main PL curves (default: the paper's {DEFAULT.f_number:g})")
    parser.add_argument("--f-numbers", default=",".join(f"{f:g}" for f in DEFAULT.f_numbers),
                        help="injection f-numbers to scan (comma list) for flat throughput and linearised sigma_n; "
                             "the PL curves are repeated at the most sensitive one")
    parser.add_argument("--zwfs-pixels-per-pupil", type=int, default=DEFAULT.zwfs_pixels_per_pupil,
                        help=f"ZWFS detector px across the pupil ({DEFAULT.zwfs_pixels_per_pupil})")
    parser.add_argument("--zwfs-sim-pixels", type=int, default=DEFAULT.zwfs_sim_pixels,
                        help=f"ZWFS simulation px across the pupil, a multiple of the detector's "
                             f"(default {DEFAULT.zwfs_sim_pixels})")
    parser.add_argument("--zwfs-wavelength-nm", type=float, default=DEFAULT.zwfs_wavelength_nm,
                        help=f"ZWFS wavelength, nm (default {DEFAULT.zwfs_wavelength_nm:g})")
    parser.add_argument("--path", choices=("optical", "linear"), default=DEFAULT.path, help="sensor path")
    parser.add_argument("--seed", type=int, default=DEFAULT.seed, help=f"master seed (default {DEFAULT.seed})")
    parser.add_argument("--cache-dir", default=None, help="transfer-matrix cache (default $WAVEDRIVER_CACHE or "
                                                          "~/.cache/wavedriver)")
    parser.add_argument("--coarse", action="store_true", help="coarse BPM grid (1 um pixels): quick look only")
    parser.add_argument("--bpm-pixel-um", type=float, default=None,
                        help="BPM pixel, um (default 0.5; the 144 um window is kept, so the grid grows)")
    parser.add_argument("--bpm-step-um", type=float, default=None, help="BPM step along z, um (default 2)")
    parser.add_argument("--json", action="store_true", help="also print the summary JSON to stdout")
    add_engine_arguments(parser, serial=True)


def config_from_args(args: argparse.Namespace) -> PlTradeConfig:
    """The study's config from the parsed flags; InputError on a bad value."""
    try:
        f_numbers = tuple(float(x) for x in args.f_numbers.split(",") if x.strip())
    except ValueError:
        require(False, f"f-numbers must be comma-separated numbers, got {args.f_numbers!r}")
    return PlTradeConfig(frames=args.frames, mv_min=args.mv_min, mv_max=args.mv_max, mv_step=args.mv_step,
                         image_mv=args.image_mv, loop_mv=args.loop_mv, f_number=args.f_number, f_numbers=f_numbers,
                         zwfs_pixels_per_pupil=args.zwfs_pixels_per_pupil, zwfs_sim_pixels=args.zwfs_sim_pixels,
                         zwfs_wavelength_nm=args.zwfs_wavelength_nm, path=args.path, seed=args.seed,
                         cache_dir=Path(args.cache_dir) if args.cache_dir else None,
                         numerics=bpm_numerics(args.coarse, args.bpm_pixel_um, args.bpm_step_um))


def run(args: argparse.Namespace) -> int:
    config = config_from_args(args)
    with point_map(args, "trade pl") as map_points:
        result = run_study(config, Path(args.out), map_points)
    loop, loop_opt = result["loop_rate"], result["loop_rate_optimal_f"]
    if args.json:
        print(json.dumps(result["comparison"] | {"loop_rate": loop, "loop_rate_optimal_f": loop_opt}, indent=2))
    else:
        for k, v in result["comparison"].items():
            print(f"{k:34s} {v if isinstance(v, dict) else f'{v:.3f}'}")
        for label, lr in (("loop_rate", loop), ("loop_rate_optimal_f", loop_opt)):
            for k, v in lr.items():
                print(f"{label}.{k:30s} {v}")
    return 0
