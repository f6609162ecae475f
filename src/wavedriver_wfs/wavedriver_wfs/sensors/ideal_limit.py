r"""Photon-noise floor of an ideal wavefront sensor (the physical limit every WFS curve sits above).

Derivation (Cramer-Rao bound for photon-counting detection of a phase aberration):

Let N photons per frame enter the pupil in the normalised field u(x) (sum |u|^2 = 1) carrying a
small phase phi(x) = sum_j a_j Z_j(x), with a_j in rad and Z_j the unit-rms modes. Any passive
optical system is a linear map T with ||T|| <= 1 (a unitary followed by losses) from the pupil
field to detector pixels k, which see Poisson counts of mean
    n_k(a) = N |(T v)_k|^2,   v = u exp(i phi).
The Fisher information of Poisson counts is F_ij = sum_k (d_i n_k)(d_j n_k) / n_k with
    d_j n_k = 2 N Re[conj((T v)_k) (T i Z_j v)_k].
A global phase is invisible to intensities (replacing Z_j by Z_j - c_j leaves n_k unchanged), so
with Z'_j = Z_j - <Z_j> and Cauchy-Schwarz, for any unit vector w,
    w^T F w <= 4 N sum_k |(T sum_j w_j Z'_j v)_k|^2 <= 4 N ||sum_j w_j Z'_j v||^2 = 4 N w^T C w,
    C_ij = <Z_i Z_j> - <Z_i><Z_j>     (pupil averages weighted by |u|^2),
i.e. F <= 4 N C (the quantum Fisher information of a coherent beam, the bound reached by an
interferometer with a perfect, noiseless phase reference). Hence for any unbiased estimator
    Cov(a) >= (4 N C)^+   [rad^2],
with the pseudo-inverse because modes in C's null space (e.g. the sum of all segment pistons =
global piston) are unobservable by any sensor; our reconstructors drop them too (SVD cutoff).
For zero-mean orthonormal modes this is the familiar var(a_j) >= 1 / (4 N) rad^2 per mode.

Guyon (2005) calls a sensor with var = 1/N rad^2 per mode "beta = 1"; that is a factor 4 in
variance (2 in sigma) above the bound here, and a Zernike WFS can beat it (an ideal ZWFS with a
pi/2 dot reaches ~1/(2N) on modes outside the dot), so 1/N is not a floor. We report the Cramer-
Rao floor 1/(4N) and give the beta = 1 level for comparison.

From frames to sigma_n: each frame's error is independent (white), variance s^2 = [(lambda /
(2 pi))^2 (4 N C)^+]_jj in m^2; its one-sided PSD is flat at 2 s^2 dt for 0 < f <= 1/(2 dt), so the
band integral over [f_min, f_max] is 2 s^2 dt (f_max - f_min). The mode-averaged floor (compare
with sigma_n) is sqrt(mean_j of that); the total (compare with sigma_n_total) is sqrt(sum_j).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from wavedriver_sim.errors import require
from wavedriver_sim.physics.conventions import BAND_MIN_HZ


def crb_mode_variance_rad2(mode_covariance: np.ndarray, photons: float) -> np.ndarray:
    """Per-mode Cramer-Rao variance (n_modes,) in rad^2 per frame: diag((4 N C)^+)."""
    require(photons > 0, f"photons per frame must be > 0, got {photons}")
    c = np.atleast_2d(np.asarray(mode_covariance, dtype=float))
    return np.diag(np.linalg.pinv(4.0 * photons * c, rcond=1e-10, hermitian=True)).copy()


@dataclass(frozen=True)
class IdealLimit:
    """Ideal-sensor noise floor integrated over the band (m rms)."""

    per_mode: float  # sqrt(mode-averaged variance): compare with sigma_n
    total: float  # sqrt(summed variance): compare with sigma_n_total
    guyon_beta1_per_mode: float  # the 1/N rad^2 ("beta = 1") level, same averaging as per_mode
    mode_variances: np.ndarray  # (n_modes,) band-integrated floor of each mode, m^2


def ideal_limit(mode_covariance: np.ndarray, photons: float, wavelength: float, frame_time: float,
                f_min: float = BAND_MIN_HZ, f_max: float | None = None) -> IdealLimit:
    """Band-integrated photon-noise floor (m rms) for ``photons`` per frame entering the pupil."""
    require(wavelength > 0 and frame_time > 0, "wavelength and frame_time must be > 0")
    nyquist = 0.5 / frame_time
    f_max = nyquist if f_max is None else f_max
    require(0 <= f_min < f_max <= nyquist * (1 + 1e-12), f"need 0 <= f_min < f_max <= {nyquist} Hz")
    band = 2.0 * frame_time * (f_max - f_min)  # fraction of a white frame variance inside the band
    to_m2 = (wavelength / (2 * np.pi)) ** 2
    var = crb_mode_variance_rad2(mode_covariance, photons) * to_m2 * band
    observable = np.diag(np.atleast_2d(mode_covariance)) > 0
    beta1 = np.where(observable, 4.0 * var, 0.0)  # 1/N instead of 1/(4N) on the same modes
    return IdealLimit(per_mode=float(np.sqrt(var.mean())), total=float(np.sqrt(var.sum())),
                      guyon_beta1_per_mode=float(np.sqrt(beta1.mean())), mode_variances=var)
