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


# ------------------------------------------------------------------------------------------- readable PSDs
#: Correlation |rho_d|^2 of two Hann-windowed periodogram values d bins apart (Gaussian series, spectrum flat
#: over the bins): the Hann DFT is X_k = Y_k / 2 - (Y_{k-1} + Y_{k+1}) / 4 of the rectangular DFT Y, whose
#: values are uncorrelated, so rho_1 = -2/3 and rho_2 = 1/6.
HANN_BIN_CORRELATION = (1.0, 4.0 / 9.0, 1.0 / 36.0)
CONFIDENCE = 0.9  # the confidence level of the bands (two-sided: 5 % below, 5 % above)


def hann_dof(weights) -> float:
    """Equivalent degrees of freedom of a weighted mean of consecutive Hann periodogram values of one series.

    One value is P chi^2_2 / 2; the weighted mean of K of them has variance
    P^2 sum_ij w_i w_j |rho_(i-j)|^2 / (sum w)^2 (:data:`HANN_BIN_CORRELATION`), so it is distributed as
    P chi^2_nu / nu with nu = 2 (sum w)^2 / sum_ij w_i w_j |rho_(i-j)|^2 (about 1.03 K for large K).
    """
    w = np.asarray(weights, dtype=float)
    require(w.ndim == 1 and w.size >= 1 and bool(np.all(w >= 0)) and w.sum() > 0, "weights must be >= 0, not all 0")
    var = float(w @ w)
    for d, rho2 in enumerate(HANN_BIN_CORRELATION[1:], start=1):
        if w.size > d:
            var += 2.0 * rho2 * float(w[:-d] @ w[d:])
    return 2.0 * float(w.sum()) ** 2 / var


@dataclass(frozen=True)
class BinnedPSD:
    """A PSD averaged over log-spaced frequency bins, with its confidence band (see :func:`log_binned_psd`).

    f: (n_bins,) Hz, the weighted mean frequency of each bin's raw frequencies; f_lo, f_hi: the lowest and
    highest raw frequency in it; width: its weight in Hz (the trapezoid weights of its raw frequencies);
    psd, lower, upper: m^2/Hz (any unit squared per Hz: the input's); n_raw: raw frequencies per bin;
    dof: equivalent degrees of freedom of each bin's estimate; confidence: the band's level.
    """

    f: np.ndarray
    f_lo: np.ndarray
    f_hi: np.ndarray
    width: np.ndarray
    psd: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    n_raw: np.ndarray
    dof: np.ndarray
    confidence: float = CONFIDENCE

    def integral(self) -> float:
        """sum(psd * width): the trapezoidal band integral of the raw PSD it was made from, exactly (m^2)."""
        return float(np.sum(self.psd * self.width))


def chi2_band(estimate, dof, confidence: float = CONFIDENCE) -> tuple[np.ndarray, np.ndarray]:
    """(lower, upper) limits of the true mean PSD given an estimate distributed as P chi^2_nu / nu:
    [nu P^ / chi^2_nu((1 + c) / 2), nu P^ / chi^2_nu((1 - c) / 2)] (c the confidence)."""
    from scipy.stats import chi2

    require(0.0 < confidence < 1.0, f"confidence must be in (0, 1), got {confidence}")
    est, nu = np.asarray(estimate, dtype=float), np.asarray(dof, dtype=float)
    tail = 0.5 * (1.0 - confidence)
    return est * nu / chi2.ppf(1.0 - tail, nu), est * nu / chi2.ppf(tail, nu)


def log_binned_psd(f, psd, f_min: float = BAND_MIN_HZ, f_max: float | None = None, *,
                   bins_per_decade: int = 10, n_series=1.0, confidence: float = CONFIDENCE) -> BinnedPSD:
    """A periodogram averaged over log-spaced frequency bins over [f_min, f_max], with its confidence band.

    f, psd: a one-sided PSD (:func:`one_sided_psd`, Hann window; 1-D, e.g. mode-averaged) at uniformly spaced
    frequencies.  The raw frequencies in [f_min, f_max] (the band of :func:`band_integral`) are grouped into
    bins of equal width in log10(f), ``bins_per_decade`` per decade; empty bins are dropped, so at the lowest
    frequencies a bin holds one raw value.  Each bin's value is the mean of its raw values weighted by their
    trapezoid weights (half weight at the band's two ends), so sum(psd * width) is the trapezoidal band
    integral of the raw PSD exactly: the band-integrated WFE does not change (:meth:`BinnedPSD.integral`).

    n_series: how many independent, equally weighted series the PSD is the mean of (the modes of a group), a
    scalar or one value per raw frequency (e.g. (sum P_m)^2 / sum P_m^2 for modes of unequal levels).

    Confidence band: with the series Gaussian and stationary and the spectrum flat over each bin, a bin's
    estimate P^ is distributed as P chi^2_nu / nu, nu = :func:`hann_dof` of its weights (the Hann window
    correlates neighbouring raw values) times the bin's mean n_series; ``lower`` and ``upper`` are
    :func:`chi2_band`: the interval that holds the true mean PSD P of the bin with probability
    ``confidence`` (default 90 %: 5 % below, 5 % above).  A steep spectrum inside a bin and correlations
    between the series make the real scatter differ from this.
    """
    f = np.asarray(f, dtype=float)
    psd = np.asarray(psd, dtype=float)
    require(f.ndim == 1 and psd.shape == f.shape, f"f and psd must be 1-D of equal length, got {f.shape}, {psd.shape}")
    require(int(bins_per_decade) == bins_per_decade and bins_per_decade >= 1,
            f"bins_per_decade must be an integer >= 1, got {bins_per_decade}")
    f_max = float(f[-1]) if f_max is None else float(f_max)
    sel = _band(f, f_min, f_max) & (f > 0.0)
    require(int(sel.sum()) >= 2, f"need >= 2 frequencies in [{f_min:g}, {f_max:g}] Hz to bin")
    fs, ps = f[sel], psd[sel]
    series = np.broadcast_to(np.asarray(n_series, dtype=float), f.shape)[sel]
    require(bool(np.all(series >= 1.0 - 1e-9)), "n_series must be >= 1")
    weights = np.zeros_like(fs)  # trapezoid weights over the band: w @ ps == np.trapezoid(ps, fs)
    dfs = np.diff(fs)
    weights[:-1] += dfs / 2.0
    weights[1:] += dfs / 2.0
    index = np.floor((np.log10(fs) - np.log10(fs[0])) * bins_per_decade + 1e-9).astype(int)
    starts = np.flatnonzero(np.r_[True, np.diff(index) != 0])
    ends = np.r_[starts[1:], fs.size]
    out: dict[str, list[float]] = {k: [] for k in ("f", "f_lo", "f_hi", "width", "psd", "n_raw", "dof")}
    for a, b in zip(starts, ends):
        w = weights[a:b]
        width = float(w.sum())
        out["f"].append(float(w @ fs[a:b]) / width)
        out["f_lo"].append(float(fs[a]))
        out["f_hi"].append(float(fs[b - 1]))
        out["width"].append(width)
        out["psd"].append(float(w @ ps[a:b]) / width)
        out["n_raw"].append(float(b - a))
        out["dof"].append(hann_dof(w) * float(w @ series[a:b]) / width)
    arrays = {k: np.asarray(v) for k, v in out.items()}
    lower, upper = chi2_band(arrays["psd"], arrays["dof"], confidence)
    return BinnedPSD(f=arrays["f"], f_lo=arrays["f_lo"], f_hi=arrays["f_hi"], width=arrays["width"],
                     psd=arrays["psd"], lower=lower, upper=upper, n_raw=arrays["n_raw"].astype(int),
                     dof=arrays["dof"], confidence=confidence)


def effective_series(psds, axis: int = 1) -> np.ndarray:
    """(sum_m P_m)^2 / sum_m P_m^2 along ``axis``: how many equally weighted independent series a mean of
    PSDs of unequal levels is worth (Satterthwaite), per frequency; 1 where every P_m is 0."""
    p = np.asarray(psds, dtype=float)
    s, s2 = p.sum(axis=axis), (p * p).sum(axis=axis)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(s2 > 0, s * s / np.where(s2 > 0, s2, 1.0), 1.0)


@dataclass(frozen=True)
class BinnedRatio:
    """closed / open of two binned PSDs on the same bins (a measured error transfer function |E|^2).

    f: (n_bins,) Hz; ratio, lower, upper: unitless power ratios; confidence: the band's level.
    """

    f: np.ndarray
    ratio: np.ndarray
    lower: np.ndarray
    upper: np.ndarray
    confidence: float = CONFIDENCE


def psd_ratio(closed: BinnedPSD, open_: BinnedPSD) -> BinnedRatio:
    """closed.psd / open_.psd per bin with its confidence band.

    Band: the two estimates taken as independent, P^ = P chi^2_nu / nu each, so (C^ / O^) / (C / O) is
    F(nu_c, nu_o)-distributed and [R^ / F_((1 + c) / 2), R^ / F_((1 - c) / 2)] holds the true ratio of the
    bins' mean PSDs with probability c.  A closed- and an open-loop series driven by the same disturbance
    have positively correlated errors, so for them the real scatter of the ratio is smaller: the band is then
    conservative (wider than the scatter).
    """
    from scipy.stats import f as fisher

    require(closed.f.shape == open_.f.shape and bool(np.allclose(closed.f, open_.f)),
            "closed and open PSDs must be binned on the same frequencies")
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(open_.psd > 0, closed.psd / np.where(open_.psd > 0, open_.psd, 1.0), np.nan)
    tail = 0.5 * (1.0 - closed.confidence)
    hi = fisher.ppf(1.0 - tail, closed.dof, open_.dof)
    lo = fisher.ppf(tail, closed.dof, open_.dof)
    return BinnedRatio(f=closed.f, ratio=ratio, lower=ratio / hi, upper=ratio / lo, confidence=closed.confidence)


def unity_crossing(f, ratio) -> float | None:
    """The 0 dB bandwidth of a rejection curve: the lowest frequency (Hz) where ``ratio`` (a power ratio,
    e.g. |1/(1+L)|^2) rises through 1, interpolated linearly in log f and log ratio between the two points
    that bracket it; None if it never reaches 1 from below (or starts at or above 1 and never dips)."""
    f = np.asarray(f, dtype=float)
    r = np.asarray(ratio, dtype=float)
    ok = np.isfinite(r) & (r > 0) & (f > 0)
    f, r = f[ok], r[ok]
    below = r < 1.0
    idx = np.flatnonzero(below[:-1] & ~below[1:])
    if not idx.size:
        return None
    i = int(idx[0])
    x0, x1, y0, y1 = np.log(f[i]), np.log(f[i + 1]), np.log(r[i]), np.log(r[i + 1])
    return float(np.exp(x0 + (x1 - x0) * (0.0 - y0) / (y1 - y0))) if y1 != y0 else float(f[i])


def peak_ratio(f, ratio) -> tuple[float, float] | None:
    """(frequency Hz, value) of the largest finite value of a power ratio (the peak amplification); None if none."""
    f = np.asarray(f, dtype=float)
    r = np.asarray(ratio, dtype=float)
    ok = np.isfinite(r)
    if not ok.any():
        return None
    i = int(np.flatnonzero(ok)[np.argmax(r[ok])])
    return float(f[i]), float(r[i])
