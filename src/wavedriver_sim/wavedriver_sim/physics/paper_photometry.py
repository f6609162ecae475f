r"""The ``paper-1d`` photometry: the photons per frame implied by the paper's 1D-model noise constant.

The paper's 1D error budget (appendix "1D GUI Tutorial"; ``wavedriver_control.model.budget.noise_psd``)
models a WFS's measurement noise as a flat one-sided PSD, the same at every frame time Ts:

    S(mV, beta) = (beta0 / beta)^2 * S0 * 10^((mV - mV0) / 2.5),
    S0 = 8 pm^2/Hz,  mV0 = -3,  beta0 = 0.5          (``wavedriver_sim.physics.conventions.PAPER_1D_NOISE_*``)

Reading beta = 0.5 (a ZWFS) as a per-frame phase variance sigma^2 = 1 / (4 N) rad^2 for N
photons per frame (Guyon's sigma = beta / sqrt(N) rad; also the Cramer-Rao floor of
``wavedriver_wfs.sensors.ideal_limit`` for zero-mean orthonormal modes), in m^2 at the sensing wavelength
lambda, white from frame to frame, hence a flat one-sided PSD 2 sigma^2 Ts for 0 < f <= 1/(2 Ts):

    S = 2 Ts (lambda / (2 pi))^2 / (4 N).

Solving for N at the 1D model's S(mV, beta0) gives the photons per frame the constant implies:

    N_1d(mV) = Ts (lambda / (2 pi))^2 / (2 S0) * 10^(-0.4 (mV - mV0)).

For lambda = 500 nm, Ts = 0.1 s, mV = -3: N_1d = 0.1 s * (79.6 nm)^2 / (2 * 8e-24 m^2/Hz) = 3.96e7
photons per frame. The 1D model folds the telescope aperture, throughput and zero point of
Douglas et al. (2019) into S0, so N_1d is for the whole 6 m telescope and no throughput applies.
"""
from __future__ import annotations

import math

from wavedriver_sim.errors import require
from wavedriver_sim.physics.conventions import PAPER_1D_NOISE_BETA, PAPER_1D_NOISE_MV, PAPER_1D_NOISE_PSD_PM2_HZ

PM2_TO_M2 = 1e-24
CRB_VARIANCE_FACTOR = 0.25  # beta = 0.5 read as sigma^2 = 0.25 / N rad^2 per frame


def noise_psd_m2_hz(mv: float, beta: float = PAPER_1D_NOISE_BETA) -> float:
    """The 1D model's flat one-sided noise PSD (m^2/Hz) for a V = ``mv`` source and sensitivity ``beta``."""
    require(math.isfinite(mv), f"mv (V magnitude) must be a finite number, got {mv}")
    require(math.isfinite(beta) and beta > 0.0, f"beta must be > 0, got {beta}")
    return ((PAPER_1D_NOISE_BETA / beta) ** 2 * PAPER_1D_NOISE_PSD_PM2_HZ * PM2_TO_M2
            * 10.0 ** ((mv - PAPER_1D_NOISE_MV) / 2.5))


def noise_psd_from_photons(photons: float, wavelength_m: float, frame_time_s: float) -> float:
    """Flat one-sided PSD (m^2/Hz) of a beta = 0.5 sensor with ``photons`` per frame: 2 Ts (lambda/2pi)^2 / (4 N)."""
    require(math.isfinite(photons) and photons > 0.0, f"photons per frame must be > 0, got {photons}")
    require(math.isfinite(wavelength_m) and wavelength_m > 0.0, f"wavelength_m must be > 0 m, got {wavelength_m}")
    require(math.isfinite(frame_time_s) and frame_time_s > 0.0, f"frame_time_s must be > 0 s, got {frame_time_s}")
    variance_m2 = CRB_VARIANCE_FACTOR / photons * (wavelength_m / (2.0 * math.pi)) ** 2
    return 2.0 * variance_m2 * frame_time_s


def photons_per_frame(mv: float, wavelength_m: float, frame_time_s: float) -> float:
    """Photons per ``frame_time_s`` frame (whole telescope) that the 1D model's noise constant implies at V = ``mv``.

    N_1d = Ts (lambda / (2 pi))^2 / (2 S0) * 10^(-0.4 (mV - mV0)): :func:`noise_psd_from_photons`
    solved for N at :func:`noise_psd_m2_hz` (beta = 0.5).
    """
    require(math.isfinite(wavelength_m) and wavelength_m > 0.0, f"wavelength_m must be > 0 m, got {wavelength_m}")
    require(math.isfinite(frame_time_s) and frame_time_s > 0.0, f"frame_time_s must be > 0 s, got {frame_time_s}")
    psd = noise_psd_m2_hz(mv)
    return 2.0 * frame_time_s * CRB_VARIANCE_FACTOR * (wavelength_m / (2.0 * math.pi)) ** 2 / psd
