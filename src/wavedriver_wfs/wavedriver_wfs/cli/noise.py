"""``wavedriver wfs-noise``: photon-noise limit sigma_n of one WFS configuration."""
from __future__ import annotations

import argparse
import json
import time

from wavedriver_sim.errors import require
from wavedriver_wfs.lantern.options import add_lantern_arguments, lantern_options
from wavedriver_wfs.sensors.base import DEFAULT_SVD_CUTOFF
from wavedriver_wfs.sensors.pupils import DEFAULT_PIXELS_PER_PUPIL, MODE_SPECS, PUPIL_NAMES
from wavedriver_wfs.sensors.registry import LANTERN_NAMES, SENSOR_NAMES, make_sensor
from wavedriver_wfs.studies.noise import (
    PATHS,
    PHOTOMETRIES,
    StudyConfig,
    conventions,
    pupil_photons,
    run_noise_study,
)
from wavedriver_wfs.studies.progress import ProgressBar


def add_magnitude_sweep_arguments(parser: argparse.ArgumentParser, default) -> None:
    """--frames and the --mv-min/--mv-max/--mv-step sweep of a trade study, defaults from its config."""
    parser.add_argument("--frames", type=int, default=default.frames,
                        help=f"0.1 s frames per time series (default {default.frames})")
    parser.add_argument("--mv-min", type=float, default=default.mv_min,
                        help=f"brightest V magnitude (default {default.mv_min:g})")
    parser.add_argument("--mv-max", type=float, default=default.mv_max,
                        help=f"faintest V magnitude (default {default.mv_max:g})")
    parser.add_argument("--mv-step", type=float, default=default.mv_step,
                        help=f"magnitude step (default {default.mv_step:g})")


def add_photometry_argument(parser: argparse.ArgumentParser) -> None:
    """--photometry first-principles|paper-1d (checked by StudyConfig: a bad value is an InputError, exit 2)."""
    parser.add_argument("--photometry", default="first-principles",
                        help=f"photons per frame from mV: {' or '.join(PHOTOMETRIES)} (default first-principles: "
                             "Vega zero point, V band, 10 %% throughput; paper-1d: the photons the paper's 1D noise "
                             "constant, 8 pm^2/Hz at mV -3 for beta 0.5, implies)")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--wfs", default="zwfs", help=f"sensor: {', '.join(SENSOR_NAMES)} (default zwfs)")
    parser.add_argument("--pupil", default=None,
                        help=f"pupil: {', '.join(PUPIL_NAMES)} (default eac1; circular for the pl-* sensors)")
    parser.add_argument("--modes", default=None,
                        help=f"modal basis: {MODE_SPECS} (default segments; ttf for the pl-* sensors)")
    parser.add_argument("--pixels-per-pupil", type=int, default=None,
                        help=f"pupil sampling, px across the 6 m pupil (default {DEFAULT_PIXELS_PER_PUPIL}: "
                             "~7 px across an EAC1 segment)")
    parser.add_argument("--mv", type=float, default=-3.0, help="V magnitude of the guide star (default -3)")
    parser.add_argument("--frames", type=int, default=6000, help="0.1 s frames (default 6000 = 10 min)")
    parser.add_argument("--subframes", type=int, default=10, help="subframes per frame (default 10)")
    parser.add_argument("--seed", type=int, default=0, help="disturbance and photon-noise seed (default 0)")
    parser.add_argument("--path", choices=PATHS, default="optical",
                        help="optical: propagate every subframe; linear: precomputed response (default optical)")
    parser.add_argument("--wfe-pm", type=float, default=100.0, help="input WFE per mode, pm rms (default 100)")
    parser.add_argument("--f0", type=float, default=0.0, help="disturbance PSD break frequency, Hz (default 0)")
    parser.add_argument("--alpha", type=float, default=-2.0, help="disturbance PSD exponent (default -2)")
    parser.add_argument("--chop-amplitude", type=float, default=12.0, help="PCWFS chop, rad PV (default 12)")
    parser.add_argument("--ridgeline", default="straight", help="PCWFS ridgeline: straight or hexagonal")
    parser.add_argument("--dot-diameter", type=float, default=2.0, help="ZWFS dot diameter, lambda/D (default 2)")
    parser.add_argument("--wavelength-nm", type=float, default=500.0, help="wavelength, nm (default 500)")
    parser.add_argument("--svd-cutoff", type=float, default=None,
                        help=f"normalised SVD cutoff in (0, 1) (default {DEFAULT_SVD_CUTOFF:g}; the photonic "
                             "lantern keeps its own default)")
    add_photometry_argument(parser)
    add_lantern_arguments(parser.add_argument_group("photonic lantern (pl-achromatic, pl-dispersed only)"))
    parser.add_argument("--json", action="store_true", help="print the figures as JSON")


def sensor_kwargs(args: argparse.Namespace) -> dict:
    """Sensor-specific keyword arguments from the CLI flags (lanterns: their preset, geometry, f-number and
    flux, and an SVD cutoff only if given)."""
    if args.wfs in LANTERN_NAMES:
        lantern = lantern_options(args).sensor_kwargs()
        return lantern if args.svd_cutoff is None else {**lantern, "svd_cutoff": args.svd_cutoff}
    cutoff = DEFAULT_SVD_CUTOFF if args.svd_cutoff is None else args.svd_cutoff
    common = {"wavelength": args.wavelength_nm * 1e-9, "svd_cutoff": cutoff}
    if args.wfs == "zwfs":
        return {**common, "dot_diameter": args.dot_diameter}
    if args.wfs == "pcwfs":
        return {**common, "chop_amplitude": args.chop_amplitude, "ridgeline": args.ridgeline}
    return common


def run(args: argparse.Namespace) -> int:
    require(args.wfs in SENSOR_NAMES, f"wfs must be one of {', '.join(SENSOR_NAMES)}; got {args.wfs!r}")
    require(args.svd_cutoff is None or 0.0 < args.svd_cutoff < 1.0,
            f"svd-cutoff must be in (0, 1), got {args.svd_cutoff}")
    require(-30.0 <= args.mv <= 30.0, f"mv must be in [-30, 30], got {args.mv}")
    if args.pupil is None:
        args.pupil = "circular" if args.wfs in LANTERN_NAMES else "eac1"
    if args.modes is None:
        args.modes = "ttf" if args.wfs in LANTERN_NAMES else "segments"
    lantern = lantern_options(args).record() if args.wfs in LANTERN_NAMES else {}
    config = StudyConfig(frames=args.frames, subframes=args.subframes, wfe_rms=args.wfe_pm * 1e-12,
                         f0=args.f0, alpha=args.alpha, seed=args.seed, path=args.path, photometry=args.photometry)
    sensor = make_sensor(args.wfs, pupil=args.pupil, modes=args.modes, pixels_per_pupil=args.pixels_per_pupil,
                         **sensor_kwargs(args))
    t0 = time.monotonic()
    point = run_noise_study(sensor, args.mv, config, progress=ProgressBar(f"wfs-noise {args.wfs}"))
    photons = pupil_photons(sensor, args.mv, config)
    factors = point.segment_factors
    result = {"wfs": args.wfs, "pupil": args.pupil, "modes": args.modes, "n_modes": sensor.n_modes,
              "pixels_per_pupil": getattr(getattr(sensor, "pupil", None), "pixels_per_pupil", args.pixels_per_pupil),
              "mv": args.mv, "frames": args.frames, "subframes": args.subframes, "path": args.path,
              "seed": args.seed, "photometry": config.photometry, **point.summary(), "photons_per_frame": photons,
              "photons_per_frame_by_photometry": {p: pupil_photons(sensor, args.mv, config, p) for p in PHOTOMETRIES},
              "mode_names": sensor.mode_names, "per_mode_pm": [v * 1e12 for v in point.per_mode],
              **({} if factors is None else
                 {"per_mode_segment_normalised_pm": [v * 1e12 for v in point.per_mode * factors]}),
              **lantern, "conventions": conventions(config, factors), "wall_time_s": time.monotonic() - t0}
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        for key in ("wfs", "pupil", "modes", "n_modes", "mv", "photometry", "photons_per_frame", "sigma_n_pm",
                    "sigma_n_total_pm", "sigma_n_segment_normalised_pm", "sigma_s_pm", "ideal_limit_pm",
                    "ideal_limit_total_pm", "ratio_to_ideal", "sigma_n_linear_theory_pm", "linearity_error_pm",
                    "wall_time_s"):
            if key not in result:
                continue
            value = result[key]
            print(f"{key:34s} {value:.4g}" if isinstance(value, float) else f"{key:34s} {value}")
    return 0
