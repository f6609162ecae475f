"""``wavedriver trade pl``: photonic lantern vs achromatic ZWFS on tip/tilt/focus (JSON + PNG into --out)."""
from __future__ import annotations

import argparse
import json
from pathlib import Path

from wavedriver_sim.batch.engine import add_engine_arguments, point_map
from wavedriver_sim.errors import number_list, require
from wavedriver_wfs.cli.noise import add_magnitude_sweep_arguments
from wavedriver_wfs.lantern.options import add_lantern_arguments, lantern_options
from wavedriver_wfs.lantern.transfer import METHODS, BPMNumerics, default_numerics
from wavedriver_wfs.studies.trade_pl import (
    PlTradeConfig,
    bpm_numerics,
    conditioning,
    refined_numerics,
    run_study,
    with_pixel,
)

DEFAULT = PlTradeConfig()


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--out", required=True, help="output directory for trade_pl.json and PNGs")
    add_magnitude_sweep_arguments(parser, DEFAULT)
    parser.add_argument("--image-mv", type=float, default=DEFAULT.image_mv,
                        help=f"magnitude of the noisy-image figure (default {DEFAULT.image_mv:g})")
    parser.add_argument("--loop-mv", type=float, default=DEFAULT.loop_mv,
                        help=f"star of the loop-rate argument (default {DEFAULT.loop_mv:g})")
    parser.add_argument("--loop-draws", type=int, default=DEFAULT.loop_draws,
                        help="photon-noise realisations of the series behind the loop limit's spread "
                             f"(default {DEFAULT.loop_draws})")
    add_lantern_arguments(parser, multiple=True,
                          f_number_help=f"injection f-number of the main PL curves (default: the paper's "
                                        f"{DEFAULT.f_number:g})")
    parser.add_argument("--f-numbers", default=",".join(f"{f:g}" for f in DEFAULT.f_numbers),
                        help="injection f-numbers to scan (comma list) for flat throughput and linearised sigma_n; "
                             "the PL curves are repeated at the most sensitive one")
    parser.add_argument("--pl-pixels-per-pupil", type=int, default=DEFAULT.pl_pixels_per_pupil,
                        help=f"pupil samples across for the lantern injection (default {DEFAULT.pl_pixels_per_pupil})")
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
    parser.add_argument("--lantern-method", choices=METHODS, default=None,
                        help="lantern transfer matrices: coupled-mode (converged; default) or bpm (the default when "
                             "a --bpm-* flag is given)")
    parser.add_argument("--coarse", action="store_true",
                        help="coarse lantern numerics (coupled-mode: 2 um pitch, 30 modes; BPM: 1 um pixels): "
                             "quick look only")
    parser.add_argument("--bpm-pixel-um", type=float, default=None,
                        help="BPM pixel, um (default 0.5; the 144 um window is kept, so the grid grows)")
    parser.add_argument("--bpm-step-um", type=float, default=None, help="BPM step along z, um (default 2)")
    parser.add_argument("--fine-bpm-pixel-um", type=float, default=None,
                        help="convergence check's finer BPM pixel, um (default half the BPM pixel)")
    parser.add_argument("--fine-bpm-step-um", type=float, default=None,
                        help="convergence check's finer BPM step, um (default half the BPM step)")
    parser.add_argument("--json", action="store_true", help="also print the summary JSON to stdout")
    add_engine_arguments(parser, serial=True)


def config_from_args(args: argparse.Namespace) -> PlTradeConfig:
    """The study's config from the parsed flags; InputError on a bad value."""
    f_numbers = number_list(args.f_numbers, "--f-numbers")
    options = lantern_options(args)
    bpm_flags = [f for f, v in (("--bpm-pixel-um", args.bpm_pixel_um), ("--bpm-step-um", args.bpm_step_um),
                                ("--fine-bpm-pixel-um", args.fine_bpm_pixel_um),
                                ("--fine-bpm-step-um", args.fine_bpm_step_um)) if v is not None]
    method = args.lantern_method or ("bpm" if bpm_flags else "coupled-mode")
    require(method == "bpm" or not bpm_flags, f"{', '.join(bpm_flags)} need --lantern-method bpm")
    numerics = (bpm_numerics(args.coarse, args.bpm_pixel_um, args.bpm_step_um) if method == "bpm"
                else default_numerics(method, args.coarse))
    fine = None
    if args.fine_bpm_pixel_um is not None or args.fine_bpm_step_um is not None:
        base = refined_numerics(numerics)
        assert isinstance(base, BPMNumerics) and isinstance(numerics, BPMNumerics)
        pixel = base.pixel if args.fine_bpm_pixel_um is None else args.fine_bpm_pixel_um * 1e-6
        step = base.step if args.fine_bpm_step_um is None else args.fine_bpm_step_um * 1e-6
        require(0.05e-6 <= pixel <= 1.5e-6, f"--fine-bpm-pixel-um must be in [0.05, 1.5], got {pixel * 1e6:g}")
        require(step > 0, f"--fine-bpm-step-um must be > 0, got {step * 1e6:g}")
        fine = with_pixel(numerics, pixel, step)
    return PlTradeConfig(frames=args.frames, mv_min=args.mv_min, mv_max=args.mv_max, mv_step=args.mv_step,
                         image_mv=args.image_mv, loop_mv=args.loop_mv, loop_draws=args.loop_draws,
                         f_number=options.f_number, f_numbers=f_numbers,
                         pl_pixels_per_pupil=args.pl_pixels_per_pupil,
                         zwfs_pixels_per_pupil=args.zwfs_pixels_per_pupil, zwfs_sim_pixels=args.zwfs_sim_pixels,
                         zwfs_wavelength_nm=args.zwfs_wavelength_nm, path=args.path, seed=args.seed,
                         cache_dir=Path(args.cache_dir) if args.cache_dir else None,
                         numerics=numerics, lanterns=options.presets,
                         lantern_overrides=tuple(sorted(options.overrides.items())), flux=options.flux,
                         fine_numerics=fine)


def run(args: argparse.Namespace) -> int:
    config = config_from_args(args)
    with point_map(args, "trade pl") as map_points:
        result = run_study(config, Path(args.out), map_points)
    loop, loop_opt = result["loop_rate"], result["loop_rate_optimal_f"]
    if args.json:
        print(json.dumps(result["comparison"] | {"loop_rate": loop, "loop_rate_optimal_f": loop_opt,
                                                 "flux": result["flux"], "convergence": result["convergence"],
                                                 "presets": {p: {k: v for k, v in info.items() if k != "checks"}
                                                             for p, info in result["presets"].items()}}, indent=2))
    else:
        for preset, info in result["presets"].items():
            print(f"== lantern {preset} ({result['flux']} flux), MM end {info['multimode_diameter_um']:.2f} um")
            thr = info["throughput_optimum"]
            print(f"{'throughput optimum':34s} f/{thr['f_number']:g}: {thr['port_throughput_mean']:.3f}")
            for name, opt in info["sensitivity_optimum"].items():
                best = ("no scanned f-number senses all modes" if opt["f_number"] is None else
                        f"f/{opt['f_number']:g}: {opt['sigma_n_pm']:.3f} pm at mV {opt['mv']:g}")
                print(f"{name + ' sensitivity optimum':34s} {best}")
            conv = result["convergence"][preset]
            cond = conv["condition_number"]
            print(f"{'convergence (achromatic, mV ' + format(conv['mv'], 'g') + ')':34s} default {conv['default_pm']} "
                  f"pm, fine {conv['fine_pm']} pm, condition number {'inf' if cond is None else f'{cond:.3g}'}, "
                  f"{'converged' if conv['converged'] else conditioning(cond).upper() + ' (left out of the crossing)'}")
            for k, v in info["comparison"].items():
                print(f"{k:34s} {f'{v:.3f}' if isinstance(v, float) else v}")
            for label in ("loop_rate", "loop_rate_optimal_f"):
                for k, v in (info[label] or {}).items():
                    print(f"{label}.{k:30s} {v}")
    return 0
