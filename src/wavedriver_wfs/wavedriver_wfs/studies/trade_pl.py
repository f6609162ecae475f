"""Photonic lantern vs achromatic ZWFS on tip/tilt/focus (``wavedriver trade pl``): :func:`run_study` of a
:class:`PlTradeConfig`.

Paper section "Photonic Lantern as a Natural Guide Star ... Wavefront Sensor" and appendix "Low Order NGS WFS
simulations".  Every part runs for each lantern preset (``paper-literal``, ``few-mode``: lantern/presets.py):
1. Lantern checks: port single-mode table (V vs 2.405), MM-end guided-mode count per wavelength, flat-wavefront
   port throughput vs injection f-number (the throughput optimum), noiseless crosstalk and the linearised
   sigma_n vs f-number (the sensitivity optimum: lowest sigma_n with all three modes sensed).
2. sigma_n vs V magnitude for the achromatic PL, the broadband PL, the dispersed PL (at ``f_number``, default
   the paper's f/5.656, and again at each one's sensitivity optimum, labelled ``PRESET/pl-...@fN``) and the
   achromatic ZWFS at 3 px/pupil (ttf), each with the magnitude where it crosses sigma_10 = 10 pm (log-linear
   fit), the sigma per mode, the quadrature total over the modes and the Cramer-Rao floor for the same detected
   photons.
3. Noisy images at mV = 3 (ZWFS detector, PL ports) and the tip/tilt/focus PSDs (first preset).
4. Loop-rate argument for a faint star (default mV = 9, achromatic PL at the central wavelength, the paper's, and
   the broadband PL integrating the band, ``pl-broadband``): sigma_n to 5 Hz, the frequency where the
   integrated noise PSD reaches sigma_10 (a Nyquist limit), the frame rate (2x) and 0 dB bandwidth (frame rate/10);
   beside them the single-wavelength achromatic figure at each of the 5 wavelengths (``achromatic_spread``).
5. Convergence: the achromatic PL's linearised sigma_n at ``loop_mv`` with the default lantern numerics and with
   finer ones (coupled-mode: every resolution refined, CoupledModeNumerics.refined; BPM: half the pixel and half
   the step; unless given); a preset differing by more than ``convergence_tolerance`` is unconverged and its
   achromatic curves are left out of the sigma_10 crossing.  The same check covers the broadband PL at
   ``loop_mv``, the dispersed PL at ``image_mv`` (``by_sensor``; a failure leaves that curve out) and the
   single-wavelength figure at each of the 5 wavelengths (``per_wavelength``, reported).  The condition number
   of the interaction matrix is reported beside it: only above ``ILL_CONDITIONED`` (the reconstructor's
   singular-value cutoff ratio, 30) is the matrix called ill-conditioned.

Lantern method (lantern/transfer.py): ``coupled-mode`` (default, converged) or ``bpm``, chosen by the type of
``numerics``.

Flux convention (``flux``): ``detected`` keeps the lantern's port loss (physical); ``incident`` rescales each
wavelength image to its share of the photons entering the lantern (the paper's).  The Cramer-Rao floor
(``ideal_limit_pm``) uses the photons the sensor detects (each wavelength's share, its (lambda_c/lambda)^2
weight in the Fisher information): ideal_limit.py with N_eff = N sum_j f_j (lambda_c / lambda_j)^2.

The ZWFS "3 pixels/pupil" is read as a detector with 3 pixels across the pupil image: the ZWFS optics are
propagated on a finely sampled pupil (``--zwfs-sim-pixels``, default 48) and the detector sums 16 x 16 fine pixels
per coarse pixel (pixel edges on the pupil edge; the grid margin, where the dot scatters light, forms a thin outer
ring of pixels).  The ZWFS runs at the PL's central wavelength (545 nm) by default.

The JSON's top-level ``lantern``, ``sweep``-derived ``comparison``, ``loop_rate`` keys describe the first preset
(as before presets existed); ``presets`` holds every preset's figures and ``convergence`` its check.
The command line is :mod:`wavedriver_wfs.cli.trade_pl`.
"""
from __future__ import annotations

import dataclasses
import json
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
import scipy.fft

from wavedriver_sim.atomic_file import save_figure_atomic, write_text_atomic
from wavedriver_sim.batch.engine import serial_map
from wavedriver_sim.errors import require
from wavedriver_sim.physics.conventions import BAND_MIN_HZ, SIGMA_10_M, SIGMA_10_PM
from wavedriver_wfs.cache_dir import default_cache_dir
from wavedriver_wfs.lantern import make_sensor as make_lantern
from wavedriver_wfs.lantern.geometry import (
    PAPER_WAVELENGTHS,
    LanternGeometry,
    format_single_mode_table,
    single_mode_cutoff_wavelength,
    single_mode_table,
)
from wavedriver_wfs.lantern.injection import f_number_scan
from wavedriver_wfs.lantern.modes import count_lp_families
from wavedriver_wfs.lantern.options import LanternOptions
from wavedriver_wfs.lantern.presets import FLUX_MODES, PRESETS, geometry_record
from wavedriver_wfs.lantern.sensor import DEFAULT_PIXELS_PER_PUPIL, PL_SVD_CUTOFF
from wavedriver_wfs.lantern.transfer import (
    DEFAULT_NUMERICS,
    BPMNumerics,
    CoupledModeNumerics,
    LanternNumerics,
    default_numerics,
)
from wavedriver_wfs.sensors.base import DEFAULT_SVD_CUTOFF, BinnedDetectorSensor, WavefrontSensor
from wavedriver_wfs.sensors.ideal_limit import crb_mode_variance_rad2, ideal_limit
from wavedriver_wfs.sensors.registry import make_sensor
from wavedriver_wfs.studies.noise import (
    PM,
    NoiselessRun,
    StudyConfig,
    fit_mv,
    linear_theory_sigma,
    mv_at,
    noise_point,
    pupil_photons,
    simulate_noiseless,
)
from wavedriver_wfs.studies.progress import ProgressBar

PAPER = {"dispersed_mv_at_sigma10": 3.6, "zwfs_mv_at_sigma10": 1.3, "pl_sigma_n_mv3_pm": 8.0,
         "zwfs_sigma_n_mv3_pm": 22.0, "achromatic_sigma_n_mv9_pm": 108.0, "nonlinearity_rmse_pm": 0.032,
         "loop_f10_hz": 0.04, "loop_frame_rate_hz": 0.08, "loop_bandwidth_hz": 0.008, "f_number": 5.656}
DEFAULT_F_NUMBERS = (3.0, 4.0, 4.5, 5.0, 5.5, 5.656, 6.0, 6.5, 7.0, 7.5, 8.0, 8.5, 9.0, 9.5, 10.0, 11.0, 12.0, 13.0,
                     14.0, 16.0, 18.0, 20.0, 24.0)
LANTERN_NAMES = ("pl-achromatic", "pl-dispersed")
#: Condition number above which an interaction matrix is called ill-conditioned: the reconstructor's
#: singular-value cutoff ratio (a matrix beyond it would lose a mode).
ILL_CONDITIONED = 1.0 / PL_SVD_CUTOFF


@dataclass(frozen=True)
class PlTradeConfig:
    """What the lantern trade study runs: presets, time series, magnitudes (V), f-numbers, ZWFS, BPM, flux."""

    frames: int = 6000                 # 0.1 s frames per time series
    mv_min: float = -2.0               # brightest V magnitude
    mv_max: float = 10.0               # faintest V magnitude
    mv_step: float = 1.0
    image_mv: float = 3.0              # magnitude of the noisy-image figure
    loop_mv: float = 9.0               # star of the loop-rate argument and of the convergence check
    loop_draws: int = 16               # photon-noise realisations of the series for the loop limit's spread
    f_number: float = PAPER["f_number"]  # injection f-number of the main PL curves
    f_numbers: tuple[float, ...] = DEFAULT_F_NUMBERS  # f-numbers scanned for throughput and sigma_n
    pl_pixels_per_pupil: int = DEFAULT_PIXELS_PER_PUPIL  # pupil samples across for the lantern injection
    zwfs_pixels_per_pupil: int = 3     # ZWFS detector px across the pupil
    zwfs_sim_pixels: int = 48          # ZWFS simulation px across the pupil, a multiple of the detector's
    zwfs_wavelength_nm: float = 545.0
    path: str = "optical"              # sensor path: optical or linear
    seed: int = 0                      # master seed
    cache_dir: Path | None = None      # transfer-matrix cache; None: default_cache_dir()
    numerics: LanternNumerics = DEFAULT_NUMERICS  # coupled-mode (default) or BPM numerics: selects the method
    lanterns: tuple[str, ...] = PRESETS  # lantern presets, the first one fills the top-level JSON keys
    lantern_overrides: tuple[tuple[str, float], ...] = ()  # (name, SI value) geometry overrides for every preset
    flux: str = "detected"             # detected (after port loss) or incident (paper: each wavelength its share)
    fine_numerics: LanternNumerics | None = None  # convergence numerics; None: refined_numerics(numerics)
    convergence_tolerance: float = 0.05  # relative sigma_n change allowed between the two numerics

    def __post_init__(self):
        require(self.mv_step > 0 and self.mv_max > self.mv_min, "need mv-max > mv-min and mv-step > 0")
        require(len(self.f_numbers) >= 2 and all(f > 0 for f in self.f_numbers),
                "f-numbers must be >= 2 values, all > 0")
        require(8 <= self.pl_pixels_per_pupil <= 512,
                f"pl-pixels-per-pupil must be in [8, 512], got {self.pl_pixels_per_pupil}")
        require(self.zwfs_pixels_per_pupil >= 1,
                f"zwfs-pixels-per-pupil must be >= 1, got {self.zwfs_pixels_per_pupil}")
        require(self.flux in FLUX_MODES, f"--flux must be one of {', '.join(FLUX_MODES)}; got {self.flux!r}")
        require(self.loop_draws >= 1, f"loop-draws must be >= 1, got {self.loop_draws}")
        require(0 < self.convergence_tolerance < 1,
                f"convergence tolerance must be in (0, 1), got {self.convergence_tolerance}")
        _ = self.lantern_options  # validates presets, overrides and f-number (InputError naming the flag)

    @property
    def lantern_options(self) -> LanternOptions:
        return LanternOptions(tuple(self.lanterns), dict(self.lantern_overrides), self.f_number, self.flux)

    def geometry(self, preset: str) -> LanternGeometry:
        return self.lantern_options.geometry(preset)

    @property
    def fine(self) -> LanternNumerics:
        """The convergence check's finer numerics."""
        return self.fine_numerics or refined_numerics(self.numerics)

    @property
    def mvs(self) -> np.ndarray:
        """The swept V magnitudes, mv_min to mv_max inclusive."""
        return np.arange(self.mv_min, self.mv_max + 1e-9, self.mv_step)


def bpm_numerics(coarse: bool = False, pixel_um: float | None = None, step_um: float | None = None) -> BPMNumerics:
    """BPM numerics: the default, the coarse quick look, or the default with another pixel (window kept) or step."""
    numerics = default_numerics("bpm", coarse)
    assert isinstance(numerics, BPMNumerics)
    if pixel_um is None and step_um is None:
        return numerics
    require(not coarse, "--coarse cannot be combined with --bpm-pixel-um / --bpm-step-um")
    pixel = numerics.pixel if pixel_um is None else pixel_um * 1e-6
    require(0.1e-6 <= pixel <= 1.5e-6, f"bpm-pixel-um must be in [0.1, 1.5], got {pixel * 1e6}")
    return with_pixel(numerics, pixel, numerics.step if step_um is None else step_um * 1e-6)


def describe_numerics(numerics: LanternNumerics) -> str:
    """One line: the lantern method and its main numerics."""
    if isinstance(numerics, CoupledModeNumerics):
        return (f"coupled-mode lantern: pitch {numerics.pitch * 1e6:g} um ({numerics.core_pitch * 1e6:g} um at the "
                f"cores), {numerics.n_modes} modes per parity, {numerics.n_stations} stations")
    return (f"BPM lantern: grid {numerics.grid_size}^2 x {numerics.pixel * 1e6:g} um, step "
            f"{numerics.step * 1e6:g} um")


def with_pixel(numerics: BPMNumerics, pixel: float, step: float) -> BPMNumerics:
    """``numerics`` with another pixel (m; window kept, FFT-friendly even grid) and z step (m)."""
    window = numerics.grid_size * numerics.pixel
    n = scipy.fft.next_fast_len(int(np.ceil(window / pixel - 1e-6)))  # FFT-friendly, window kept
    return dataclasses.replace(numerics, pixel=pixel, grid_size=n + n % 2, step=step)


def refined_numerics(numerics: LanternNumerics) -> LanternNumerics:
    """Coupled-mode: every resolution doubled (CoupledModeNumerics.refined); BPM: half the pixel (same window)
    and half the z step."""
    if isinstance(numerics, CoupledModeNumerics):
        return numerics.refined()
    return with_pixel(numerics, numerics.pixel / 2, numerics.step / 2)


def _log(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def integrated_noise_limit(f: np.ndarray, psd: np.ndarray, target: float, f_min: float = BAND_MIN_HZ) -> float:
    """Highest frequency (Hz) up to which the integral of ``psd`` from f_min stays <= target**2 (trapezoid)."""
    sel = f >= f_min
    f, psd = f[sel], psd[sel]
    cum = np.concatenate([[0.0], np.cumsum(0.5 * (psd[1:] + psd[:-1]) * np.diff(f))])
    if cum[-1] <= target**2:
        return float(f[-1])
    i = int(np.searchsorted(cum, target**2))
    return float(np.interp(target**2, cum[i - 1:i + 1], f[i - 1:i + 1]))


def detected_ideal_limit(sensor: WavefrontSensor, photons: float, study: StudyConfig) -> dict:
    """Cramer-Rao floor (pm) for the photons ``sensor`` detects of ``photons`` entering its pupil.

    Each wavelength lambda_j carries the flat-image fraction f_j of the pupil photons; the Fisher information
    adds over wavelengths as 4 N f_j (2 pi / lambda_j)^2 C, i.e. N_eff = N sum_j f_j (lambda_c / lambda_j)^2
    photons at the central wavelength lambda_c.
    """
    wavelengths = np.atleast_1d(getattr(sensor, "wavelengths", (sensor.wavelength,)))
    fractions = getattr(sensor, "wavelength_fractions", None)
    if fractions is None:
        fractions = np.asarray(sensor.reference_image, dtype=float).reshape(len(wavelengths), -1).sum(axis=1)
    lam = float(sensor.wavelength)
    n_eff = photons * float(np.sum(fractions * (lam / wavelengths) ** 2))
    cov = getattr(sensor, "mode_covariance", None)
    cov = np.eye(sensor.n_modes) if cov is None else cov
    floor = ideal_limit(cov, n_eff, lam, study.frame_time, study.f_min)
    per_mode = np.sqrt(crb_mode_variance_rad2(cov, n_eff) * study.white_noise_band) * lam / (2 * np.pi)
    return {"detected_photons_per_frame": float(photons * fractions.sum()), "ideal_limit_pm": floor.per_mode * PM,
            "ideal_limit_total_pm": floor.total * PM, "ideal_limit_per_mode_pm": (per_mode * PM).tolist()}


def linearised_sigma(sensor, mv: float, frames: int) -> dict:
    """Linearised photon-noise sigma_n (pm, mode mean and per mode, to Nyquist) of ``sensor`` at V = ``mv``."""
    config = StudyConfig(frames=frames)
    per_mode = sensor.photon_noise_per_frame(pupil_photons(sensor, mv, config)) * np.sqrt(config.white_noise_band)
    kept = sensor.reconstructor.linear.n_kept
    # a mode dropped by the SVD cutoff is not sensed at all: no valid sigma_n then
    sigma = float(np.sqrt(np.mean(per_mode**2)) * PM) if kept == sensor.n_modes else None
    sv = np.asarray(sensor.reconstructor.linear.singular_values, dtype=float)
    return {"sigma_n_pm": sigma, "per_mode_pm": (per_mode * PM).tolist(), "modes_sensed": kept,
            "condition_number": float(sv[0] / sv[-1]) if sv[-1] > 0 else None}  # None: a singular value is 0


def sensitivity_scan(config: PlTradeConfig, preset: str, cache: Path, mv: float = 3.0,
                     map_points: Callable = serial_map) -> dict:
    """Linearised photon-noise sigma_n (tip/tilt/focus mean PSD, to Nyquist) at ``mv`` vs injection f-number."""
    f_numbers = list(config.f_numbers)
    out: dict[str, Any] = {"mv": mv, "f_numbers": f_numbers}
    rows = map_points(partial(sensitivity_point, config, preset, cache, mv),
                      [(name, f) for name in LANTERN_NAMES for f in f_numbers])
    for k, name in enumerate(LANTERN_NAMES):
        out[name] = rows[k * len(f_numbers):(k + 1) * len(f_numbers)]
        sig = [np.inf if r["sigma_n_pm"] is None else r["sigma_n_pm"] for r in out[name]]
        best = int(np.argmin(sig))
        out[f"{name}_most_sensitive_f_number"] = float(f_numbers[best]) if np.isfinite(sig[best]) else None
        out[f"{name}_most_sensitive_sigma_n_pm"] = float(sig[best]) if np.isfinite(sig[best]) else None
    return out


def sensitivity_point(config: PlTradeConfig, preset: str, cache, mv: float, point: tuple[str, float]) -> dict:
    """One lantern (name, injection f-number) of :func:`sensitivity_scan`."""
    name, f = point
    s = make_lantern(name, geometry=config.geometry(preset), preset=preset, numerics=config.numerics,
                     cache_dir=cache, f_number=f, flux=config.flux, pixels_per_pupil=config.pl_pixels_per_pupil)
    row = linearised_sigma(s, mv, config.frames)
    return {"throughput": s.port_throughput, **row}


def lantern_checks(geometry: LanternGeometry, sensors: dict, f_numbers: list[float]) -> dict:
    """Part 1: single-mode table, MM-end mode counts, f-number scan (throughput optimum), crosstalk."""
    disp = sensors["pl-dispersed"]  # its transfer matrices cover all five wavelengths
    modes = {f"{tm.wavelength * 1e9:.2f}": {"guided_modes": len(tm.modes), "lp_families": count_lp_families(tm.modes),
                                          "V_multimode_end": geometry.multimode_v_number(tm.wavelength),
                                          "port_power_reaching_guided_modes": np.sum(abs(tm.matrix) ** 2, 1).tolist()}
             for tm in disp.transfer}
    scan = f_number_scan(disp.transfer, disp.pupil.grid, disp._inside, f_numbers)
    mean = scan.mean(axis=1)
    central = len(disp.transfer) // 2
    crosstalk = {}
    for name, s in sensors.items():
        rec = s.reconstructor
        for amp in (10e-12, 100e-12):
            m = rec.reconstruct(s.images(np.eye(3) * amp), 1.0) / amp
            crosstalk[f"{name}/{amp * PM:.0f}pm"] = {"matrix": m.tolist(),
                                                    "max_offdiag": float(np.max(np.abs(m - np.diag(np.diag(m))))),
                                                    "max_diag_error": float(np.max(np.abs(np.diag(m) - 1)))}
        crosstalk[f"{name}/singular_values"] = rec.linear.singular_values.tolist()
    return {
        "single_mode": single_mode_table(geometry, PAPER_WAVELENGTHS),
        "ports_single_mode_above_nm": single_mode_cutoff_wavelength(geometry) * 1e9,
        "multimode_end": modes,
        "f_number_scan": {"f_numbers": list(f_numbers), "port_throughput": scan.tolist(),
                          "wavelengths_nm": [w * 1e9 for w in PAPER_WAVELENGTHS],
                          "max_throughput_f_number_mean": float(f_numbers[int(np.argmax(mean))]),
                          "max_throughput_mean": float(np.max(mean)),
                          "max_throughput_f_number_central": float(f_numbers[int(np.argmax(scan[:, central]))]),
                          "max_throughput_central": float(np.max(scan[:, central])),
                          "throughput_at_f_number": {n: s.port_throughput for n, s in sensors.items()}},
        "crosstalk": crosstalk,
    }


def magnitude_sweep(config: PlTradeConfig, sensors: dict, map_points: Callable = serial_map) -> tuple[dict, dict]:
    """Part 2 (and the runs reused by parts 3-4): sigma_n vs mV for every sensor (one point per sensor)."""
    results = map_points(partial(magnitude_point, config), list(sensors.items()))
    out = {name: summary for name, (summary, _) in zip(sensors, results)}
    runs = {name: run for name, (_, run) in zip(sensors, results)}
    for name, res in out.items():
        crossing = (f"sigma_10 crossed at mV = {res['mv_at_sigma10']:.2f} (quadrature sum: "
                    f"{res['mv_at_sigma10_total']:.2f})" if res["mv_at_sigma10"] is not None
                    else f"no sigma_10 crossing: {res['excluded_from_crossing']}")
        _log(f"{name:30s} {crossing}; non-linearity RMSE {res['nonlinearity_rmse_pm']:.3g} pm")
    return out, runs


def magnitude_point(config: PlTradeConfig, item: tuple[str, WavefrontSensor]) -> tuple[dict, NoiselessRun]:
    """Part 2 for one (name, sensor): its summary and its noiseless run."""
    name, sensor = item
    mvs, seed = config.mvs, config.seed
    study = StudyConfig(frames=config.frames, seed=config.seed, path=config.path)
    t0 = time.monotonic()
    run = simulate_noiseless(sensor, study, progress=ProgressBar(f"{name:13s} images"))
    points = []
    for i, mv in enumerate(mvs):
        photons = pupil_photons(sensor, mv, study)
        pt = noise_point(sensor, run, photons, np.random.default_rng([seed, 1, i]))
        summary = pt.summary()
        floor = detected_ideal_limit(sensor, photons, study)
        points.append({"mv": float(mv), **summary,
                       "ideal_limit_pupil_photons_pm": summary["ideal_limit_pm"], **floor,
                       "ratio_to_ideal": pt.sigma_n * PM / floor["ideal_limit_pm"],
                       "ratio_to_ideal_total": pt.sigma_n_total * PM / floor["ideal_limit_total_pm"],
                       "per_mode_pm": (pt.per_mode * PM).tolist()})
    sig = np.array([p["sigma_n_pm"] for p in points]) / PM
    tot = np.array([p["sigma_n_total_pm"] for p in points]) / PM
    fit, fit_tot = fit_mv(mvs, sig), fit_mv(mvs, tot)
    record = sensor.lantern_record() if hasattr(sensor, "lantern_record") else {}
    kept = int(sensor.reconstructor.linear.n_kept)
    summary = {**record, "n_pixels": int(sensor.reference_image.size), "modes_sensed": kept,
            "throughput": float(getattr(sensor, "port_throughput", sensor.reference_image.sum())),
            "mode_names": list(sensor.mode_names),
            "points": points, "fit_log10_sigma_n_m": {"intercept": fit[0], "slope_per_mag": fit[1]},
            "mv_at_sigma10": mv_at(fit, SIGMA_10_M), "mv_at_sigma10_total": mv_at(fit_tot, SIGMA_10_M),
            "sigma_n_at_mv3_pm": 10 ** (fit[0] + fit[1] * 3.0) * PM,
            "sigma_n_total_at_mv3_pm": 10 ** (fit_tot[0] + fit_tot[1] * 3.0) * PM,
            "nonlinearity_rmse_pm": points[0]["linearity_error_pm"],
            "wall_time_s": time.monotonic() - t0}
    if kept < sensor.n_modes:
        blank_crossing(summary, f"{sensor.n_modes - kept} of {sensor.n_modes} modes below the SVD cutoff "
                                f"(not sensed): the mean sigma_n is not comparable")
    return summary, run


def blank_crossing(res: dict, reason: str) -> None:
    """Leave a curve out of the sigma_10 crossing: keep its fitted value under ``*_excluded``, say why."""
    if res.get("excluded_from_crossing"):
        res["excluded_from_crossing"] += f"; {reason}"
        return
    res["mv_at_sigma10_excluded"] = res["mv_at_sigma10"]
    res["mv_at_sigma10"] = None
    res["mv_at_sigma10_total"] = None
    res["excluded_from_crossing"] = reason


def white_noise_level(f: np.ndarray, psd: np.ndarray, f_min: float = BAND_MIN_HZ) -> float:
    """The level (m^2/Hz) of a white PSD fitted to ``psd`` over [f_min, f_max]: its mean over the band's bins,
    the least-squares constant and an unbiased estimate of the level for any number of bins."""
    return float(np.mean(psd[f >= f_min]))


def loop_rate(mv: float, seed: int, sensor, run, draws: int = 1) -> dict:
    """Part 4: the paper's loop-rate argument for a star of V = ``mv``, from the noise level.

    The mode-mean noise PSD of each of ``draws`` photon-noise realisations of the series is fitted with a
    white level S; the band where that noise reaches sigma_10 is f10 = sigma_10^2 / S = (sigma_10 / sigma_n)^2
    f_max, with sigma_n the noise integrated to f_max (Nyquist).  The median over the draws is the figure and
    the 16-84 % range its Monte-Carlo spread; the frame rate 2 f10 and the 0 dB bandwidth a tenth of it follow
    as in the paper.  ``f10_cumulative_crossing_hz``: where the first draw's own cumulative integral from f_min
    crosses sigma_10^2 (a few bins of a single periodogram: a noisy estimator, kept for comparison).
    """
    config = run.config
    photons = pupil_photons(sensor, mv, config)
    nyquist = 0.5 / config.frame_time
    points = [noise_point(sensor, run, photons, np.random.default_rng([seed, 4, k])) for k in range(draws)]
    levels = np.array([white_noise_level(pt.f, pt.noise_psd, config.f_min) for pt in points])
    f10s = SIGMA_10_M**2 / levels
    f10 = float(np.median(f10s))
    pt = points[0]
    frame_rate = 2 * f10
    floor = detected_ideal_limit(sensor, photons, config)
    sigma_n = float(np.median([p.sigma_n for p in points]))
    return {"sensor": sensor.name, "mv": mv, "modes_sensed": int(sensor.reconstructor.linear.n_kept),
            "sigma_n_to_nyquist_pm": sigma_n * PM,
            "sigma_n_total_pm": float(np.median([p.sigma_n_total for p in points])) * PM,
            "per_mode_pm": (np.median([p.per_mode for p in points], axis=0) * PM).tolist(),
            "ideal_limit_pm": floor["ideal_limit_pm"], "ratio_to_ideal": sigma_n * PM / floor["ideal_limit_pm"],
            "nyquist_hz": nyquist, "draws": draws,
            "noise_psd_level_pm2_hz": float(np.median(levels)) * PM**2,
            "f10_hz": f10, "f10_spread_hz": [float(np.percentile(f10s, 16)), float(np.percentile(f10s, 84))],
            "f10_from": f"(sigma_10 / sigma_n)^2 x {nyquist:g} Hz with the fitted white-noise level, median of "
                        f"{draws} noise realisations",
            "f10_cumulative_crossing_hz": integrated_noise_limit(pt.f, pt.noise_psd, SIGMA_10_M, config.f_min),
            "max_frame_rate_hz": frame_rate, "max_0dB_bandwidth_hz": frame_rate / 10,
            "timescale_of_bandwidth_s": 10 / frame_rate}


def convergence_point(config: PlTradeConfig, cache, item: tuple[str, tuple[float, ...]]) -> dict:
    """Part 5 for one preset: the achromatic PL's linearised sigma_n at ``loop_mv`` on the default and fine grids,
    at each of ``f_numbers`` (the first is the main f-number); see :func:`convergence_record`."""
    preset, f_numbers = item
    geometry = config.geometry(preset)
    out: dict[str, Any] = {}
    for f in f_numbers:
        rows = {}
        for label, numerics in (("default", config.numerics), ("fine", config.fine)):
            s = make_lantern("pl-achromatic", geometry=geometry, preset=preset, numerics=numerics, cache_dir=cache,
                             f_number=f, flux=config.flux, progress=True, pixels_per_pupil=config.pl_pixels_per_pupil)
            rows[label] = linearised_sigma(s, config.loop_mv, config.frames)
        out[f"f{f:g}"] = convergence_record(rows["default"], rows["fine"], config.convergence_tolerance) | {
            "f_number": f, "mv": config.loop_mv}
    main = out[f"f{f_numbers[0]:g}"]
    f = f_numbers[0]
    by_sensor: dict[str, Any] = {}
    for name, mv in (("pl-broadband", config.loop_mv), ("pl-dispersed", config.image_mv)):
        rows = {}
        for label, numerics in (("default", config.numerics), ("fine", config.fine)):
            s = make_lantern(name, geometry=geometry, preset=preset, numerics=numerics, cache_dir=cache,
                             f_number=f, flux=config.flux, progress=True, pixels_per_pupil=config.pl_pixels_per_pupil)
            rows[label] = linearised_sigma(s, mv, config.frames)
        by_sensor[name] = convergence_record(rows["default"], rows["fine"], config.convergence_tolerance) | {
            "f_number": f, "mv": mv}
    per_wavelength = {}
    for wl in PAPER_WAVELENGTHS:
        default, fine = (single_wavelength_sigma(config, preset, numerics, cache, wl, f)
                         for numerics in (config.numerics, config.fine))
        per_wavelength[f"{wl * 1e9:.2f}"] = convergence_record(default, fine, config.convergence_tolerance) | {
            "f_number": f, "mv": config.loop_mv}
    return {**main, "by_f_number": out, "by_sensor": by_sensor, "per_wavelength": per_wavelength,
            "numerics": {"default": dataclasses.asdict(config.numerics), "fine": dataclasses.asdict(config.fine)}}


def single_wavelength_sigma(config: PlTradeConfig, preset: str, numerics: LanternNumerics, cache, wavelength: float,
                            f_number: float) -> dict:
    """:func:`linearised_sigma` at ``loop_mv`` of an achromatic lantern at ``wavelength`` (m) alone."""
    from wavedriver_wfs.lantern.sensor import PhotonicLanternSensor

    s = PhotonicLanternSensor("pl-achromatic", (wavelength,), geometry=config.geometry(preset), preset=preset,
                              numerics=numerics, cache_dir=cache, f_number=f_number, flux=config.flux,
                              pixels_per_pupil=config.pl_pixels_per_pupil)
    return linearised_sigma(s, config.loop_mv, config.frames) | {"port_throughput": s.port_throughput}


def achromatic_spread(config: PlTradeConfig, preset: str, cache) -> dict:
    """The single-wavelength achromatic lantern at each of the paper's 5 wavelengths (linearised sigma_n at
    ``loop_mv``, per mode, condition number, port throughput): the spread the band-integrated figure averages."""
    rows = {f"{wl * 1e9:.2f}": single_wavelength_sigma(config, preset, config.numerics, cache, wl, config.f_number)
            for wl in PAPER_WAVELENGTHS}
    sig = [r["sigma_n_pm"] for r in rows.values() if r["sigma_n_pm"] is not None]
    return {"mv": config.loop_mv, "by_wavelength_nm": rows, "min_pm": min(sig) if sig else None,
            "max_pm": max(sig) if sig else None}


PORTS = 4                      # the paper's lantern: 4 ports to sense 3 modes
THROUGHPUT_OPTIMUM_TOLERANCE = 0.02  # f/5.656 "maximises the throughput" if within 2 % of the scan's maximum
NO_CROSSTALK = 0.01            # noiseless off-diagonal response (per unit mode) below which "no crosstalk" holds


def paper_statements(info: dict, f_number: float) -> dict:
    """Which of the paper's statements about its lantern the preset ``info`` (one ``presets`` entry, after the
    spread is computed) satisfies, each with the numbers that decide it:

    * ``single_mode_ports``: every port single-moded over 502.5-587.5 nm (V below 2.405);
    * ``throughput_optimum``: f/``f_number`` maximises the flat-wavefront port throughput (mean over the band;
      within ``THROUGHPUT_OPTIMUM_TOLERANCE`` of the scan's maximum);
    * ``senses_tip_tilt_focus``: the achromatic lantern at the central wavelength keeps all three modes above the
      SVD cutoff with no noiseless crosstalk (``NO_CROSSTALK``); the wavelengths where the single-wavelength
      lantern does so are listed;
    * ``mode_count``: the MM end guides as many modes as there are ports (``PORTS``), the mode-matched lantern.
    """
    checks = info["checks"]
    scan = checks["f_number_scan"]
    fs = list(scan["f_numbers"])
    mean = np.mean(np.asarray(scan["port_throughput"]), axis=1)
    at = float(np.interp(f_number, fs, mean)) if fs[0] <= f_number <= fs[-1] else None
    best = float(np.max(mean))
    spread = info["achromatic_spread"]["by_wavelength_nm"]
    sensed_nm = [k for k, r in spread.items() if r["modes_sensed"] == 3]
    central = list(spread)[len(spread) // 2]
    xt = checks["crosstalk"].get("pl-achromatic/10pm", {}).get("max_offdiag")
    guided = {k: r["guided_modes"] for k, r in checks["multimode_end"].items()}
    return {
        "single_mode_ports": {"satisfied": all(r["single_mode"] for r in checks["single_mode"]),
                              "V": [r["V"] for r in checks["single_mode"]],
                              "single_mode_above_nm": checks["ports_single_mode_above_nm"]},
        "throughput_optimum": {"satisfied": at is not None and at >= (1 - THROUGHPUT_OPTIMUM_TOLERANCE) * best,
                               "f_number": f_number, "throughput_at_f_number": at,
                               "max_throughput": best, "max_at_f_number": float(fs[int(np.argmax(mean))])},
        "senses_tip_tilt_focus": {"satisfied": central in sensed_nm and xt is not None and xt < NO_CROSSTALK,
                                  "central_nm": central, "max_offdiag_noiseless": xt,
                                  "wavelengths_sensing_all_three_nm": sensed_nm},
        "mode_count": {"satisfied": all(n == PORTS for n in guided.values()), "ports": PORTS,
                       "guided_modes_by_wavelength_nm": guided},
    }


def convergence_record(default: dict, fine: dict, tolerance: float) -> dict:
    """``default_pm``, ``fine_pm``, ``rel_diff`` (|default - fine| / fine), ``condition_number`` (default grid's
    interaction matrix, largest / smallest singular value) and ``converged`` (rel_diff <= tolerance)."""
    a, b = default["sigma_n_pm"], fine["sigma_n_pm"]
    rel = abs(a - b) / b if a is not None and b is not None else None
    return {"default_pm": a, "fine_pm": b, "rel_diff": rel, "tolerance": tolerance,
            "condition_number": default["condition_number"], "condition_number_fine": fine["condition_number"],
            "default_per_mode_pm": default["per_mode_pm"], "fine_per_mode_pm": fine["per_mode_pm"],
            "converged": bool(rel is not None and rel <= tolerance)}


def exclude_unconverged(sweep: dict, preset: str, convergence: dict) -> list[str]:
    """Leave ``preset``'s curves whose check failed out of the sigma_10 crossing (achromatic: by f-number;
    broadband and dispersed at the main f-number: ``by_sensor``); returns their names."""
    excluded = []
    by_sensor = convergence.get("by_sensor", {})
    for name, res in sweep.items():
        short = name.removeprefix(f"{preset}/")
        if short in by_sensor:
            check = by_sensor[short]
        elif name.startswith(f"{preset}/pl-achromatic"):
            check = convergence["by_f_number"].get(f"f{res['f_number']:g}", convergence)
        else:
            continue
        if check["converged"]:
            continue
        if check["rel_diff"] is None:
            why = f"no linearised sigma_n at mV {check['mv']:g} with both numerics (a mode below the SVD cutoff)"
        else:
            why = (f"linearised sigma_n at mV {check['mv']:g} differs by {100 * check['rel_diff']:.0f} % between "
                   f"the default and the fine lantern numerics (tolerance {100 * check['tolerance']:.0f} %)")
        blank_crossing(res, f"{conditioning(check['condition_number'])}: {why}; condition number "
                            f"{_condition(check['condition_number'])}")
        excluded.append(name)
    return excluded


def image_figure(image_mv: float, seed: int, sensors: dict, runs: dict, dispersed: str, path: Path) -> dict:
    """Part 3: first noisy frame of the ZWFS and the ``dispersed`` PL at V = ``image_mv`` and the ttf PSDs."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rng = np.random.default_rng([seed, 3])
    config = runs["zwfs"].config
    info: dict[str, Any] = {"mv": image_mv}
    fig, ax = plt.subplots(1, 3, figsize=(15, 4.2))
    for a, key, title in ((ax[0], "zwfs", "achromatic ZWFS"), (ax[1], dispersed, "dispersed PL ports")):
        s = sensors[key]
        photons = pupil_photons(s, image_mv, config)
        noisy = rng.poisson(runs[key].images[0] * photons)
        panel = s.image_panels(noisy)[0]
        im = a.imshow(panel, origin="lower", cmap="inferno")
        fig.colorbar(im, ax=a, label="counts")
        a.set_title(f"{title} ({key}), mV = {image_mv:g}, {photons:.3g} photons/frame", fontsize=8)
        info[title] = {"sensor": key, "photons_per_frame": photons, "counts": panel.tolist()}
    ax[1].set_xlabel("port (centre, 0, 120, 240 deg)")
    ax[1].set_ylabel("wavelength index (502.5 ... 587.5 nm)")
    for name, s in sensors.items():
        pt = noise_point(s, runs[name], pupil_photons(s, image_mv, config), np.random.default_rng([seed, 5]))
        ax[2].loglog(pt.f[1:], pt.noise_psd[1:] * PM**2, lw=0.8,
                     label=f"{name} noise, sigma_n = {pt.sigma_n * PM:.1f} pm")
        info[f"{name}_sigma_n_pm"] = pt.sigma_n * PM
        info[f"{name}_sigma_n_total_pm"] = pt.sigma_n_total * PM
        if name == dispersed:
            ax[2].loglog(pt.f[1:], pt.signal_psd[1:] * PM**2, "k", lw=0.8,
                         label=f"signal (noiseless reconstruction), sigma_s = {pt.sigma_s * PM:.0f} pm")
    ax[2].set_xlabel("frequency [Hz]")
    ax[2].set_ylabel("tip/tilt/focus mean PSD [pm$^2$/Hz]")
    ax[2].legend(fontsize=6)
    fig.tight_layout()
    save_figure_atomic(fig, path, dpi=120)
    plt.close(fig)
    return info


def sweep_figure(sweep: dict, presets: dict, path: Path) -> None:
    """One row per preset: sigma_n vs mV (its PL curves beside the ZWFS, CRB floors dashed), flat port
    throughput vs f-number, linearised sigma_n vs f-number."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(presets), 3, figsize=(18, 4.8 * len(presets)), squeeze=False)
    for ax, (preset, info) in zip(axes, presets.items()):
        for name, res in sweep.items():
            if not (name == "zwfs" or name.startswith(f"{preset}/")):
                continue
            mv = [p["mv"] for p in res["points"]]
            cross = res["mv_at_sigma10"]
            label = name.removeprefix(f"{preset}/") + (
                f": sigma_10 at mV = {cross:.2f}" if cross is not None else ": left out of the crossing")
            line, = ax[0].semilogy(mv, [p["sigma_n_pm"] for p in res["points"]], "o-", ms=3, label=label)
            ax[0].semilogy(mv, [p["ideal_limit_pm"] for p in res["points"]], "--", lw=0.8, color=line.get_color())
        ax[0].plot([], [], "k--", lw=0.8, label="dashed: Cramer-Rao floor, same detected photons")
        ax[0].axhline(SIGMA_10_PM, color="k", ls=":", label="sigma_10 = 10 pm")
        loop = info["loop_rate"]
        ax[0].plot([loop["mv"]], [loop["sigma_n_to_nyquist_pm"]], "k*", ms=10,
                   label=f"pl-achromatic mV={loop['mv']:g}: {loop['sigma_n_to_nyquist_pm']:.0f} pm")
        ax[0].set_title(f"{preset} lantern ({info['flux']} flux)", fontsize=10)
        ax[0].set_xlabel("V magnitude")
        ax[0].set_ylabel("sigma_n, tip/tilt/focus mean [pm rms]")
        ax[0].legend(fontsize=7)
        ax[0].grid(True, which="both", alpha=0.3)
        scan = info["checks"]["f_number_scan"]
        f = scan["f_numbers"]
        thr = np.array(scan["port_throughput"])
        for j, wl in enumerate(scan["wavelengths_nm"]):
            ax[1].plot(f, thr[:, j], label=f"{wl:.2f} nm")
        ax[1].plot(f, thr.mean(axis=1), "k", lw=2,
                   label=f"mean: max {scan['max_throughput_mean']:.3f} at f/{scan['max_throughput_f_number_mean']:g}")
        ax[1].axvline(PAPER["f_number"], color="gray", ls=":", label="f/5.656 (paper)")
        ax[1].set_xlabel("injection f-number")
        ax[1].set_ylabel("flat-wavefront port throughput")
        ax[1].legend(fontsize=7)
        sens = info["checks"]["sensitivity_scan"]
        for name in LANTERN_NAMES:
            ax[2].semilogy(sens["f_numbers"],
                           [np.nan if r["sigma_n_pm"] is None else r["sigma_n_pm"] for r in sens[name]], "o-", ms=3,
                           label=f"{name}: {_best_label(sens[f'{name}_most_sensitive_f_number'])}")
        ax[2].axhline(SIGMA_10_PM, color="k", ls=":", label="sigma_10")
        ax[2].axvline(PAPER["f_number"], color="gray", ls=":")
        ax[2].set_xlabel("injection f-number")
        ax[2].set_ylabel(f"linearised sigma_n at mV = {sens['mv']:g} [pm]")
        ax[2].legend(fontsize=7)
    fig.tight_layout()
    save_figure_atomic(fig, path, dpi=110)
    plt.close(fig)


def _best_label(f: float | None) -> str:
    gaps = " (gaps: a mode below the SVD cutoff)"
    return (f"best f/{f:g}" if f is not None else "no f-number senses all modes") + gaps


def _condition(value: float | None) -> str:
    return "infinite" if value is None else f"{value:.3g}"


def numerics_level(numerics: LanternNumerics) -> str:
    """``default``, ``coarse`` (``--coarse``, the quick look) or ``custom``: which lantern numerics a run used."""
    for level, coarse in (("default", False), ("coarse", True)):
        if numerics == default_numerics(numerics.method, coarse):
            return level
    return "custom"


def conditioning(condition_number: float | None) -> str:
    """``ill-conditioned`` if the condition number exceeds ILL_CONDITIONED (or is infinite), else
    ``unconverged``: the words for a failed convergence check."""
    return "ill-conditioned" if condition_number is None or condition_number > ILL_CONDITIONED else "unconverged"


def _comparison(preset: str, sweep: dict, images: dict, loop: dict, loop_opt: dict | None, opt: str | None,
                loop_band: dict | None = None, spread: dict | None = None) -> dict:
    """The paper-comparison figures of one preset (names as before presets, without the preset prefix)."""
    def short(name: str) -> str:
        return name.removeprefix(f"{preset}/")

    mine = {k: v for k, v in sweep.items() if k.startswith(f"{preset}/")}
    out = {
        "pl-dispersed_mv_at_sigma10": sweep[f"{preset}/pl-dispersed"]["mv_at_sigma10"],
        "zwfs_mv_at_sigma10": sweep["zwfs"]["mv_at_sigma10"],
        "pl-achromatic_mv_at_sigma10": sweep[f"{preset}/pl-achromatic"]["mv_at_sigma10"],
        "pl-dispersed_sigma_n_mv3_pm": images.get(f"{preset}/pl-dispersed_sigma_n_pm"),
        "pl-achromatic_sigma_n_mv3_pm": images.get(f"{preset}/pl-achromatic_sigma_n_pm"),
        "zwfs_sigma_n_mv3_pm": images.get("zwfs_sigma_n_pm"),
        "pl-achromatic_sigma_n_mv9_pm": loop["sigma_n_to_nyquist_pm"],
        **{f"{short(k)}_mv_at_sigma10": v["mv_at_sigma10"] for k, v in mine.items() if "@" in k},
        **{f"{short(k)}_sigma_n_mv3_pm": images.get(f"{k}_sigma_n_pm") for k in mine if "@" in k},
    }
    if loop_opt is not None and opt is not None:
        out[f"{short(opt)}_sigma_n_mv9_pm"] = loop_opt["sigma_n_to_nyquist_pm"]
    if loop_band is not None:
        # a mode below the SVD cutoff is not sensed: its noise is then no noise, and the mean not comparable
        sensed = loop_band["modes_sensed"] == len(loop_band["per_mode_pm"])
        out["pl-broadband_sigma_n_mv9_pm"] = loop_band["sigma_n_to_nyquist_pm"] if sensed else None
        out["pl-broadband_per_mode_mv9_pm"] = loop_band["per_mode_pm"]
        out["pl-broadband_modes_sensed"] = loop_band["modes_sensed"]
        out["pl-broadband_mv_at_sigma10"] = sweep[f"{preset}/pl-broadband"]["mv_at_sigma10"]
    at9 = [p for p in sweep[f"{preset}/pl-dispersed"]["points"] if abs(p["mv"] - loop["mv"]) < 1e-9]
    out["pl-dispersed_sigma_n_mv9_pm"] = at9[0]["sigma_n_pm"] if at9 else None
    if spread is not None:
        out["pl-achromatic_by_wavelength_sigma_n_mv9_pm"] = {
            k: v["sigma_n_pm"] for k, v in spread["by_wavelength_nm"].items()}
    out["nonlinearity_rmse_pm"] = {short(n): mine[n]["nonlinearity_rmse_pm"] for n in mine} | {
        "zwfs": sweep["zwfs"]["nonlinearity_rmse_pm"]}
    out["excluded_from_crossing"] = {short(n): c["excluded_from_crossing"] for n, c in mine.items()
                                     if c.get("excluded_from_crossing")}
    return out


ZWFS_SAMPLING_SCAN = (6, 9, 12, 24, 48, 96)  # optics px across the pupil for the ZWFS sampling scan


def zwfs_sampling_scan(config: PlTradeConfig, sim_pixels=ZWFS_SAMPLING_SCAN, mv: float = 3.0) -> list[dict]:
    """The achromatic ZWFS with its detector fixed (``zwfs_pixels_per_pupil``) against the sampling of the optics
    simulated before the detector bins them: linearised photon-noise sigma_n (pm, mode mean to Nyquist) at
    ``mv`` and the mV where it reaches sigma_10 (sigma_n scales as 10^(0.2 mV) in the photon-noise limit)."""
    from wavedriver_wfs.sensors.pupils import make_basis, make_pupil
    from wavedriver_wfs.sensors.registry import OPTICAL_SENSORS

    study = StudyConfig(frames=config.frames)
    rows = []
    for n in sim_pixels:
        if n % config.zwfs_pixels_per_pupil:
            continue
        pupil = make_pupil("circular", n)
        fine = OPTICAL_SENSORS["zwfs"](pupil, make_basis(pupil, "ttf"), wavelength=config.zwfs_wavelength_nm * 1e-9,
                                       svd_cutoff=DEFAULT_SVD_CUTOFF)
        sensor = BinnedDetectorSensor(fine, config.zwfs_pixels_per_pupil)
        photons = pupil_photons(sensor, mv, study)
        sigma = linear_theory_sigma(sensor.reconstructor, sensor.reference_image, photons, study.white_noise_band)
        rows.append({"sim_pixels_per_pupil": n, "sigma_n_pm": sigma * PM,
                     "mv_at_sigma10": mv + 5 * np.log10(SIGMA_10_M / sigma)})
    return rows


def _zwfs(config: PlTradeConfig) -> BinnedDetectorSensor:
    fine = make_sensor("zwfs", pupil="circular", modes="ttf", pixels_per_pupil=config.zwfs_sim_pixels,
                       wavelength=config.zwfs_wavelength_nm * 1e-9, svd_cutoff=DEFAULT_SVD_CUTOFF)
    zwfs = BinnedDetectorSensor(fine, config.zwfs_pixels_per_pupil)
    zwfs.name = "zwfs"
    return zwfs


def run_study(config: PlTradeConfig, out: Path, map_points: Callable = serial_map) -> dict:
    """All five parts for every preset; writes out/trade_pl.json and the PNGs, returns that result.

    ``map_points(fn, items) -> list`` runs the independent points (f-number scan, one magnitude
    sweep per sensor, one convergence check per preset): in this process by default, or
    ``wavedriver_sim.batch.engine.ordered_map``.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.monotonic()
    numerics, f_numbers = config.numerics, list(config.f_numbers)
    cache = Path(config.cache_dir) if config.cache_dir else default_cache_dir()
    _log(f"trade pl: lanterns {', '.join(config.lanterns)}, {config.flux} flux; transfer matrices cached in {cache}; "
         f"{describe_numerics(numerics)}")
    t0 = time.monotonic()
    presets: dict[str, dict[str, Any]] = {}
    sensors: dict[str, WavefrontSensor] = {}
    for preset in config.lanterns:
        geometry = config.geometry(preset)
        _log(f"lantern {preset}: multimode end {2 * geometry.multimode_radius * 1e6:.2f} um, taper factor "
             f"{geometry.taper_factor:.3f}\n{format_single_mode_table(geometry)}")
        lanterns = {name: make_lantern(name, geometry=geometry, preset=preset, numerics=numerics, cache_dir=cache,
                                       progress=True, f_number=config.f_number, flux=config.flux,
                                       pixels_per_pupil=config.pl_pixels_per_pupil)
                    for name in ("pl-dispersed", "pl-achromatic", "pl-broadband")}
        checks = lantern_checks(geometry, lanterns, f_numbers)
        checks["sensitivity_scan"] = sensitivity_scan(config, preset, cache, map_points=map_points)
        for key, row in checks["multimode_end"].items():
            _log(f"  MM end {key} nm: {row['guided_modes']} guided LP modes ({row['lp_families']} LP families)")
        fs, sens = checks["f_number_scan"], checks["sensitivity_scan"]
        best = {name: sens[f"{name}_most_sensitive_f_number"] for name in LANTERN_NAMES}
        _log(f"  flat port throughput at f/{config.f_number:g}: "
             f"{ {k: round(v, 3) for k, v in fs['throughput_at_f_number'].items()} }; maximum of the mean over "
             f"wavelengths {fs['max_throughput_mean']:.3f} at f/{fs['max_throughput_f_number_mean']:g}; "
             f"most sensitive f-numbers {best}")
        for name, s in lanterns.items():
            sensors[f"{preset}/{name}"] = s
        for name in ("pl-dispersed", "pl-achromatic"):
            f = best[name]
            if f is not None and f"{preset}/{name}@f{f:g}" not in sensors:
                sensors[f"{preset}/{name}@f{f:g}"] = make_lantern(
                    name, geometry=geometry, preset=preset, numerics=numerics, cache_dir=cache, f_number=f,
                    flux=config.flux, pixels_per_pupil=config.pl_pixels_per_pupil)
        presets[preset] = {**geometry_record(preset, geometry), "flux": config.flux, "f_number": config.f_number,
                           "checks": checks,
                           "throughput_optimum": {"f_number": fs["max_throughput_f_number_mean"],
                                                  "port_throughput_mean": fs["max_throughput_mean"],
                                                  "f_number_central": fs["max_throughput_f_number_central"],
                                                  "port_throughput_central": fs["max_throughput_central"]},
                           "sensitivity_optimum": {name: {"f_number": best[name],
                                                          "sigma_n_pm": sens[f"{name}_most_sensitive_sigma_n_pm"],
                                                          "mv": sens["mv"]} for name in LANTERN_NAMES}}
    t_lantern = time.monotonic() - t0
    zwfs = _zwfs(config)
    sensors["zwfs"] = zwfs
    sampling = zwfs_sampling_scan(config)
    _log("  3 px ZWFS at mV 3 vs the optics' sampling: " + ", ".join(
        f"{r['sim_pixels_per_pupil']} px {r['sigma_n_pm']:.1f} pm" for r in sampling))
    t0 = time.monotonic()
    checked = [(p, tuple(dict.fromkeys(
        [config.f_number] + ([] if presets[p]["sensitivity_optimum"]["pl-achromatic"]["f_number"] is None
                             else [presets[p]["sensitivity_optimum"]["pl-achromatic"]["f_number"]]))))
        for p in config.lanterns]
    convergence = dict(zip(config.lanterns, map_points(partial(convergence_point, config, cache), checked)))
    t_convergence = time.monotonic() - t0
    for preset, check in convergence.items():
        _log(f"  {preset}: achromatic sigma_n at mV {config.loop_mv:g}, f/{config.f_number:g}: default grid "
             f"{check['default_pm']} pm, fine grid {check['fine_pm']} pm, condition number "
             f"{_condition(check['condition_number'])}: "
             f"{'converged' if check['converged'] else conditioning(check['condition_number']).upper()}")
    sweep, runs = magnitude_sweep(config, sensors, map_points)
    for preset in config.lanterns:
        presets[preset]["excluded_from_crossing"] = exclude_unconverged(sweep, preset, convergence[preset])
        presets[preset]["convergence"] = convergence[preset]
    first = config.lanterns[0]
    images = image_figure(config.image_mv, config.seed, sensors, runs, f"{first}/pl-dispersed",
                          out / "trade_pl_images.png")
    for preset, info in presets.items():
        ach, band = f"{preset}/pl-achromatic", f"{preset}/pl-broadband"
        info["loop_rate"] = loop_rate(config.loop_mv, config.seed, sensors[ach], runs[ach], config.loop_draws)
        info["loop_rate_broadband"] = loop_rate(config.loop_mv, config.seed, sensors[band], runs[band],
                                                config.loop_draws)
        info["achromatic_spread"] = achromatic_spread(config, preset, cache)
        opt = next((k for k in sensors if k.startswith(f"{ach}@")), None)
        info["loop_rate_optimal_f"] = (
            None if opt is None else loop_rate(config.loop_mv, config.seed, sensors[opt], runs[opt],
                                               config.loop_draws) | {"sensor": opt})
        info["comparison"] = _comparison(preset, sweep, images, info["loop_rate"], info["loop_rate_optimal_f"], opt,
                                         info["loop_rate_broadband"], info["achromatic_spread"])
        info["paper_statements"] = paper_statements(info, config.f_number)
    sweep_figure(sweep, presets, out / "trade_pl_sigma_n.png")
    head = presets[first]
    result: dict[str, Any] = {
        "lanterns": list(config.lanterns), "flux": config.flux, "f_number": config.f_number,
        "geometry": head["geometry"], "lantern_method": numerics.method,
        "lantern_numerics": dataclasses.asdict(numerics), "lantern_numerics_fine": dataclasses.asdict(config.fine),
        "lantern_numerics_level": numerics_level(numerics),
        "frames": config.frames, "path": config.path,
        "pl_pixels_per_pupil": config.pl_pixels_per_pupil,
        "zwfs": {"detector_pixels_per_pupil": config.zwfs_pixels_per_pupil,
                 "sim_pixels_per_pupil": config.zwfs_sim_pixels,
                 "wavelength_nm": config.zwfs_wavelength_nm, "detector_shape": list(zwfs.shape),
                 "sampling_scan_mv3": sampling},
        "most_sensitive_f_numbers": {n: v["f_number"] for n, v in head["sensitivity_optimum"].items()},
        "lantern": {**head["checks"], "preset": first, "geometry": head["geometry"]},
        "presets": presets,
        "convergence": {p: {k: c[k] for k in ("default_pm", "fine_pm", "rel_diff", "condition_number", "converged",
                                              "tolerance", "f_number", "mv", "by_sensor", "per_wavelength")}
                        for p, c in convergence.items()},
        "sweep": sweep, "loop_rate": head["loop_rate"], "loop_rate_optimal_f": head["loop_rate_optimal_f"],
        "images_mv3": images, "paper": PAPER,
        "comparison": head["comparison"],
        "timing_s": {"lantern_setup": t_lantern, "convergence": t_convergence, "total": time.monotonic() - t_start},
        "outputs": ["trade_pl.json", "trade_pl_sigma_n.png", "trade_pl_images.png"],
    }
    write_text_atomic(out / "trade_pl.json", json.dumps(result, indent=2))
    _log(f"trade pl: wrote {out / 'trade_pl.json'} and PNGs in {result['timing_s']['total']:.0f} s")
    return result
