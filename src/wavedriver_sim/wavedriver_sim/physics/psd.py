"""Temporal PSDs, band integrals, sigma_n and log-log fits, as in the paper's methods appendix.

The paper estimates each mode's temporal PSD "using a Hanning window over the full 6000
frames, with no segment overlap" (one segment), averages the noise PSDs over modes, integrates
between 1/(10 minutes) and the 5 Hz Nyquist limit and takes the square root: sigma_n.

Conventions: input series in m, dt in s; one-sided PSDs in m^2/Hz at f_k = k/(N dt),
k = 0..N//2.  Normalisation (window-corrected, "density" scaling):

    P_k = c_k * dt * |FFT(w * x)_k|^2 / sum(w^2),   c_k = 2 except c = 1 at DC and Nyquist,

so that sum_k P_k df = sum((w x)^2) / sum(w^2) exactly (Parseval): the integral of the PSD
equals the window-weighted mean square of the series, which for a stationary series is its
variance.  w is the periodic Hann window of length N (scipy's default ``hann``).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import signal

from wavedriver_sim.errors import InputError, require
from wavedriver_sim.physics.conventions import BAND_MIN_HZ


def one_sided_psd(x, dt: float, axis: int = 0, *, detrend: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """One-sided PSD (m^2/Hz) of ``x`` along ``axis`` with one Hann-windowed segment: scipy's periodogram
    (periodic Hann window, density scaling).

    detrend: subtract the mean before windowing (default; otherwise a static offset leaks
    through the Hann main lobe into the 1/T bin, which is inside the paper's band).
    Returns (f in Hz, psd) with psd's ``axis`` replaced by frequency.
    """
    require(np.isfinite(dt) and dt > 0.0, f"dt must be > 0 s, got {dt}")
    x = np.asarray(x, dtype=float)
    require(x.ndim > 0 and x.shape[axis] >= 2, f"series must have >= 2 samples along axis {axis}, got "
            f"{x.shape[axis] if x.ndim else 0}")
    return signal.periodogram(x, fs=1.0 / dt, window="hann", detrend="constant" if detrend else False,
                              scaling="density", axis=axis)


def _band(f: np.ndarray, f_min: float, f_max: float) -> np.ndarray:
    require(np.isfinite(f_min) and np.isfinite(f_max) and 0.0 <= f_min < f_max,
            f"need 0 <= f_min < f_max, got f_min={f_min}, f_max={f_max}")
    tol = 1e-9 * f_max
    return (f >= f_min - tol) & (f <= f_max + tol)


def band_integral(f, psd, f_min: float = BAND_MIN_HZ, f_max: float | None = None):
    """Trapezoidal integral of ``psd`` over f_min <= f <= f_max (variance, m^2).

    ``psd`` has frequency on axis 0 (1-D gives a float; (n_f, n_modes) gives an array).
    f_max default: the highest frequency in ``f``.  The trapezoid gives the two end bins half
    weight, so it is lower than the Parseval sum by about half a bin at each end.
    """
    f = np.asarray(f, dtype=float)
    psd = np.asarray(psd, dtype=float)
    require(psd.shape[0] == f.size, f"psd axis 0 ({psd.shape[0]}) must match f ({f.size})")
    f_max = float(f[-1]) if f_max is None else float(f_max)
    sel = _band(f, f_min, f_max)
    require(int(sel.sum()) >= 2, f"need >= 2 frequencies in [{f_min:g}, {f_max:g}] Hz to integrate")
    out = np.trapezoid(psd[sel], x=f[sel], axis=0)
    return float(out) if np.ndim(out) == 0 else out


def mode_average(psd, mode_axis: int = 1) -> np.ndarray:
    """Mean of PSDs over modes (the paper's "averaged over all M1 segment modes")."""
    psd = np.asarray(psd, dtype=float)
    return psd if psd.ndim == 1 else psd.mean(axis=mode_axis)


@dataclass(frozen=True)
class NoiseSigma:
    """Photon-noise limit of a reconstruction (all in m rms).

    sigma_n: sqrt of the band integral of the mode-averaged noise PSD (the paper's sigma_n;
        equals the rms over modes of per_mode).
    sigma_n_total: the modes' noise variances added: sqrt(sum(per_mode^2)).
    per_mode: sqrt of each mode's band-integrated noise PSD, shape (n_modes,).
    f, mean_psd: frequencies (Hz) and the mode-averaged noise PSD (m^2/Hz), for plots.
    """

    sigma_n: float
    sigma_n_total: float
    per_mode: np.ndarray
    f: np.ndarray
    mean_psd: np.ndarray


def noise_sigma(noisy, noiseless, dt: float, f_min: float = BAND_MIN_HZ,
                f_max: float | None = None) -> NoiseSigma:
    """sigma_n from reconstructions with and without noise, each (n_frames, n_modes) in m.

    dt: frame interval (s).  The band is [f_min, f_max], f_max default Nyquist 1/(2 dt).
    """
    a = np.asarray(noisy, dtype=float)
    b = np.asarray(noiseless, dtype=float)
    require(a.shape == b.shape, f"noisy {a.shape} and noiseless {b.shape} must have the same shape")
    if a.ndim == 1:
        a, b = a[:, None], b[:, None]
    require(a.ndim == 2, f"inputs must be (n_frames, n_modes), got shape {a.shape}")
    f, psd = one_sided_psd(a - b, dt, axis=0)
    f_max = 0.5 / dt if f_max is None else f_max
    per_mode_var = np.atleast_1d(band_integral(f, psd, f_min, f_max))
    mean_psd = mode_average(psd)
    sigma_n = float(np.sqrt(band_integral(f, mean_psd, f_min, f_max)))
    return NoiseSigma(sigma_n=sigma_n, sigma_n_total=float(np.sqrt(per_mode_var.sum())),
                      per_mode=np.sqrt(per_mode_var), f=f, mean_psd=mean_psd)


def loglog_fit(f, psd, f_min: float = BAND_MIN_HZ, f_max: float | None = None) -> tuple[float, float]:
    """Least-squares line log10(psd) = slope * log10(f) + intercept over [f_min, f_max].

    Uses bins with f > 0 and psd > 0 only.  Returns (slope, intercept); the fitted PSD is
    10**intercept * f**slope (m^2/Hz).
    """
    f = np.asarray(f, dtype=float)
    psd = np.asarray(psd, dtype=float)
    require(psd.ndim == 1 and psd.size == f.size, "loglog_fit takes 1-D f and psd of equal length")
    f_max = float(f[-1]) if f_max is None else float(f_max)
    sel = _band(f, f_min, f_max) & (f > 0.0) & (psd > 0.0)
    if sel.sum() < 2:
        raise InputError(f"need >= 2 positive PSD values in [{f_min:g}, {f_max:g}] Hz for a log-log fit")
    slope, intercept = np.polyfit(np.log10(f[sel]), np.log10(psd[sel]), 1)
    return float(slope), float(intercept)
