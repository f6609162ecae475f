"""The paper's LGS WFS trade study (``wavedriver trade lgs-wfs``): :func:`run_study` of a :class:`LgsTradeConfig`.

Parts (paper section "Laser Guide Star Wavefront Sensor Simulations" and its methods appendix):
1. sigma_n vs mV for ZWFS, PCWFS and MZWFS on EAC1 and ZWFS on EAC3 (segment modes), with the
   sigma_10 line, the ideal-sensor (Cramer-Rao) floor and a log-log fit per curve. The noiseless
   frame images of each configuration are computed once; Poisson noise is drawn per magnitude.
2. Low-order check: achromatic ZWFS, circular pupil, 15 px/pupil, mV = 3, first 15 Zernikes.
3. PCWFS chop-amplitude scan: straight and hexagonal ridgelines, mV = -5, 100 pm rms segment
   errors, ``--seeds`` random error seeds per amplitude; metric = rms over modes and seeds of the
   (noisy - noiseless) single-frame reconstruction.
4. Phases and ZWFS differential images (noisy image minus the static reference) at mV = 3 for
   EAC1 and EAC3 with 100 pm rms per segment mode.

Every configuration reports the conventions of :mod:`wavedriver_wfs.studies.noise` (full-pupil and
segment-normalised modes, mode average and quadrature total, the Cramer-Rao floor and the ratio to it).
With ``photometry="paper-1d"`` part 1 and part 2 are computed under both photometries from the same
noiseless images: ``curves`` holds the physics (first-principles) and the paper-calibration (paper-1d)
curve, each with its sigma_10 crossings; the top-level keys are the selected photometry's.

The command line is :mod:`wavedriver_wfs.cli.trade_lgs`.
"""
from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from wavedriver_sim.atomic_file import save_figure_atomic, write_text_atomic
from wavedriver_sim.batch.engine import serial_map
from wavedriver_sim.errors import require
from wavedriver_sim.physics.conventions import SIGMA_10_M, SIGMA_10_PM
from wavedriver_wfs.sensors.base import OpticalSensor
from wavedriver_wfs.sensors.pupils import DEFAULT_PIXELS_PER_PUPIL
from wavedriver_wfs.sensors.registry import make_sensor
from wavedriver_wfs.studies.noise import (
    PHOTOMETRIES,
    PM,
    StudyConfig,
    conventions,
    fit_mv,
    mv_at,
    noise_point,
    pupil_photons,
    simulate_noiseless,
)
from wavedriver_wfs.studies.progress import ProgressBar

PAPER_ONE_MODE_SIGMA = 129e-12  # m, methods figure
CONFIGS = (("zwfs", "eac1"), ("pcwfs", "eac1"), ("mzwfs", "eac1"), ("zwfs", "eac3"))
DEFAULT_AMPLITUDES = (2.0, 4.0, 6.0, 8.0, 10.0, 12.0, 14.0, 16.0, 20.0, 24.0)


@dataclass(frozen=True)
class LgsTradeConfig:
    """What the LGS WFS trade study runs: time series, magnitudes (V), chop scan, seeds."""

    frames: int = 6000                 # 0.1 s frames per time series
    pixels_per_pupil: int = DEFAULT_PIXELS_PER_PUPIL  # pupil sampling of the EAC cases
    mv_min: float = -8.0               # brightest V magnitude
    mv_max: float = 6.0                # faintest V magnitude
    mv_step: float = 1.0
    seeds: int = 30                    # error seeds per chop amplitude
    chop_amplitudes: tuple[float, ...] = DEFAULT_AMPLITUDES  # PCWFS chop amplitudes to scan, rad PV
    path: str = "optical"              # sensor path: optical or linear
    seed: int = 0                      # master seed
    photometry: str = "first-principles"  # first-principles, or paper-1d (then both curves are reported)

    def __post_init__(self):
        require(self.photometry in PHOTOMETRIES,
                f"photometry must be one of {', '.join(PHOTOMETRIES)}; got {self.photometry!r}")
        require(self.mv_step > 0 and self.mv_max > self.mv_min, "need mv-max > mv-min and mv-step > 0")
        require(1 <= self.seeds <= 1000, f"seeds must be in [1, 1000], got {self.seeds}")
        require(len(self.chop_amplitudes) >= 1, "chop-amplitudes needs at least one value")

    @property
    def mvs(self) -> np.ndarray:
        """The swept V magnitudes, mv_min to mv_max inclusive."""
        return np.arange(self.mv_min, self.mv_max + 1e-9, self.mv_step)

    @property
    def photometries(self) -> tuple[str, ...]:
        """The photometries computed: the selected one, and first principles beside paper-1d."""
        return ("first-principles", "paper-1d") if self.photometry == "paper-1d" else (self.photometry,)

    def study(self) -> StudyConfig:
        """The time-series config of every point (frames, seed, path, photometry)."""
        return StudyConfig(frames=self.frames, seed=self.seed, path=self.path, photometry=self.photometry)


def magnitude_sweep(config: LgsTradeConfig, map_points: Callable = serial_map) -> dict:
    """Part 1: sigma_n vs mV for each configuration (one independent point per configuration)."""
    return dict(zip((f"{wfs}/{pupil}" for wfs, pupil in CONFIGS),
                    map_points(partial(magnitude_case, config), CONFIGS)))


def magnitude_case(config: LgsTradeConfig, case: tuple[str, str]) -> dict:
    """Part 1 for one (wfs, pupil): noiseless images once, Poisson noise per magnitude."""
    wfs, pupil = case
    mvs = config.mvs
    study = config.study()
    pix = config.pixels_per_pupil
    sensor = make_sensor(wfs, pupil, "segments", pixels_per_pupil=pix)
    t0 = time.monotonic()
    run = simulate_noiseless(sensor, study, progress=ProgressBar(f"{wfs}/{pupil} images"))
    t_images = time.monotonic() - t0
    curves = {}
    for k, photometry in enumerate(config.photometries):
        bar = ProgressBar(f"{wfs}/{pupil} noise {photometry}")
        points = []
        i_psd = int(np.argmin(np.abs(mvs + 3.0)))  # PSD panel at mV closest to -3
        for i, mv in enumerate(mvs):
            # the selected photometry keeps the stream a first-principles-only run had
            stream = [config.seed, 1, i] if photometry == config.photometry else [config.seed, 1, i, 1 + k]
            pt = noise_point(sensor, run, pupil_photons(sensor, mv, study, photometry), np.random.default_rng(stream))
            points.append({"mv": float(mv), **pt.summary()})
            if i == i_psd:
                psd = {"f": pt.f[1:].tolist(), "noise_psd_pm2_hz": (pt.noise_psd[1:] * PM**2).tolist(),
                       "signal_psd_pm2_hz": (pt.signal_psd[1:] * PM**2).tolist(), "mv": float(mv)}
            bar(i + 1, len(mvs))
        curves[photometry] = {"photometry": photometry, **magnitude_curve(mvs, points), "psd": psd}
    factors = run.segment_factors
    return {
        "wfs": wfs, "pupil": pupil, "n_modes": sensor.n_modes, "pixels_per_pupil": pix,
        "n_pixels": int(sensor.reference_image.size), **curves[config.photometry],
        "segment_normalisation_factor_rms": None if factors is None else float(np.sqrt(np.mean(factors**2))),
        **({"curves": curves} if len(curves) > 1 else {}),
        "images_wall_time_s": t_images, "subframes_per_s": config.frames * 10 / t_images,
    }


def magnitude_curve(mvs: np.ndarray, points: list[dict]) -> dict:
    """Log-log fits of one sigma_n vs mV curve and its crossings (V mag) of sigma_10 and the paper's 129 pm.

    mv_at_sigma10: per mode, full-pupil modes; _total: quadrature total; _segment_normalised: modes
    normalised per segment (segment modes only); ideal_mv_at_sigma10: where the Cramer-Rao floor does.
    """
    def fit_of(key: str) -> tuple[float, float]:
        return fit_mv(mvs, np.array([p[key] for p in points]) / PM)

    fit = fit_of("sigma_n_pm")
    out: dict[str, Any] = {"points": points, "fit_log10_sigma_n_m": {"intercept": fit[0], "slope_per_mag": fit[1]},
           "mv_at_sigma10": mv_at(fit, SIGMA_10_M),
           "mv_at_sigma10_total": mv_at(fit_of("sigma_n_total_pm"), SIGMA_10_M),
           "mv_at_129pm": mv_at(fit, PAPER_ONE_MODE_SIGMA),
           "ideal_mv_at_sigma10": mv_at(fit_of("ideal_limit_pm"), SIGMA_10_M),
           "ratio_to_ideal_median": float(np.median([p["ratio_to_ideal"] for p in points]))}
    if "sigma_n_segment_normalised_pm" in points[0]:
        out["mv_at_sigma10_segment_normalised"] = mv_at(fit_of("sigma_n_segment_normalised_pm"), SIGMA_10_M)
    return out


def low_order_check(config: LgsTradeConfig) -> dict:
    """Part 2: achromatic ZWFS, circular pupil, 15 px/pupil, mV = 3, first 15 Zernikes (Noll 2-16)."""
    sensor = make_sensor("zwfs", "circular", "zernike:15", pixels_per_pupil=15)
    study = config.study()
    run = simulate_noiseless(sensor, study)
    by_photometry = {}
    for k, photometry in enumerate(config.photometries):
        stream = [config.seed, 2] if photometry == config.photometry else [config.seed, 2, 1 + k]
        pt = noise_point(sensor, run, pupil_photons(sensor, 3.0, study, photometry), np.random.default_rng(stream))
        by_photometry[photometry] = {"photometry": photometry, **pt.summary(),
                                     "per_mode_pm": (pt.per_mode * PM).tolist()}
    return {"wfs": "zwfs", "pupil": "circular", "modes": "zernike:15", "pixels_per_pupil": 15, "mv": 3.0,
            **by_photometry[config.photometry], "mode_names": sensor.mode_names, "paper_sigma_n_pm": 25.0,
            **({"by_photometry": by_photometry} if len(by_photometry) > 1 else {})}


def chop_scan(config: LgsTradeConfig, map_points: Callable = serial_map) -> dict:
    """Part 3: PCWFS single-frame noise vs chop amplitude for both ridgelines at mV = -5."""
    out = {}
    for ridge in ("straight", "hexagonal"):
        rows = map_points(partial(chop_row, config, ridge), list(enumerate(config.chop_amplitudes)))
        best = min(rows, key=lambda r: r["noise_rms_pm"])
        out[ridge] = {"rows": rows, "optimal_chop_amplitude_rad_pv": best["chop_amplitude_rad_pv"]}
    return out


def chop_row(config: LgsTradeConfig, ridge: str, point: tuple[int, float]) -> dict:
    """Part 3 for one ridgeline and chop amplitude (``point``: its index in the scan, amplitude in rad PV)."""
    k, amp = point
    sensor = make_sensor("pcwfs", "eac1", "segments", pixels_per_pupil=config.pixels_per_pupil,
                         chop_amplitude=amp, ridgeline=ridge)
    rng = np.random.default_rng([config.seed, 3, k])
    coeffs = rng.normal(0.0, 100e-12, (config.seeds, sensor.n_modes))
    photons = pupil_photons(sensor, -5.0, config.study())
    expected = sensor.images(coeffs) * photons
    rec = sensor.reconstructor
    diff = rec.reconstruct(rng.poisson(expected), photons) - rec.reconstruct(expected, photons)
    return {"chop_amplitude_rad_pv": amp, "noise_rms_pm": float(np.sqrt(np.mean(diff**2))) * PM,
            "noise_rms_total_pm": float(np.sqrt(np.mean(np.sum(diff**2, axis=1)))) * PM}


def phase_and_images(config: LgsTradeConfig):
    """Part 4 data: phase maps (m) and ZWFS differential images (counts) at mV = 3."""
    panels = []
    for pupil, pix in (("eac1", config.pixels_per_pupil), ("eac3", config.pixels_per_pupil)):
        sensor = make_sensor("zwfs", pupil, "segments", pixels_per_pupil=pix)
        if not isinstance(sensor, OpticalSensor):  # segment modes are never simulated on a binned detector
            raise TypeError(f"expected an OpticalSensor with a pupil and static OPD, got {type(sensor).__name__}")
        rng = np.random.default_rng([config.seed, 4])
        coeffs = rng.normal(0.0, 100e-12, (1, sensor.n_modes))
        opd = sensor.static_opd + coeffs[0] @ sensor.basis.modes
        photons = pupil_photons(sensor, 3.0, config.study())
        expected = sensor.images(coeffs)[0] * photons
        diff = rng.poisson(expected) - sensor.reference_image * photons
        shape = sensor.pupil.grid.shape
        panels.append((pupil, np.where(sensor.pupil.inside, opd, np.nan).reshape(shape), diff.reshape(shape)))
    return panels


def _sigma_axes(ax, curves: dict, photometry: str) -> None:
    """sigma_n vs mV of each configuration with its fit, the Cramer-Rao floor of each pupil, sigma_10."""
    floors: dict[str, tuple[np.ndarray, list[dict]]] = {}
    for key, res in curves.items():
        mv = np.array([p["mv"] for p in res["points"]])
        sig = np.array([p["sigma_n_pm"] for p in res["points"]])
        line, = ax.semilogy(mv, sig, "o", label=f"{key} (fit: 10 pm at mV={res['mv_at_sigma10']:.1f})")
        a, b = res["fit_log10_sigma_n_m"]["intercept"], res["fit_log10_sigma_n_m"]["slope_per_mag"]
        ax.semilogy(mv, 10 ** (a + b * mv) * PM, "-", color=line.get_color(), lw=1)
        floors.setdefault(key.split("/")[1], (mv, res["points"]))
    for (pupil, (mv, points)), style in zip(floors.items(), ("k--", "k-.")):
        ax.semilogy(mv, [p["ideal_limit_pm"] for p in points], style, label=f"ideal sensor (Cramer-Rao), {pupil}")
    mv, points = next(iter(floors.values()))
    ax.semilogy(mv, [p["guyon_beta1_pm"] for p in points], "k:", label="Guyon beta=1 (1/N rad^2)")
    ax.axhline(SIGMA_10_PM, color="r", lw=1, label=f"sigma_10 = {SIGMA_10_PM:g} pm")
    ax.set_xlabel(f"guide star V magnitude ({photometry} photometry)")
    ax.set_ylabel("sigma_n per mode, full-pupil modes (pm rms, 1/600 Hz - 5 Hz)")
    ax.set_title(f"LGS WFS photon-noise limit, segment modes, {photometry}")
    ax.legend(fontsize=7)
    ax.grid(True, which="both", alpha=0.3)


def _plots(out_dir: Path, sweep: dict, scan: dict, panels) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    files = []
    fig, (ax, axp) = plt.subplots(1, 2, figsize=(13, 5))
    _sigma_axes(ax, sweep, next(iter(sweep.values()))["photometry"])
    for key, res in sweep.items():
        psd = res["psd"]
        axp.loglog(psd["f"], psd["noise_psd_pm2_hz"], lw=0.8, label=f"{key} noise")
    first = next(iter(sweep.values()))
    psd = first["psd"]
    axp.loglog(psd["f"], psd["signal_psd_pm2_hz"], "k", lw=0.8, label=f"{next(iter(sweep))} signal")
    axp.set_xlabel("frequency (Hz)")
    axp.set_ylabel("mode-averaged PSD (pm^2/Hz)")
    axp.set_title(f"PSDs at mV = {psd['mv']:g}")
    axp.legend(fontsize=7)
    fig.tight_layout()
    save_figure_atomic(fig, out_dir / "sigma_n_vs_mv.png", dpi=120)
    files.append("sigma_n_vs_mv.png")
    plt.close(fig)

    if "curves" in first:
        fig, axes = plt.subplots(1, 2, figsize=(13, 5), sharey=True)
        for ax, photometry in zip(axes, first["curves"]):
            _sigma_axes(ax, {k: v["curves"][photometry] for k, v in sweep.items()}, photometry)
        fig.tight_layout()
        save_figure_atomic(fig, out_dir / "sigma_n_vs_mv_by_photometry.png", dpi=120)
        files.append("sigma_n_vs_mv_by_photometry.png")
        plt.close(fig)

    fig, ax = plt.subplots(figsize=(6, 4))
    for ridge, res in scan.items():
        amps = [r["chop_amplitude_rad_pv"] for r in res["rows"]]
        ax.plot(amps, [r["noise_rms_pm"] for r in res["rows"]], "o-",
                label=f"{ridge} ridgeline (best {res['optimal_chop_amplitude_rad_pv']:g} rad)")
    ax.set_xlabel("chop amplitude (rad PV)")
    ax.set_ylabel("single-frame noise per mode (pm rms)")
    ax.set_title("PCWFS chop amplitude, EAC1-like, mV = -5")
    ax.legend()
    fig.tight_layout()
    save_figure_atomic(fig, out_dir / "pcwfs_chop_scan.png", dpi=120)
    files.append("pcwfs_chop_scan.png")
    plt.close(fig)

    fig, axes = plt.subplots(2, 2, figsize=(9, 8))
    for row, (pupil, opd, diff) in zip(axes, panels):
        im = row[0].imshow(opd * 1e9, origin="lower", cmap="RdBu_r")
        row[0].set_title(f"{pupil}-like phase (nm OPD)")
        fig.colorbar(im, ax=row[0])
        lim = np.nanmax(np.abs(diff))
        im = row[1].imshow(diff, origin="lower", cmap="RdBu_r", vmin=-lim, vmax=lim)
        row[1].set_title(f"{pupil}-like ZWFS image - reference, mV = 3 (photons)")
        fig.colorbar(im, ax=row[1])
    fig.tight_layout()
    save_figure_atomic(fig, out_dir / "phases_and_images.png", dpi=120)
    files.append("phases_and_images.png")
    plt.close(fig)
    return files


def run_study(config: LgsTradeConfig, out_dir: Path, map_points: Callable = serial_map) -> dict:
    """All four parts; writes out_dir/trade_lgs_wfs.json and the PNGs, returns that summary.

    ``map_points(fn, items) -> list`` runs the independent points of parts 1 and 3 (in this
    process by default; ``wavedriver_sim.batch.engine.ordered_map`` runs them on a dask cluster).
    Every point seeds its own random stream, so the results do not depend on the engine.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()
    sweep = magnitude_sweep(config, map_points)
    low = low_order_check(config)
    scan = chop_scan(config, map_points)
    panels = phase_and_images(config)
    files = _plots(out_dir, sweep, scan, panels)
    block = conventions(config.study(), photometries=config.photometries, segment_modes=True)
    if len(config.photometries) > 1:
        block["curves"] = ("magnitude_sweep.*.curves and low_order_check.by_photometry hold every photometry's "
                           "figures from the same noiseless images; the top-level keys are the selected one's")
    summary = {
        "frames": config.frames, "subframes": 10, "path": config.path, "seed": config.seed,
        "photometry": config.photometry, "conventions": block,
        "sigma_10_pm": SIGMA_10_PM, "magnitude_sweep": sweep, "low_order_check": low, "chop_scan": scan,
        "pngs": files, "wall_time_s": time.monotonic() - t0,
    }
    write_text_atomic(out_dir / "trade_lgs_wfs.json", json.dumps(summary, indent=1))
    return summary
