"""Time-series photon-noise study of one WFS configuration (paper appendix "High Order LGS WFS").

1. A modal disturbance (default 100 pm rms per mode, alpha = -2, f0 = 0) is generated at the
   subframe rate (10 subframes per 0.1 s frame) with ``wavedriver_sim.physics.disturbances``.
2. The sensor integrates each frame's subframes:
   - ``optical`` path: every subframe is propagated through the sensor and the frame image is the
     mean of its subframe images (temporal aliasing included, non-linearity included);
   - ``linear`` path: frame image = reference + R c_frame with R the push-pull image response and
     c_frame the subframe-averaged coefficients (same photons, same noise; fast, for the graph).
   The noiseless frame images do not depend on the star: :func:`simulate_noiseless` computes them
   once and :func:`noise_point` draws Poisson noise for any photon count.
3. Reconstructions with and without Poisson noise give sigma_n (``wavedriver_sim.physics.psd.noise_sigma``:
   PSD of the difference, one Hann segment, averaged over modes, integrated 1/(10 min) .. 5 Hz).

Conventions (named in every output by :func:`conventions`):
- photometry ``first-principles`` (default; ``wavedriver_sim.physics.photometry``: Vega zero point, V band,
  throughput) or ``paper-1d`` (``wavedriver_sim.physics.paper_photometry``: the photons the paper's 1D noise
  constant implies); both for the 6 m circle, scaled by the sensor's collecting area;
- modes normalised to unit rms over the full pupil (``sigma_n``, ``per_mode``); for segment modes
  also normalised over their own segment (:func:`segment_normalisation`);
- mode average (rms over modes, the paper's sigma_n) and quadrature total (sqrt of the sum);
- the ideal-sensor (Cramer-Rao) floor of :mod:`wavedriver_wfs.sensors.ideal_limit` and the ratio to it.
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from wavedriver_sim.errors import require
from wavedriver_sim.physics import paper_photometry
from wavedriver_sim.physics.conventions import BAND_MIN_HZ
from wavedriver_sim.physics.disturbances import frame_average, generate_modal_series
from wavedriver_sim.physics.photometry import collecting_area, photons_per_frame
from wavedriver_sim.physics.psd import band_integral, mode_average, noise_sigma, one_sided_psd
from wavedriver_wfs.sensors.base import SensorReconstructor, WavefrontSensor, image_response
from wavedriver_wfs.sensors.ideal_limit import ideal_limit

PATHS = ("optical", "linear")
PHOTOMETRIES = ("first-principles", "paper-1d")
PHOTOMETRY_DEFINITIONS = {
    "first-principles": "Vega zero point (Bessell et al. 1998), 88 nm top-hat V band, 6 m circle x throughput "
                        "x frame time, scaled by the pupil's collecting area (wavedriver_sim.physics.photometry)",
    "paper-1d": "N = Ts (lambda / 2 pi)^2 / (2 S0) 10^(-0.4 (mV - mV0)), S0 = 8 pm^2/Hz at mV0 = -3: the photons "
                "per frame the paper's 1D noise constant implies with beta = 0.5 read as sigma^2 = 1/(4N) rad^2, "
                "scaled by the pupil's collecting area (wavedriver_sim.physics.paper_photometry)",
}
PM = 1e12
FRAMES_PER_CHUNK = 100

Progress = Callable[[int, int], None]


@dataclass(frozen=True)
class StudyConfig:
    """Time-series parameters (SI)."""

    frames: int = 6000
    subframes: int = 10
    frame_time: float = 0.1  # s
    wfe_rms: float = 100e-12  # m rms per mode
    f0: float = 0.0  # Hz
    alpha: float = -2.0
    seed: int = 0
    path: str = "optical"
    throughput: float = 0.1
    f_min: float = BAND_MIN_HZ
    photometry: str = "first-principles"  # how photons per frame follow from mV: one of PHOTOMETRIES

    def __post_init__(self):
        require(self.path in PATHS, f"path must be one of {', '.join(PATHS)}; got {self.path!r}")
        require(self.photometry in PHOTOMETRIES,
                f"photometry must be one of {', '.join(PHOTOMETRIES)}; got {self.photometry!r}")
        require(isinstance(self.frames, (int, np.integer)) and 16 <= self.frames <= 10**6,
                f"frames must be an integer in [16, 1e6], got {self.frames}")
        require(isinstance(self.subframes, (int, np.integer)) and 1 <= self.subframes <= 100,
                f"subframes must be an integer in [1, 100], got {self.subframes}")
        require(self.frame_time > 0, f"frame time must be > 0 s, got {self.frame_time}")
        require(0 <= self.wfe_rms <= 1e-8, f"input WFE must be in [0, 10 nm] rms per mode, got {self.wfe_rms} m")

    @property
    def white_noise_band(self) -> float:
        """Band factor of white frame-to-frame noise: a per-frame variance times this is its integral over
        [f_min, Nyquist] (one-sided PSD 2 var Ts), s * Hz = 1."""
        return 2.0 * self.frame_time * (0.5 / self.frame_time - self.f_min)


@dataclass
class NoiselessRun:
    """Noiseless frame images of one configuration, reusable for every magnitude."""

    config: StudyConfig
    truth: np.ndarray  # (n_frames, n_modes) subframe-averaged input coefficients, m
    images: np.ndarray  # (n_frames, n_pixels) float32, fraction of pupil photons per pixel
    segment_factors: np.ndarray | None = None  # the sensor's segment_normalisation


@dataclass
class NoisePoint:
    """sigma_n and friends for one photon count (m rms inside; *_pm in :meth:`summary`)."""

    photons_per_frame: float
    sigma_n: float
    sigma_n_total: float
    sigma_s: float
    ideal_limit: float
    ideal_limit_total: float
    guyon_beta1: float
    sigma_n_linear_theory: float
    linearity_error: float
    per_mode: np.ndarray
    f: np.ndarray = field(repr=False)
    noise_psd: np.ndarray = field(repr=False)  # mode-averaged, m^2/Hz
    signal_psd: np.ndarray = field(repr=False)  # mode-averaged noiseless reconstruction, m^2/Hz
    ideal_mode_variances: np.ndarray | None = field(default=None, repr=False)  # (n_modes,) CRB floor, m^2
    segment_factors: np.ndarray | None = field(default=None, repr=False)  # see segment_normalisation

    def summary(self) -> dict:
        """Figures in pm (and ratios); the segment-normalised ones only for segment modes."""
        out = {
            "photons_per_frame": self.photons_per_frame,
            "sigma_n_pm": self.sigma_n * PM,
            "sigma_n_total_pm": self.sigma_n_total * PM,
            "sigma_s_pm": self.sigma_s * PM,
            "ideal_limit_pm": self.ideal_limit * PM,
            "ideal_limit_total_pm": self.ideal_limit_total * PM,
            "guyon_beta1_pm": self.guyon_beta1 * PM,
            "sigma_n_linear_theory_pm": self.sigma_n_linear_theory * PM,
            "linearity_error_pm": self.linearity_error * PM,
            "ratio_to_ideal": self.sigma_n / self.ideal_limit,
            "ratio_to_ideal_total": self.sigma_n_total / self.ideal_limit_total,
        }
        if self.segment_factors is not None:
            seg = self.per_mode * self.segment_factors
            out["sigma_n_segment_normalised_pm"] = float(np.sqrt(np.mean(seg**2))) * PM
            out["sigma_n_segment_normalised_total_pm"] = float(np.sqrt(np.sum(seg**2))) * PM
            if self.ideal_mode_variances is not None:
                floor = self.ideal_mode_variances * self.segment_factors**2
                out["ideal_limit_segment_normalised_pm"] = float(np.sqrt(np.mean(floor))) * PM
        return out


def segment_normalisation(sensor: WavefrontSensor) -> np.ndarray | None:
    """Per-mode factor (n_modes,) from full-pupil to per-segment mode normalisation; None unless segment modes.

    A mode Z with unit rms over the pupil is Z_seg * rms_seg(Z) with Z_seg of unit rms over the segments
    it touches, so its coefficient (and noise) in per-segment normalisation is the full-pupil one times
    rms_seg(Z) / rms_pupil(Z) = sqrt(pupil area / segment area) (about sqrt(37) on EAC1).
    Areas and rms are weighted by the pupil's transmission and pixel areas.
    """
    optics = getattr(sensor, "fine", sensor)  # a binned detector's optics
    basis, pupil = getattr(optics, "basis", None), getattr(optics, "pupil", None)
    if basis is None or pupil is None or basis.kind != "segments":
        return None
    weight = pupil.aperture * np.broadcast_to(pupil.grid.weights, pupil.aperture.shape)
    modes = np.asarray(basis.modes, dtype=float)
    rms_pupil = np.sqrt((modes**2 * weight).sum(axis=1) / weight.sum())
    factors = np.empty(basis.n_modes)
    for j, mode in enumerate(modes):
        touched = np.unique(pupil.segment_map[(mode != 0) & (weight > 0)])
        support = np.isin(pupil.segment_map, touched[touched >= 0]) * weight
        factors[j] = np.sqrt((mode**2 * support).sum() / support.sum()) / rms_pupil[j]
    return factors


def conventions(config: StudyConfig, segment_factors: np.ndarray | None = None,
                photometries: tuple[str, ...] | None = None, segment_modes: bool = False) -> dict:
    """The ``conventions`` block of a JSON output: what each reported figure means (names the keys).

    segment_factors: the :func:`segment_normalisation` of the sensor (adds its rms and range);
    segment_modes: describe the segment-normalised keys without factors (several pupils).
    """
    photometries = (config.photometry,) if photometries is None else photometries
    block: dict[str, Any] = {
        "photometry": config.photometry,
        "photometry_definitions": {p: PHOTOMETRY_DEFINITIONS[p] for p in photometries},
        "mode_normalisation": "unit rms over the full pupil (sigma_n_pm, sigma_n_total_pm, per_mode_pm, "
                              "ideal_limit_pm)",
        "sigma_n_pm": "per mode: square root of the band integral of the mode-averaged noise PSD (rms over "
                      "modes of per-mode sigma_n; the paper's sigma_n)",
        "sigma_n_total_pm": "quadrature total over the modes: sqrt(sum_i sigma_i^2)",
        "ideal_limit_pm": "Cramer-Rao floor of an ideal sensor, diag((4 N C)^+) rad^2 per frame, band-integrated, "
                          "same mode average (ideal_limit_total_pm: quadrature total)",
        "ratio_to_ideal": "sigma_n_pm / ideal_limit_pm (ratio_to_ideal_total: the totals)",
        "band_hz": [config.f_min, 0.5 / config.frame_time],
    }
    if segment_factors is not None or segment_modes:
        block["sigma_n_segment_normalised_pm"] = (
            "segment modes normalised to unit rms over their own segment: per-mode sigma_n x rms over the "
            "segment / rms over the pupil, then the rms over modes (_total_pm: quadrature total; "
            "ideal_limit_segment_normalised_pm: the floor in the same normalisation)")
    if segment_factors is not None:
        block["segment_normalisation_factor_rms"] = float(np.sqrt(np.mean(segment_factors**2)))
        block["segment_normalisation_factor_range"] = [float(segment_factors.min()), float(segment_factors.max())]
    return block


def pupil_photons(sensor: WavefrontSensor, mv: float, config: StudyConfig = StudyConfig(),
                  photometry: str | None = None) -> float:
    """Photons per frame entering the sensor's pupil for a V = ``mv`` star (6 m circle scaled by area).

    photometry: one of PHOTOMETRIES (default ``config.photometry``); ``paper-1d`` uses the sensor's
    wavelength and ``config.frame_time`` and ignores ``config.throughput`` (part of the 1D constant).
    """
    photometry = config.photometry if photometry is None else photometry
    require(photometry in PHOTOMETRIES, f"photometry must be one of {', '.join(PHOTOMETRIES)}; got {photometry!r}")
    if photometry == "paper-1d":
        full = paper_photometry.photons_per_frame(mv, sensor.wavelength, config.frame_time)
    else:
        full = photons_per_frame(mv, exposure_s=config.frame_time, diameter_m=6.0, throughput=config.throughput)
    area = getattr(sensor, "collecting_area", None)
    return full if area is None else full * area / collecting_area(6.0)


def simulate_noiseless(sensor: WavefrontSensor, config: StudyConfig = StudyConfig(),
                       progress: Progress | None = None) -> NoiselessRun:
    """Disturbance series and noiseless frame images for ``config`` (optical or linear path)."""
    rng = np.random.default_rng([config.seed, 0])
    factors = segment_normalisation(sensor)
    dt = config.frame_time / config.subframes
    series = generate_modal_series(sensor.n_modes, config.frames * config.subframes, dt, config.wfe_rms,
                                   config.f0, config.alpha, rng=rng)
    truth = frame_average(series, config.subframes)
    ref = np.asarray(sensor.reference_image, dtype=float)
    images = np.empty((config.frames, ref.size), dtype=np.float32)
    if config.path == "linear":
        response = image_response(sensor)
        for i in range(0, config.frames, FRAMES_PER_CHUNK):
            images[i:i + FRAMES_PER_CHUNK] = ref + truth[i:i + FRAMES_PER_CHUNK] @ response.T
        return NoiselessRun(config, truth, images, factors)
    n_sub = config.subframes
    for i in range(0, config.frames, FRAMES_PER_CHUNK):
        j = min(i + FRAMES_PER_CHUNK, config.frames)
        sub = sensor.images(series[i * n_sub:j * n_sub])
        images[i:j] = sub.reshape(j - i, n_sub, -1).mean(axis=1)
        if progress is not None:
            progress(j, config.frames)
    return NoiselessRun(config, truth, images, factors)


def linear_theory_sigma(reconstructor: SensorReconstructor, mean_image: np.ndarray, photons: float,
                        band: float) -> float:
    """Analytic per-mode sigma_n (m) of a photon-normalised VMM: sqrt(mean_j sum_k C_jk^2 I_k / N * band)."""
    c = reconstructor.linear.command_matrix
    var = (c**2) @ np.asarray(mean_image, dtype=float) / photons
    return float(np.sqrt(var.mean() * band))


def noise_point(sensor: WavefrontSensor, run: NoiselessRun, photons: float,
                rng: np.random.Generator) -> NoisePoint:
    """Draw Poisson noise on the noiseless frame images for ``photons`` per frame and measure sigma_n."""
    require(photons > 0, f"photons per frame must be > 0, got {photons}")
    cfg = run.config
    rec = sensor.reconstructor
    n_frames = run.images.shape[0]
    noisy = np.empty((n_frames, sensor.n_modes))
    noiseless = np.empty_like(noisy)
    for i in range(0, n_frames, FRAMES_PER_CHUNK * 5):
        expected = run.images[i:i + FRAMES_PER_CHUNK * 5].astype(float) * photons
        noiseless[i:i + len(expected)] = rec.reconstruct(expected, photons)
        noisy[i:i + len(expected)] = rec.reconstruct(rng.poisson(np.maximum(expected, 0.0)), photons)
    ns = noise_sigma(noisy, noiseless, cfg.frame_time, f_min=cfg.f_min)
    f, psd_s = one_sided_psd(noiseless, cfg.frame_time, axis=0)
    signal_psd = mode_average(psd_s)
    sigma_s = float(np.sqrt(band_integral(f, signal_psd, cfg.f_min, 0.5 / cfg.frame_time)))
    cov = getattr(sensor, "mode_covariance", None)
    cov = np.eye(sensor.n_modes) if cov is None else cov
    ideal = ideal_limit(cov, photons, sensor.wavelength, cfg.frame_time, cfg.f_min)
    theory = (linear_theory_sigma(rec, run.images.mean(axis=0), photons, cfg.white_noise_band)
              if type(rec) is SensorReconstructor else float("nan"))
    # non-linearity: noiseless reconstruction vs the truth projected on the reconstructable modes
    resolution = rec.linear.command_matrix @ rec.linear.interaction_matrix
    lin_err = float(np.sqrt(np.mean((noiseless - run.truth @ resolution.T) ** 2)))
    return NoisePoint(photons, ns.sigma_n, ns.sigma_n_total, sigma_s, ideal.per_mode, ideal.total,
                      ideal.guyon_beta1_per_mode, theory, lin_err, ns.per_mode, ns.f, ns.mean_psd, signal_psd,
                      ideal_mode_variances=ideal.mode_variances, segment_factors=run.segment_factors)


def run_noise_study(sensor: WavefrontSensor, mv: float, config: StudyConfig = StudyConfig(),
                    progress: Progress | None = None) -> NoisePoint:
    """One sigma_n point for a V = ``mv`` star (noise seeded from ``config.seed``)."""
    run = simulate_noiseless(sensor, config, progress)
    return noise_point(sensor, run, pupil_photons(sensor, mv, config), np.random.default_rng([config.seed, 1]))


def fit_mv(mvs, sigma) -> tuple[float, float]:
    """Least-squares line log10(sigma) = a + b mV through sigma (m) vs V magnitude; returns (a, b)."""
    b, a = np.polyfit(np.asarray(mvs, dtype=float), np.log10(np.asarray(sigma, dtype=float)), 1)
    return float(a), float(b)


def mv_at(fit: tuple[float, float], sigma: float) -> float:
    """V magnitude where the :func:`fit_mv` line reaches ``sigma`` (m)."""
    a, b = fit
    return float((np.log10(sigma) - a) / b)
