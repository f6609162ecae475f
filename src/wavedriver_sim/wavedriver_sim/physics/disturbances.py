"""Temporal wavefront disturbances: seeded per-mode time series with a broken power-law PSD.

Units: time in s, frequency in Hz, modal coefficients in m rms (rms-normalised modes),
PSDs in m^2/Hz (one-sided).

PSD shapes (``psd_shape``), both unnormalised:

* ``form="gui"``: P(f) = (f^2 + f0^2)^alpha, as evaluated by the reference code of the paper
  (LLNL/hwo1dGUI, ``(freq**2+f0**2)**pl``).  The exponent is alpha itself, so above the break
  the PSD falls as f^(2 alpha) (alpha = -2 gives f^-4).
* ``form="knee"``: P(f) = 1 / (1 + (f/f0)^(-alpha)), a knee (Lorentzian-like) broken power law,
  flat below f0 and falling as f^alpha above it (alpha = -2 gives f^-2).  The paper's appendix
  says the GUI's "OL dynamic" PSD is "the broken power law that is equation 2 in Douglas et al.
  2019" (AJ 157, 36; arXiv:1811.05309).  We could NOT read the text of that equation: the
  public copy we could search shows only its symbol list, naming alpha "power law index of the
  disturbance PSD" and tau "inverse of the disturbance PSD knee frequency [minutes]".  The knee
  form here is our reading of those symbols (f0 = 1/tau), unconfirmed; it is exposed as a
  separate named option because it does not equal the GUI's form.
* f0 = 0 gives a pure power law: f^(2 alpha) ("gui") or f^alpha ("knee"); the f = 0 bin is
  set to zero.

Synthesis (``generate_modal_series``): FFT synthesis of a stationary Gaussian series.  Each
positive-frequency bin f_k = k/(N dt) gets an independent complex Gaussian amplitude whose
variance equals P(f_k) df (df = 1/(N dt)); the DC bin is zero; the Nyquist bin (even N) is real.
An inverse real FFT gives the series: O(N log N), all modes in one call.  The power in bins
below f_min or above f_max follows the same shape but is not part of the normalisation.

Normalisation (``normalise=``):

* ``"realisation"`` (default): every mode of every realisation is scaled so that its
  periodogram power summed over the bins in [f_min, f_max] (i.e. its band-limited variance)
  equals wfe_rms^2 exactly.  This is what "normalised to an input WFE" means for one
  simulated series, as in the paper's WFS simulations.
* ``"expectation"``: the PSD amplitude is set so that the *expected* band-limited variance
  (sum of P(f_k) df over the bins in band) equals wfe_rms^2; each realisation then scatters
  around it (chi-square with ~2 x bins-in-band degrees of freedom, dominated by the few
  lowest bins for steep spectra).

Both normalise with the discrete sum over the synthesis bins, not with a continuous integral.
The reference GUI instead normalises a continuous PSD with a trapezoidal integral on 1000
log-spaced points over [1/600 s, 5 Hz]; ``target_psd`` gives that continuous curve for
plotting and comparison (computed here with an accurate quadrature, method stated there).
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from wavedriver_sim.errors import InputError, require
from wavedriver_sim.physics.conventions import BAND_MIN_HZ

# Series shorter than this go through numpy's inverse FFT on one core, longer ones through scipy.fft's on every
# core: the same pocketfft, bitwise the same result; importing scipy.fft costs about 0.3 s of a node's start-up,
# which its second core wins back only from about 2e5 samples on (docs/decisions.md).
THREADED_FFT_MIN_SAMPLES = 200_000

PSD_FORMS = ("gui", "knee")
NORMALISATIONS = ("realisation", "expectation")


def _check_shape_params(f0, alpha, form: str) -> tuple[np.ndarray, np.ndarray]:
    require(form in PSD_FORMS, f"form must be one of {PSD_FORMS}, got {form!r}")
    f0 = np.asarray(f0, dtype=float)
    alpha = np.asarray(alpha, dtype=float)
    require(bool(np.all(np.isfinite(f0))) and bool(np.all(f0 >= 0.0)),
            f"f0 must be finite and >= 0 Hz, got {f0}")
    require(bool(np.all(np.isfinite(alpha))) and bool(np.all(alpha < 0.0)),
            f"alpha must be finite and < 0 (a falling PSD), got {alpha}")
    return f0, alpha


def psd_shape(f, f0, alpha, form: str = "gui") -> np.ndarray:
    """Unnormalised PSD shape at frequencies ``f`` (Hz); broadcasts f against f0, alpha.

    "gui": (f^2 + f0^2)^alpha.  "knee": 1 / (1 + (f/f0)^(-alpha)); f0 = 0 gives f^alpha.
    Where the shape diverges (f = 0 with f0 = 0) the value is 0 (no DC power).
    """
    f0, alpha = _check_shape_params(f0, alpha, form)
    f = np.asarray(f, dtype=float)
    require(bool(np.all(f >= 0.0)), "f must be >= 0 Hz")
    f, f0, alpha = np.broadcast_arrays(f, f0, alpha)
    out = np.zeros(f.shape)
    if form == "gui":
        base = f * f + f0 * f0
        ok = base > 0.0
        out[ok] = base[ok] ** alpha[ok]
    else:
        pure = f0 == 0.0
        ok = pure & (f > 0.0)
        out[ok] = f[ok] ** alpha[ok]
        knee = ~pure
        out[knee] = 1.0 / (1.0 + (f[knee] / f0[knee]) ** (-alpha[knee]))
    return out


def _count(name: str, value, minimum: int) -> int:
    """An integer count >= minimum, or InputError naming the parameter."""
    ok = isinstance(value, (int, np.integer)) and not isinstance(value, bool) and value >= minimum
    require(ok, f"{name} must be an integer >= {minimum}, got {value!r}")
    return int(value)


def _band_mask(f: np.ndarray, f_min: float, f_max: float) -> np.ndarray:
    """Bins with f_min <= f <= f_max, with a relative tolerance so 1/600 matches k/(N dt)."""
    tol = 1e-9 * max(f_max, 1e-300)
    return (f >= f_min - tol) & (f <= f_max + tol)


def target_psd(f, wfe_rms, f0, alpha, *, form: str = "gui", f_min: float = BAND_MIN_HZ,
               f_max: float = 5.0) -> np.ndarray:
    """Continuous PSD (m^2/Hz) at ``f`` whose integral over [f_min, f_max] equals wfe_rms^2.

    The integral of the shape is computed with scipy.integrate.quad on log f (an accurate
    integral, not the reference GUI's 1000-point log-grid trapezoid; the two differ by < 0.05 %
    over the GUI's slider ranges).  Scalar f0, alpha, wfe_rms.
    """
    _check_shape_params(f0, alpha, form)
    require(np.isscalar(f0) and np.isscalar(alpha) and np.isscalar(wfe_rms),
            "target_psd takes scalar f0, alpha and wfe_rms")
    require(np.isfinite(wfe_rms) and wfe_rms >= 0.0, f"wfe_rms must be >= 0 m, got {wfe_rms}")
    require(0.0 < f_min < f_max, f"need 0 < f_min < f_max, got f_min={f_min}, f_max={f_max}")

    def integrand(u: float) -> float:  # u = ln f, df = f du
        fu = np.exp(u)
        return float(psd_shape(fu, f0, alpha, form)) * fu

    from scipy import integrate  # here, not at module level: every node imports psd_shape, few integrate

    breaks = [np.log(f0)] if f_min < f0 < f_max else None
    area, _ = integrate.quad(integrand, np.log(f_min), np.log(f_max), points=breaks, limit=200,
                             epsrel=1e-10)
    return wfe_rms**2 * psd_shape(f, f0, alpha, form) / area


def generate_modal_series(n_modes: int, n_samples: int, dt: float, wfe_rms, f0, alpha, *,
                          form: str = "gui", f_min: float = BAND_MIN_HZ,
                          f_max: float | None = None, rng: np.random.Generator,
                          normalise: str = "realisation") -> np.ndarray:
    """Gaussian modal time series (n_samples, n_modes) in m with a broken power-law PSD.

    dt: sample interval (s), e.g. 0.01 s for 10 subframes per 0.1 s frame.
    wfe_rms, f0, alpha: scalars or arrays of length n_modes.  Each mode's band-limited
    variance over [f_min, f_max] (f_max default: Nyquist 1/(2 dt)) equals wfe_rms^2, exactly
    per realisation or in expectation (see module docstring).  rng: seeded numpy Generator.
    """
    require(isinstance(rng, np.random.Generator), "rng must be a numpy.random.Generator")
    n_modes, n_samples = _count("n_modes", n_modes, 1), _count("n_samples", n_samples, 2)
    require(np.isfinite(dt) and dt > 0.0, f"dt must be > 0 s, got {dt}")
    require(normalise in NORMALISATIONS, f"normalise must be one of {NORMALISATIONS}, got {normalise!r}")
    nyquist = 0.5 / dt
    f_max = nyquist if f_max is None else float(f_max)
    require(np.isfinite(f_min) and f_min >= 0.0, f"f_min must be >= 0 Hz, got {f_min}")
    require(f_min < f_max <= nyquist * (1 + 1e-12),
            f"f_max must be in (f_min, Nyquist={nyquist:g} Hz], got {f_max}")
    f0, alpha = _check_shape_params(f0, alpha, form)
    wfe = np.asarray(wfe_rms, dtype=float)
    require(bool(np.all(np.isfinite(wfe))) and bool(np.all(wfe >= 0.0)),
            f"wfe_rms must be >= 0 m, got {wfe_rms}")
    try:
        wfe, f0, alpha = (np.broadcast_to(a, (n_modes,)) for a in (wfe, f0, alpha))
    except ValueError as exc:
        raise InputError(f"wfe_rms, f0, alpha must be scalars or length n_modes={n_modes}") from exc

    f = np.fft.rfftfreq(n_samples, dt)
    df = 1.0 / (n_samples * dt)
    band = _band_mask(f, f_min, f_max)
    band[0] = False  # DC carries no power
    require(bool(band.any()), f"no frequency bin of spacing {df:g} Hz lies in [{f_min:g}, {f_max:g}] Hz; "
            "lengthen the series (n_samples) or widen the band")

    # Variance each one-sided bin contributes: interior bins count twice in the full spectrum.
    nyq_bin = n_samples % 2 == 0
    weight = np.full(f.size, 2.0)
    weight[0] = 1.0
    if nyq_bin:
        weight[-1] = 1.0
    # Frequency on axis 0 so the inverse FFT writes (n_samples, n_modes) contiguously.
    if np.all(f0 == f0[0]) and np.all(alpha == alpha[0]):  # one shape for all modes
        shape = psd_shape(f, f0[0], alpha[0], form)[:, None]  # (n_bins, 1)
    else:
        shape = psd_shape(f[:, None], f0[None, :], alpha[None, :], form)  # (n_bins, n_modes)
    shape[0] = 0.0
    # E|X_k|^2 = n^2 P_k df / weight_k  so that  sum_k weight_k |X_k|^2 / n^2 = sum_k P_k df.
    amp = n_samples * np.sqrt(shape * (df / weight[:, None]))
    # Independent N(0, 1/2) real and imaginary parts (interleaved normals viewed as complex).
    spec = rng.standard_normal((f.size, 2 * n_modes)).view(np.complex128)
    spec *= np.sqrt(0.5)
    if nyq_bin:
        spec[-1] = spec[-1].real * np.sqrt(2.0)
    spec *= amp
    if normalise == "realisation":
        sb = spec[band]
        power = ((sb.real**2 + sb.imag**2) * weight[band, None]).sum(axis=0) / n_samples**2
    else:
        power = np.broadcast_to((shape[band] * df).sum(axis=0), (n_modes,))
    scale = np.divide(wfe, np.sqrt(power), out=np.zeros(n_modes), where=power > 0.0)
    spec *= scale[None, :]
    if n_samples < THREADED_FFT_MIN_SAMPLES:
        return np.fft.irfft(spec, n=n_samples, axis=0)
    from scipy import fft  # here, not at module level (see target_psd)

    return fft.irfft(spec, n=n_samples, axis=0, workers=-1)  # one transform per mode, on every core


def frame_average(series, subframes: int) -> np.ndarray:
    """Mean over consecutive groups of ``subframes`` samples: (n_frames, n_modes).

    ``series`` is (n_samples, n_modes) (or 1-D); n_samples must be a multiple of subframes.  The means are
    double precision whatever the series' (a float32 series is not copied to float64 first).
    """
    _count("subframes", subframes, 1)
    x = np.asarray(series)
    squeeze = x.ndim == 1
    x = x[:, None] if squeeze else x
    require(x.ndim == 2, f"series must be (n_samples, n_modes), got shape {x.shape}")
    require(x.shape[0] % subframes == 0 and x.shape[0] > 0,
            f"series length {x.shape[0]} must be a positive multiple of subframes={subframes}")
    out = x.reshape(x.shape[0] // subframes, subframes, x.shape[1]).mean(axis=1, dtype=float)
    return out[:, 0] if squeeze else out


@dataclass(frozen=True)
class VibrationLine:
    """A sinusoidal structural line: frequency (Hz) and amplitude (m rms, = peak / sqrt 2)."""

    freq_hz: float
    amplitude_rms_m: float


def deterministic_components(n_samples: int, dt: float, n_modes: int, *, static_m=0.0,
                             lines: Sequence[VibrationLine] = (), drift_m_per_s=0.0,
                             rng: np.random.Generator | None = None) -> np.ndarray:
    """Static offset + vibration lines + linear drift, (n_samples, n_modes) in m.

    static_m: constant per mode (m; scalar or length n_modes).  lines: applied to every mode,
    each with a phase drawn uniformly per mode from ``rng`` (all phases 0 if rng is None).
    drift_m_per_s: drift rate per mode (m/s), x = rate * t with t = 0 at the first sample.
    Line frequencies must lie in (0, Nyquist) so the sampled series is not aliased.
    """
    n_samples, n_modes = _count("n_samples", n_samples, 1), _count("n_modes", n_modes, 1)
    require(np.isfinite(dt) and dt > 0.0, f"dt must be > 0 s, got {dt}")
    t = np.arange(n_samples) * dt
    try:
        static = np.broadcast_to(np.asarray(static_m, dtype=float), (n_modes,))
        drift = np.broadcast_to(np.asarray(drift_m_per_s, dtype=float), (n_modes,))
    except ValueError as exc:
        raise InputError(f"static_m and drift_m_per_s must be scalars or length n_modes={n_modes}") from exc
    require(bool(np.all(np.isfinite(static))), "static_m must be finite")
    require(bool(np.all(np.isfinite(drift))), "drift_m_per_s must be finite")
    out = static[None, :] + t[:, None] * drift[None, :]
    nyquist = 0.5 / dt
    for line in lines:
        require(0.0 < line.freq_hz < nyquist,
                f"vibration line freq_hz must be in (0, Nyquist={nyquist:g}) Hz, got {line.freq_hz}")
        require(np.isfinite(line.amplitude_rms_m) and line.amplitude_rms_m >= 0.0,
                f"vibration line amplitude_rms_m must be >= 0 m, got {line.amplitude_rms_m}")
        phase = rng.uniform(0.0, 2 * np.pi, n_modes) if rng is not None else np.zeros(n_modes)
        out += np.sqrt(2.0) * line.amplitude_rms_m * np.sin(2 * np.pi * line.freq_hz * t[:, None] + phase[None, :])
    return out
