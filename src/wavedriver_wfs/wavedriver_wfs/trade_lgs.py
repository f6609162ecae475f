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

The command line is :mod:`wavedriver_wfs.trade_lgs_cli`.
"""
from __future__ import annotations

import json
import os
import time
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from pathlib import Path

import numpy as np

from wavedriver_sim.conventions import SIGMA_10_M, SIGMA_10_PM
from wavedriver_sim.engine import serial_map
from wavedriver_sim.errors import require
from wavedriver_wfs.noise_cli import ProgressBar
from wavedriver_wfs.noise_study import PM, StudyConfig, fit_mv, mv_at, noise_point, pupil_photons, simulate_noiseless
from wavedriver_wfs.pupils import DEFAULT_PIXELS_PER_PUPIL
from wavedriver_wfs.sensor import make_sensor
from wavedriver_wfs.sensor_base import OpticalSensor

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

    def __post_init__(self):
        require(self.mv_step > 0 and self.mv_max > self.mv_min, "need mv-max > mv-min and mv-step > 0")
        require(1 <= self.seeds <= 1000, f"seeds must be in [1, 1000], got {self.seeds}")
        require(len(self.chop_amplitudes) >= 1, "chop-amplitudes needs at least one value")

    @property
    def mvs(self) -> np.ndarray:
        """The swept V magnitudes, mv_min to mv_max inclusive."""
        return np.arange(self.mv_min, self.mv_max + 1e-9, self.mv_step)


def magnitude_sweep(config: LgsTradeConfig, map_points: Callable = serial_map) -> dict:
    """Part 1: sigma_n vs mV for each configuration (one independent point per configuration)."""
    return dict(zip((f"{wfs}/{pupil}" for wfs, pupil in CONFIGS),
                    map_points(partial(magnitude_case, config), CONFIGS)))


def magnitude_case(config: LgsTradeConfig, case: tuple[str, str]) -> dict:
    """Part 1 for one (wfs, pupil): noiseless images once, Poisson noise per magnitude."""
    wfs, pupil = case
    mvs = config.mvs
    study = StudyConfig(frames=config.frames, seed=config.seed, path=config.path)
    pix = config.pixels_per_pupil
    sensor = make_sensor(wfs, pupil, "segments", pixels_per_pupil=pix)
    t0 = time.monotonic()
    run = simulate_noiseless(sensor, study, progress=ProgressBar(f"{wfs}/{pupil} images"))
    t_images = time.monotonic() - t0
    bar = ProgressBar(f"{wfs}/{pupil} noise ")
    points = []
    i_psd = int(np.argmin(np.abs(mvs + 3.0)))  # PSD panel at mV closest to -3
    for i, mv in enumerate(mvs):
        pt = noise_point(sensor, run, pupil_photons(sensor, mv, study),
                         np.random.default_rng([config.seed, 1, i]))
        points.append({"mv": float(mv), **pt.summary()})
        if i == i_psd:
            psd = {"f": pt.f[1:].tolist(), "noise_psd_pm2_hz": (pt.noise_psd[1:] * PM**2).tolist(),
                   "signal_psd_pm2_hz": (pt.signal_psd[1:] * PM**2).tolist(), "mv": float(mv)}
        bar(i + 1, len(mvs))
    sig = np.array([p["sigma_n_pm"] for p in points]) * 1e-12
    tot = np.array([p["sigma_n_total_pm"] for p in points]) * 1e-12
    fit, fit_tot = fit_mv(mvs, sig), fit_mv(mvs, tot)
    return {
        "wfs": wfs, "pupil": pupil, "n_modes": sensor.n_modes, "pixels_per_pupil": pix,
        "n_pixels": int(sensor.reference_image.size), "points": points,
        "fit_log10_sigma_n_m": {"intercept": fit[0], "slope_per_mag": fit[1]},
        "mv_at_sigma10": mv_at(fit, SIGMA_10_M), "mv_at_sigma10_total": mv_at(fit_tot, SIGMA_10_M),
        "mv_at_129pm": mv_at(fit, PAPER_ONE_MODE_SIGMA),
        "images_wall_time_s": t_images, "subframes_per_s": config.frames * 10 / t_images, "psd": psd,
    }


def low_order_check(config: LgsTradeConfig) -> dict:
    """Part 2: achromatic ZWFS, circular pupil, 15 px/pupil, mV = 3, first 15 Zernikes (Noll 2-16)."""
    sensor = make_sensor("zwfs", "circular", "zernike:15", pixels_per_pupil=15)
    study = StudyConfig(frames=config.frames, seed=config.seed, path=config.path)
    run = simulate_noiseless(sensor, study)
    pt = noise_point(sensor, run, pupil_photons(sensor, 3.0, study), np.random.default_rng([config.seed, 2]))
    return {"wfs": "zwfs", "pupil": "circular", "modes": "zernike:15", "pixels_per_pupil": 15, "mv": 3.0,
            **pt.summary(), "paper_sigma_n_pm": 25.0}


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
    photons = pupil_photons(sensor, -5.0)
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
        photons = pupil_photons(sensor, 3.0)
        expected = sensor.images(coeffs)[0] * photons
        diff = rng.poisson(expected) - sensor.reference_image * photons
        shape = sensor.pupil.grid.shape
        panels.append((pupil, np.where(sensor.pupil.inside, opd, np.nan).reshape(shape), diff.reshape(shape)))
    return panels


def _plots(out_dir: Path, sweep: dict, scan: dict, panels) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    files = []
    fig, (ax, axp) = plt.subplots(1, 2, figsize=(13, 5))
    for key, res in sweep.items():
        mv = np.array([p["mv"] for p in res["points"]])
        sig = np.array([p["sigma_n_pm"] for p in res["points"]])
        line, = ax.semilogy(mv, sig, "o", label=f"{key} (fit: 10 pm at mV={res['mv_at_sigma10']:.1f})")
        a, b = res["fit_log10_sigma_n_m"]["intercept"], res["fit_log10_sigma_n_m"]["slope_per_mag"]
        ax.semilogy(mv, 10 ** (a + b * mv) * PM, "-", color=line.get_color(), lw=1)
        psd = res["psd"]
        axp.loglog(psd["f"], psd["noise_psd_pm2_hz"], color=line.get_color(), lw=0.8, label=f"{key} noise")
    first = next(iter(sweep.values()))
    mv = np.array([p["mv"] for p in first["points"]])
    ax.semilogy(mv, [p["ideal_limit_pm"] for p in first["points"]], "k--", label="ideal sensor (Cramer-Rao)")
    ax.semilogy(mv, [p["guyon_beta1_pm"] for p in first["points"]], "k:", label="Guyon beta=1 (1/N rad^2)")
    ax.axhline(SIGMA_10_PM, color="r", lw=1, label=f"sigma_10 = {SIGMA_10_PM:g} pm")
    ax.set_xlabel("guide star V magnitude")
    ax.set_ylabel("sigma_n per segment mode (pm rms, 1/600 Hz - 5 Hz)")
    ax.set_title("LGS WFS photon-noise limit, segment modes")
    ax.legend(fontsize=7)
    ax.grid(True, which="both", alpha=0.3)
    psd = first["psd"]
    axp.loglog(psd["f"], psd["signal_psd_pm2_hz"], "k", lw=0.8, label=f"{next(iter(sweep))} signal")
    axp.set_xlabel("frequency (Hz)")
    axp.set_ylabel("mode-averaged PSD (pm^2/Hz)")
    axp.set_title(f"PSDs at mV = {psd['mv']:g}")
    axp.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out_dir / "sigma_n_vs_mv.png", dpi=120)
    files.append("sigma_n_vs_mv.png")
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
    fig.savefig(out_dir / "pcwfs_chop_scan.png", dpi=120)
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
    fig.savefig(out_dir / "phases_and_images.png", dpi=120)
    files.append("phases_and_images.png")
    plt.close(fig)
    return files


def run_study(config: LgsTradeConfig, out_dir: Path, map_points: Callable = serial_map) -> dict:
    """All four parts; writes out_dir/trade_lgs_wfs.json and the PNGs, returns that summary.

    ``map_points(fn, items) -> list`` runs the independent points of parts 1 and 3 (in this
    process by default; ``wavedriver_sim.engine.ordered_map`` runs them on a dask cluster).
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
    summary = {
        "frames": config.frames, "subframes": 10, "path": config.path, "seed": config.seed,
        "sigma_10_pm": SIGMA_10_PM, "magnitude_sweep": sweep, "low_order_check": low, "chop_scan": scan,
        "pngs": files, "wall_time_s": time.monotonic() - t0,
    }
    tmp = out_dir / "trade_lgs_wfs.json.tmp"
    tmp.write_text(json.dumps(summary, indent=1))
    os.replace(tmp, out_dir / "trade_lgs_wfs.json")
    return summary
