"""Photometry: V-band photon counts for stars and for the LGS spacecraft's laser.

Vega zero point (Bessell, Castelli & Plez 1998, A&A 333, 231, Table A2, Johnson-Cousins V):
    effective wavelength lambda_V = 545 nm,
    flux density of a V = 0 star f_lambda = 363.1e-11 erg s^-1 cm^-2 A^-1
                                           = 3.631e-11 W m^-2 nm^-1.
Band width: we take the V band as a top hat of width 88 nm (the V FWHM quoted with the
Bessell system, e.g. Bessell 2005, ARA&A 43, 293) centred on lambda_V, with f_lambda flat
across it.  Photon flux of V = 0:
    f_lambda * lambda_V / (h c) = 996 photons s^-1 cm^-2 A^-1  (the familiar ~1000),
    x 880 A = 8.77e5 photons s^-1 cm^-2 = 8.77e9 photons s^-1 m^-2.
Both numbers are module constants and function arguments, so they can be changed.  The paper
says only "a Vega magnitude flux zero point [Bessell 1998]" with throughput "as in Douglas et
al. 2019"; it does not give its band width, so the 88 nm is our stated assumption.

Aperture: circular, diameter D (m), central obscuration given as a fraction of the diameter
(linear ratio eps), collecting area pi D^2 (1 - eps^2) / 4.  Throughput: end-to-end system
throughput times detector QE (default 0.1 as the paper and Douglas et al. 2019).

Laser magnitude: the V magnitude of a star that would give the same photon rate per unit
collecting area as the laser: m = -2.5 log10(N_laser / N_V0), N in photons s^-1 m^-2.  This
makes ``photons_per_frame(laser_magnitude(...))`` the laser photon count.  The beam is a
Gaussian (default) of 1/e^2 intensity full-angle divergence theta, far field: beam radius
w = R theta / 2 at range R, on-axis irradiance 2 P / (pi w^2), off-axis by a pointing error
e (rad): times exp(-2 e^2 / (theta/2)^2); or a top hat of full angle theta: P / (pi w^2).
Douglas et al. 2019 (AJ 157, 36; arXiv:1811.05309) also model a Gaussian transmitter beam
(their symbols: half-angle divergence, beam waist, Gaussian beam width, pointing error,
radial displacement from the Gaussian beam); we could not check their numeric zero point.
"""
from __future__ import annotations

import math

import numpy as np

from wavedriver_sim.errors import require

H_PLANCK = 6.62607015e-34  # J s
C_LIGHT = 299792458.0  # m/s
V_LAMBDA_EFF_M = 545e-9  # Bessell et al. 1998 Table A2
V_FLAM_ZERO_W_M2_M = 363.1e-11 * 1e-7 * 1e4 * 1e10  # erg/s/cm^2/A -> W/m^2/m (= 3.631e-2)
V_BANDWIDTH_M = 88e-9  # assumed top-hat width of V


def v_zero_photon_flux(bandwidth_m: float = V_BANDWIDTH_M) -> float:
    """Photon flux of a V = 0 star (photons s^-1 m^-2) over the V band (flat f_lambda)."""
    require(math.isfinite(bandwidth_m) and bandwidth_m > 0.0, "bandwidth_m must be > 0 m, got {}", bandwidth_m)
    return V_FLAM_ZERO_W_M2_M * bandwidth_m * V_LAMBDA_EFF_M / (H_PLANCK * C_LIGHT)


def collecting_area(diameter_m: float = 6.0, obscuration: float = 0.0) -> float:
    """Collecting area (m^2) of a circular pupil with a central obscuration (fraction of D)."""
    require(math.isfinite(diameter_m) and diameter_m > 0.0, "diameter_m must be > 0 m, got {}", diameter_m)
    require(math.isfinite(obscuration) and 0.0 <= obscuration < 1.0,
            "obscuration must be in [0, 1) (fraction of the diameter), got {}", obscuration)
    return math.pi * diameter_m**2 * (1.0 - obscuration**2) / 4.0


def photons_per_frame(mv: float, exposure_s: float = 0.1, diameter_m: float = 6.0,
                      obscuration: float = 0.0, throughput: float = 0.1,
                      bandwidth_m: float = V_BANDWIDTH_M) -> float:
    """Detected V-band photons in one frame from a source of V magnitude ``mv``."""
    require(math.isfinite(mv), "mv (V magnitude) must be a finite number, got {}", mv)
    require(math.isfinite(exposure_s) and exposure_s > 0.0, "exposure_s must be > 0 s, got {}", exposure_s)
    require(math.isfinite(throughput) and 0.0 < throughput <= 1.0, "throughput must be in (0, 1], got {}", throughput)
    return (v_zero_photon_flux(bandwidth_m) * 10.0 ** (-0.4 * mv) * collecting_area(diameter_m, obscuration)
            * throughput * exposure_s)


def sub_band_fractions(n_bands: int, bandwidth_m: float = V_BANDWIDTH_M) -> np.ndarray:
    """Fraction of the V-band photons in each of n equal-width sub-bands (blue to red).

    With f_lambda flat, photons per unit wavelength go as lambda, so redder sub-bands hold
    slightly more photons; the fractions sum to 1.
    """
    require(isinstance(n_bands, (int, np.integer)) and n_bands >= 1, f"n_bands must be an integer >= 1, got {n_bands}")
    edges = sub_band_edges(n_bands, bandwidth_m)
    w = edges[1:] ** 2 - edges[:-1] ** 2  # integral of lambda d lambda
    return w / w.sum()


def sub_band_edges(n_bands: int, bandwidth_m: float = V_BANDWIDTH_M) -> np.ndarray:
    """Edges (m) of n equal-width sub-bands spanning the V band centred on 545 nm."""
    require(isinstance(n_bands, (int, np.integer)) and n_bands >= 1, f"n_bands must be an integer >= 1, got {n_bands}")
    return V_LAMBDA_EFF_M + bandwidth_m * (np.linspace(0.0, 1.0, n_bands + 1) - 0.5)


def sub_band_centres(n_bands: int, bandwidth_m: float = V_BANDWIDTH_M) -> np.ndarray:
    """Centre wavelengths (m) of the n equal-width sub-bands."""
    e = sub_band_edges(n_bands, bandwidth_m)
    return 0.5 * (e[1:] + e[:-1])


def sub_band_photons(mv: float, n_bands: int, **frame_kwargs) -> np.ndarray:
    """Photons per frame in each sub-band (see ``photons_per_frame`` for the keywords)."""
    bw = frame_kwargs.get("bandwidth_m", V_BANDWIDTH_M)
    return photons_per_frame(mv, **frame_kwargs) * sub_band_fractions(n_bands, bw)


def laser_irradiance(power_w: float, divergence_full_rad: float, range_m: float, *,
                     beam: str = "gaussian", pointing_error_rad: float = 0.0) -> float:
    """Laser irradiance (W m^-2) at the telescope, far field.

    divergence_full_rad: full angle (1/e^2 intensity for "gaussian", edge for "tophat").
    pointing_error_rad: angle between the beam axis and the telescope direction.
    """
    require(math.isfinite(power_w) and power_w > 0.0, "power_w must be > 0 W, got {}", power_w)
    require(math.isfinite(divergence_full_rad) and divergence_full_rad > 0.0,
            "divergence_full_rad must be > 0 rad, got {}", divergence_full_rad)
    require(math.isfinite(range_m) and range_m > 0.0, "range_m must be > 0 m, got {}", range_m)
    require(math.isfinite(pointing_error_rad), "pointing_error_rad must be finite, got {}", pointing_error_rad)
    require(beam in ("gaussian", "tophat"), "beam must be 'gaussian' or 'tophat', got {!r}", beam)
    half = 0.5 * divergence_full_rad
    w = range_m * half
    if beam == "gaussian":
        return 2.0 * power_w / (math.pi * w**2) * math.exp(-2.0 * (pointing_error_rad / half) ** 2)
    return power_w / (math.pi * w**2) if abs(pointing_error_rad) <= half else 0.0


def laser_magnitude(power_w: float, wavelength_m: float, divergence_full_rad: float, range_m: float, *,
                    beam: str = "gaussian", pointing_error_rad: float = 0.0,
                    bandwidth_m: float = V_BANDWIDTH_M) -> float:
    """Apparent V magnitude (photon-rate equivalent) of the LGS laser seen by the telescope."""
    require(math.isfinite(wavelength_m) and wavelength_m > 0.0, "wavelength_m must be > 0 m, got {}", wavelength_m)
    irr = laser_irradiance(power_w, divergence_full_rad, range_m, beam=beam, pointing_error_rad=pointing_error_rad)
    require(irr > 0.0, "the telescope is outside the laser beam (pointing_error_rad beyond the top-hat edge)")
    return irradiance_magnitude(irr, wavelength_m, bandwidth_m)


def irradiance_magnitude(irradiance_w_m2: float, wavelength_m: float, bandwidth_m: float = V_BANDWIDTH_M) -> float:
    """Apparent V magnitude (photon-rate equivalent) of monochromatic light of this irradiance (W m^-2, > 0)."""
    photon_flux = irradiance_w_m2 * wavelength_m / (H_PLANCK * C_LIGHT)
    return float(-2.5 * math.log10(photon_flux / v_zero_photon_flux(bandwidth_m)))
