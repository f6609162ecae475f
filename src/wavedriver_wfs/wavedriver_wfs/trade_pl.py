"""Photonic lantern vs achromatic ZWFS on tip/tilt/focus (``wavedriver trade pl``): :func:`run_study` of a
:class:`PlTradeConfig`.

Paper section "Photonic Lantern as a Natural Guide Star ... Wavefront Sensor" and appendix "Low Order NGS WFS
simulations".  Parts:
1. Lantern checks: port single-mode table (V vs 2.405), MM-end guided-mode count per wavelength, flat-wavefront
   port throughput vs injection f-number, noiseless crosstalk and non-linearity RMSE over the open-loop series.
2. sigma_n vs V magnitude for the achromatic PL, the dispersed PL and the achromatic ZWFS at 3 px/pupil (ttf), each
   with the magnitude where it crosses sigma_10 = 10 pm (log-linear fit of the points).  The PL curves are computed
   at the paper's f/5.656 (``--f-number``) and again at the f-number of lowest linearised sigma_n in the f-number
   scan with all three modes sensed, labelled ``pl-...@fN``.
3. Noisy images at mV = 3 (ZWFS detector, PL ports) and the tip/tilt/focus PSDs.
4. Loop-rate argument for a faint star (default mV = 9, achromatic PL): sigma_n to 5 Hz, the frequency where the
   integrated noise PSD reaches sigma_10 (a Nyquist limit), the frame rate (2x) and 0 dB bandwidth (frame rate/10).

The ZWFS "3 pixels/pupil" is read as a detector with 3 pixels across the pupil image: the ZWFS optics are
propagated on a finely sampled pupil (``--zwfs-sim-pixels``, default 48) and the detector sums 16 x 16 fine pixels
per coarse pixel (pixel edges on the pupil edge; the grid margin, where the dot scatters light, forms a thin outer
ring of pixels).  The ZWFS runs at the PL's central wavelength (545 nm) by default.

The command line is :mod:`wavedriver_wfs.trade_pl_cli`.
"""
from __future__ import annotations

import dataclasses
import json
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
import scipy.fft

from wavedriver_sim.conventions import BAND_MIN_HZ, SIGMA_10_M, SIGMA_10_PM
from wavedriver_sim.engine import serial_map
from wavedriver_sim.errors import require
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
from wavedriver_wfs.lantern.transfer import COARSE_NUMERICS, BPMNumerics, default_cache_dir
from wavedriver_wfs.noise_cli import ProgressBar
from wavedriver_wfs.noise_study import (
    PM,
    NoiselessRun,
    StudyConfig,
    fit_mv,
    mv_at,
    noise_point,
    pupil_photons,
    simulate_noiseless,
)
from wavedriver_wfs.sensor import make_sensor
from wavedriver_wfs.sensor_base import DEFAULT_SVD_CUTOFF, BinnedDetectorSensor, WavefrontSensor

PAPER = {"dispersed_mv_at_sigma10": 3.6, "zwfs_mv_at_sigma10": 1.3, "pl_sigma_n_mv3_pm": 8.0,
         "zwfs_sigma_n_mv3_pm": 22.0, "achromatic_sigma_n_mv9_pm": 108.0, "nonlinearity_rmse_pm": 0.032,
         "loop_f10_hz": 0.04, "loop_frame_rate_hz": 0.08, "loop_bandwidth_hz": 0.008, "f_number": 5.656}
DEFAULT_F_NUMBERS = (3.0, 4.0, 4.5, 5.0, 5.5, 5.656, 6.0, 6.5, 7.0, 7.5, 8.0, 8.5, 9.0, 9.5, 10.0, 11.0, 12.0, 13.0,
                     14.0, 16.0, 18.0, 20.0, 24.0)


@dataclass(frozen=True)
class PlTradeConfig:
    """What the lantern trade study runs: time series, magnitudes (V), injection f-numbers, ZWFS, BPM."""

    frames: int = 6000                 # 0.1 s frames per time series
    mv_min: float = -2.0               # brightest V magnitude
    mv_max: float = 10.0               # faintest V magnitude
    mv_step: float = 1.0
    image_mv: float = 3.0              # magnitude of the noisy-image figure
    loop_mv: float = 9.0               # star of the loop-rate argument
    f_number: float = PAPER["f_number"]  # injection f-number of the main PL curves
    f_numbers: tuple[float, ...] = DEFAULT_F_NUMBERS  # f-numbers scanned for throughput and sigma_n
    zwfs_pixels_per_pupil: int = 3     # ZWFS detector px across the pupil
    zwfs_sim_pixels: int = 48          # ZWFS simulation px across the pupil, a multiple of the detector's
    zwfs_wavelength_nm: float = 545.0
    path: str = "optical"              # sensor path: optical or linear
    seed: int = 0                      # master seed
    cache_dir: Path | None = None      # transfer-matrix cache; None: default_cache_dir()
    numerics: BPMNumerics = field(default_factory=BPMNumerics)

    def __post_init__(self):
        require(self.mv_step > 0 and self.mv_max > self.mv_min, "need mv-max > mv-min and mv-step > 0")
        require(len(self.f_numbers) >= 2 and all(f > 0 for f in self.f_numbers),
                "f-numbers must be >= 2 values, all > 0")
        require(self.zwfs_pixels_per_pupil >= 1,
                f"zwfs-pixels-per-pupil must be >= 1, got {self.zwfs_pixels_per_pupil}")

    @property
    def mvs(self) -> np.ndarray:
        """The swept V magnitudes, mv_min to mv_max inclusive."""
        return np.arange(self.mv_min, self.mv_max + 1e-9, self.mv_step)


def bpm_numerics(coarse: bool = False, pixel_um: float | None = None, step_um: float | None = None) -> BPMNumerics:
    """BPM numerics: the default, the coarse quick look, or the default with another pixel (window kept) or step."""
    numerics = COARSE_NUMERICS if coarse else BPMNumerics()
    if pixel_um is None and step_um is None:
        return numerics
    require(not coarse, "--coarse cannot be combined with --bpm-pixel-um / --bpm-step-um")
    pixel = numerics.pixel if pixel_um is None else pixel_um * 1e-6
    require(0.1e-6 <= pixel <= 1.5e-6, f"bpm-pixel-um must be in [0.1, 1.5], got {pixel * 1e6}")
    window = numerics.grid_size * numerics.pixel
    n = scipy.fft.next_fast_len(int(np.ceil(window / pixel - 1e-6)))  # FFT-friendly, window kept
    return dataclasses.replace(numerics, pixel=pixel, grid_size=n + n % 2,
                               step=numerics.step if step_um is None else step_um * 1e-6)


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


def sensitivity_scan(frames: int, numerics, cache, f_numbers, mv: float = 3.0,
                     map_points: Callable = serial_map) -> dict:
    """Linearised photon-noise sigma_n (tip/tilt/focus mean PSD, to Nyquist) at ``mv`` vs injection f-number."""
    out: dict[str, Any] = {"mv": mv, "f_numbers": list(f_numbers)}
    names = ("pl-achromatic", "pl-dispersed")
    rows = map_points(partial(sensitivity_point, frames, numerics, cache, mv),
                      [(name, f) for name in names for f in f_numbers])
    for k, name in enumerate(names):
        out[name] = rows[k * len(f_numbers):(k + 1) * len(f_numbers)]
        best = int(np.nanargmin([np.nan if r["sigma_n_pm"] is None else r["sigma_n_pm"] for r in out[name]]))
        out[f"{name}_most_sensitive_f_number"] = float(f_numbers[best])
    return out


def sensitivity_point(frames: int, numerics, cache, mv: float, point: tuple[str, float]) -> dict:
    """One lantern (name, injection f-number) of :func:`sensitivity_scan`."""
    name, f = point
    config = StudyConfig(frames=frames)
    band = 2.0 * config.frame_time * (0.5 / config.frame_time - config.f_min)
    s = make_lantern(name, numerics=numerics, cache_dir=cache, f_number=f)
    per_mode = s.photon_noise_per_frame(pupil_photons(s, mv, config)) * np.sqrt(band)
    kept = s.reconstructor.linear.n_kept
    # a mode dropped by the SVD cutoff is not sensed at all: no valid sigma_n then
    sigma = float(np.sqrt(np.mean(per_mode**2)) * PM) if kept == s.n_modes else None
    return {"throughput": s.throughput, "per_mode_pm": (per_mode * PM).tolist(), "modes_sensed": kept,
            "sigma_n_pm": sigma}


def lantern_checks(geometry: LanternGeometry, sensors: dict, f_numbers: list[float]) -> dict:
    """Part 1: single-mode table, MM-end mode counts, f-number scan, crosstalk."""
    disp = sensors["pl-dispersed"]  # its transfer matrices cover all five wavelengths
    modes = {f"{tm.wavelength * 1e9:.2f}": {"guided_modes": len(tm.modes), "lp_families": count_lp_families(tm.modes),
                                          "V_multimode_end": geometry.multimode_v_number(tm.wavelength),
                                          "port_power_reaching_guided_modes": np.sum(abs(tm.matrix) ** 2, 1).tolist()}
             for tm in disp.transfer}
    scan = f_number_scan(disp.transfer, disp.pupil.grid, disp._inside, f_numbers)
    mean = scan.mean(axis=1)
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
                          "max_throughput_f_number_central": float(f_numbers[int(np.argmax(scan[:, 2]))]),
                          "throughput_at_f_number": {n: s.throughput for n, s in sensors.items()}},
        "crosstalk": crosstalk,
    }


def magnitude_sweep(config: PlTradeConfig, sensors: dict, map_points: Callable = serial_map) -> tuple[dict, dict]:
    """Part 2 (and the runs reused by parts 3-4): sigma_n vs mV for every sensor (one point per sensor)."""
    results = map_points(partial(magnitude_point, config), list(sensors.items()))
    out = {name: summary for name, (summary, _) in zip(sensors, results)}
    runs = {name: run for name, (_, run) in zip(sensors, results)}
    for name, res in out.items():
        _log(f"{name:13s} sigma_10 crossed at mV = {res['mv_at_sigma10']:.2f} "
             f"(quadrature sum: {res['mv_at_sigma10_total']:.2f}); non-linearity RMSE "
             f"{res['nonlinearity_rmse_pm']:.3g} pm")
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
        pt = noise_point(sensor, run, pupil_photons(sensor, mv, study), np.random.default_rng([seed, 1, i]))
        points.append({"mv": float(mv), **pt.summary(), "per_mode_pm": (pt.per_mode * PM).tolist()})
    sig = np.array([p["sigma_n_pm"] for p in points]) / PM
    tot = np.array([p["sigma_n_total_pm"] for p in points]) / PM
    fit, fit_tot = fit_mv(mvs, sig), fit_mv(mvs, tot)
    return {"n_pixels": int(sensor.reference_image.size), "throughput": float(sensor.reference_image.sum()),
            "points": points, "fit_log10_sigma_n_m": {"intercept": fit[0], "slope_per_mag": fit[1]},
            "mv_at_sigma10": mv_at(fit, SIGMA_10_M), "mv_at_sigma10_total": mv_at(fit_tot, SIGMA_10_M),
            "sigma_n_at_mv3_pm": 10 ** (fit[0] + fit[1] * 3.0) * PM,
            "nonlinearity_rmse_pm": points[0]["linearity_error_pm"],
            "wall_time_s": time.monotonic() - t0}, run


def loop_rate(mv: float, seed: int, sensor, run) -> dict:
    """Part 4: the paper's loop-rate argument computed from the measured noise PSD for a star of V = ``mv``."""
    config = run.config
    pt = noise_point(sensor, run, pupil_photons(sensor, mv, config), np.random.default_rng([seed, 4]))
    nyquist = 0.5 / config.frame_time
    f10 = integrated_noise_limit(pt.f, pt.noise_psd, SIGMA_10_M, config.f_min)
    flat_f10 = (SIGMA_10_M / pt.sigma_n) ** 2 * nyquist  # paper's flat-PSD scaling
    frame_rate = 2 * f10
    return {"sensor": sensor.name, "mv": mv, "sigma_n_to_nyquist_pm": pt.sigma_n * PM,
            "sigma_n_total_pm": pt.sigma_n_total * PM, "nyquist_hz": nyquist,
            "noise_psd_level_pm2_hz": float(np.mean(pt.noise_psd[pt.f >= config.f_min]) * PM**2),
            "f_integrated_noise_reaches_sigma10_hz": f10, "flat_psd_estimate_hz": flat_f10,
            "max_frame_rate_hz": frame_rate, "max_0dB_bandwidth_hz": frame_rate / 10,
            "timescale_of_bandwidth_s": 10 / frame_rate}


def image_figure(image_mv: float, seed: int, sensors: dict, runs: dict, path: Path) -> dict:
    """Part 3: first noisy frame of the ZWFS and PL at V = ``image_mv`` and the ttf PSDs."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rng = np.random.default_rng([seed, 3])
    config = runs["zwfs"].config
    info: dict[str, Any] = {"mv": image_mv}
    fig, ax = plt.subplots(1, 3, figsize=(15, 4.2))
    for a, key, title in ((ax[0], "zwfs", "achromatic ZWFS"), (ax[1], "pl-dispersed", "dispersed PL ports")):
        s = sensors[key]
        photons = pupil_photons(s, image_mv, config)
        noisy = rng.poisson(runs[key].images[0] * photons)
        panel = s.image_panels(noisy)[0]
        im = a.imshow(panel, origin="lower", cmap="inferno")
        fig.colorbar(im, ax=a, label="counts")
        a.set_title(f"{title}, mV = {image_mv:g}, {photons:.3g} photons/frame", fontsize=9)
        info[title] = {"photons_per_frame": photons, "counts": panel.tolist()}
    ax[1].set_xlabel("port (centre, 0, 120, 240 deg)")
    ax[1].set_ylabel("wavelength index (502.5 ... 587.5 nm)")
    for name, s in sensors.items():
        pt = noise_point(s, runs[name], pupil_photons(s, image_mv, config), np.random.default_rng([seed, 5]))
        ax[2].loglog(pt.f[1:], pt.noise_psd[1:] * PM**2, lw=0.8,
                     label=f"{name} noise, sigma_n = {pt.sigma_n * PM:.1f} pm")
        info[f"{name}_sigma_n_pm"] = pt.sigma_n * PM
        if name == "pl-dispersed":
            ax[2].loglog(pt.f[1:], pt.signal_psd[1:] * PM**2, "k", lw=0.8,
                         label=f"signal (noiseless reconstruction), sigma_s = {pt.sigma_s * PM:.0f} pm")
    ax[2].set_xlabel("frequency [Hz]")
    ax[2].set_ylabel("tip/tilt/focus mean PSD [pm$^2$/Hz]")
    ax[2].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return info


def sweep_figure(sweep: dict, loop: dict, scan: dict, sens: dict, path: Path) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 3, figsize=(18, 4.8))
    for name, res in sweep.items():
        mv = [p["mv"] for p in res["points"]]
        ax[0].semilogy(mv, [p["sigma_n_pm"] for p in res["points"]], "o-",
                       label=f"{name}: sigma_10 at mV = {res['mv_at_sigma10']:.2f}")
    ax[0].axhline(SIGMA_10_PM, color="k", ls="--", label="sigma_10 = 10 pm")
    ax[0].plot([loop["mv"]], [loop["sigma_n_to_nyquist_pm"]], "k*", ms=10,
               label=f"{loop['sensor']} mV={loop['mv']:g}: {loop['sigma_n_to_nyquist_pm']:.0f} pm")
    ax[0].set_xlabel("V magnitude")
    ax[0].set_ylabel("sigma_n, tip/tilt/focus mean [pm rms]")
    ax[0].legend(fontsize=8)
    ax[0].grid(True, which="both", alpha=0.3)
    f = scan["f_numbers"]
    thr = np.array(scan["port_throughput"])
    for j, wl in enumerate(scan["wavelengths_nm"]):
        ax[1].plot(f, thr[:, j], label=f"{wl:.2f} nm")
    ax[1].plot(f, thr.mean(axis=1), "k", lw=2, label="mean")
    ax[1].axvline(5.656, color="gray", ls=":", label="f/5.656 (paper)")
    ax[1].set_xlabel("injection f-number")
    ax[1].set_ylabel("flat-wavefront port throughput")
    ax[1].legend(fontsize=8)
    for name in ("pl-achromatic", "pl-dispersed"):
        ax[2].semilogy(sens["f_numbers"], [np.nan if r["sigma_n_pm"] is None else r["sigma_n_pm"] for r in sens[name]],
                       "o-", label=f"{name} (gaps: a mode below the SVD cutoff)")
    ax[2].axhline(SIGMA_10_PM, color="k", ls="--", label="sigma_10")
    ax[2].axvline(5.656, color="gray", ls=":")
    ax[2].set_xlabel("injection f-number")
    ax[2].set_ylabel(f"linearised sigma_n at mV = {sens['mv']:g} [pm]")
    ax[2].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def run_study(config: PlTradeConfig, out: Path, map_points: Callable = serial_map) -> dict:
    """All four parts; writes out/trade_pl.json and the PNGs, returns that result.

    ``map_points(fn, items) -> list`` runs the independent points (f-number scan, one magnitude
    sweep per sensor): in this process by default, or ``wavedriver_sim.engine.ordered_map``.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.monotonic()
    numerics, f_numbers = config.numerics, list(config.f_numbers)
    cache = Path(config.cache_dir) if config.cache_dir else default_cache_dir()
    geometry = LanternGeometry()
    _log(format_single_mode_table(geometry))
    for wl in PAPER_WAVELENGTHS:
        _log(f"  multimode end at {wl * 1e9:.2f} nm: V = {geometry.multimode_v_number(wl):.2f}")
    _log(f"trade pl: transfer matrices cached in {cache}; BPM grid {numerics.grid_size}^2 x "
         f"{numerics.pixel * 1e6:g} um, step {numerics.step * 1e6:g} um")
    t0 = time.monotonic()
    lanterns = {name: make_lantern(name, numerics=numerics, cache_dir=cache, progress=True, f_number=config.f_number)
                for name in ("pl-dispersed", "pl-achromatic")}
    t_lantern = time.monotonic() - t0
    checks = lantern_checks(geometry, lanterns, f_numbers)
    checks["sensitivity_scan"] = sensitivity_scan(config.frames, numerics, cache, f_numbers, map_points=map_points)
    for key, row in checks["multimode_end"].items():
        _log(f"  MM end {key} nm: {row['guided_modes']} guided LP modes ({row['lp_families']} LP families)")
    fs = checks["f_number_scan"]
    _log(f"  flat port throughput at f/{config.f_number:g}: "
         f"{ {k: round(v, 3) for k, v in fs['throughput_at_f_number'].items()} }; maximum of the mean over "
         f"wavelengths at f/{fs['max_throughput_f_number_mean']:g} in the scanned range")
    sens = checks["sensitivity_scan"]
    best = {name: sens[f"{name}_most_sensitive_f_number"] for name in ("pl-achromatic", "pl-dispersed")}
    for name, f in best.items():
        lanterns[f"{name}@f{f:g}"] = make_lantern(name, numerics=numerics, cache_dir=cache, f_number=f)
    fine = make_sensor("zwfs", pupil="circular", modes="ttf", pixels_per_pupil=config.zwfs_sim_pixels,
                       wavelength=config.zwfs_wavelength_nm * 1e-9, svd_cutoff=DEFAULT_SVD_CUTOFF)
    zwfs = BinnedDetectorSensor(fine, config.zwfs_pixels_per_pupil)
    zwfs.name = "zwfs"
    sensors = {**lanterns, "zwfs": zwfs}
    sweep, runs = magnitude_sweep(config, sensors, map_points)
    loop = loop_rate(config.loop_mv, config.seed, sensors["pl-achromatic"], runs["pl-achromatic"])
    opt = next(k for k in sensors if k.startswith("pl-achromatic@"))
    loop_opt = loop_rate(config.loop_mv, config.seed, sensors[opt], runs[opt]) | {"sensor": opt}
    images = image_figure(config.image_mv, config.seed, sensors, runs, out / "trade_pl_images.png")
    sweep_figure(sweep, loop, checks["f_number_scan"], checks["sensitivity_scan"], out / "trade_pl_sigma_n.png")
    result: dict[str, Any] = {
        "geometry": geometry.as_dict(), "bpm_numerics": dataclasses.asdict(numerics), "frames": config.frames,
        "path": config.path,
        "zwfs": {"detector_pixels_per_pupil": config.zwfs_pixels_per_pupil,
                 "sim_pixels_per_pupil": config.zwfs_sim_pixels,
                 "wavelength_nm": config.zwfs_wavelength_nm, "detector_shape": list(zwfs.shape)},
        "f_number": config.f_number, "most_sensitive_f_numbers": best,
        "lantern": checks, "sweep": sweep, "loop_rate": loop, "loop_rate_optimal_f": loop_opt, "images_mv3": images,
        "paper": PAPER,
        "comparison": {
            "pl-dispersed_mv_at_sigma10": sweep["pl-dispersed"]["mv_at_sigma10"],
            "zwfs_mv_at_sigma10": sweep["zwfs"]["mv_at_sigma10"],
            "pl-achromatic_mv_at_sigma10": sweep["pl-achromatic"]["mv_at_sigma10"],
            "pl-dispersed_sigma_n_mv3_pm": images.get("pl-dispersed_sigma_n_pm"),
            "pl-achromatic_sigma_n_mv3_pm": images.get("pl-achromatic_sigma_n_pm"),
            "zwfs_sigma_n_mv3_pm": images.get("zwfs_sigma_n_pm"),
            "pl-achromatic_sigma_n_mv9_pm": loop["sigma_n_to_nyquist_pm"],
            **{f"{k}_mv_at_sigma10": sweep[k]["mv_at_sigma10"] for k in sweep if "@" in k},
            **{f"{k}_sigma_n_mv3_pm": images.get(f"{k}_sigma_n_pm") for k in sweep if "@" in k},
            f"{opt}_sigma_n_mv9_pm": loop_opt["sigma_n_to_nyquist_pm"],
            "nonlinearity_rmse_pm": {n: sweep[n]["nonlinearity_rmse_pm"] for n in sweep},
        },
        "timing_s": {"lantern_setup": t_lantern, "total": time.monotonic() - t_start},
        "outputs": ["trade_pl.json", "trade_pl_sigma_n.png", "trade_pl_images.png"],
    }
    (out / "trade_pl.json").write_text(json.dumps(result, indent=2))
    _log(f"trade pl: wrote {out / 'trade_pl.json'} and PNGs in {result['timing_s']['total']:.0f} s")
    return result
