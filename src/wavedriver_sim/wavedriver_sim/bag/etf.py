"""Measured error transfer functions (ETFs) of a run's loops beside their models (no ROS, no plotting).

A loop's measured ETF is the ratio of its closed-loop to its open-loop PSD, both mode-averaged over a mode group
and averaged over log-spaced frequency bins (:func:`wavedriver_sim.physics.psd.log_binned_psd`), with the
confidence band of :func:`~wavedriver_sim.physics.psd.psd_ratio`.  Its model is the rejection |1/(1+L)|^2 of the
loop's controller as the bag recorded it (rate and per-mode gain and leak from the loop's telemetry, latency
``tau_s`` from the scenario), evaluated by a *loop model* found through the entry-point group
:data:`LOOP_MODEL_GROUP` (``wavedriver.loop_models``; wavedriver_control declares the leaky integrator's, the 1D
budget's loop: this package may not import it).  Without a provider the ETFs are measured and shown alone, and
the notes say so.

A provider is ``f(rate_hz, latency_s, gain, leak, f) -> {'sampled', 'continuous', 'noise': arrays like f,
'description': str}``: ``sampled`` the power rejection on the loop's own frames (a series sampled at the loop's
rate), ``continuous`` for a series sampled faster than the loop, ``noise`` the sampled transfer of white sensor
noise to the residual, |L/(1+L)|^2.

For each ETF (:class:`Etf`): the measured ratio and band per bin; the model on a dense log grid; the model
*as measured* per bin (``model_binned``: the bin's open-loop-PSD-weighted mean of the model's closed-loop PSD,
rejection x open + noise transfer x sensor noise, over the open-loop PSD: what the measured ratio estimates);
the 0 dB bandwidth (the lowest frequency where the ratio rises through 1, :func:`unity_crossing`) and the peak
amplification (the largest ratio), each measured and modelled; the measured bandwidth's band (where the band's
limits cross 1); and the fraction of bins whose ``model_binned`` lies inside the measured band.

Where the provider gives the sampled loop's z-domain filters and the bag has the series on the loop's frames, the
model is also checked in the time domain (:func:`time_domain_check`): the closed-loop series predicted from the
recorded open-loop series and what the sensor added to it (its measurement minus the closed-loop series),
closed = R(open) - T(measurement - closed), against the recorded one; and the same with the sensor's photon noise
alone (noisy minus noiseless reconstruction) in place of what it added, whose mismatch is the part of the residual
the sensor's own error (reconstruction, nonlinearity) makes.  The PSD ratio's lowest bins carry the Hann window's
leakage where the closed-loop PSD rises steeply (the estimate's bias, not the loop's); the time-domain check has
none.
"""
from __future__ import annotations

import importlib.metadata
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from wavedriver_sim.physics.psd import (
    CONFIDENCE,
    BinnedPSD,
    BinnedRatio,
    log_binned_psd,
    peak_ratio,
    psd_ratio,
    unity_crossing,
)

LOOP_MODEL_GROUP = "wavedriver.loop_models"
BINS_PER_DECADE = 10
N_MODEL = 300  # points of the dense model curve (log-spaced over the measurement's band)
N_MODEL_FINE = 20_000  # points the model's bandwidth and peak are read on
FORMS = ("sampled", "continuous")


@dataclass(frozen=True)
class LoopModel:
    """An installed loop-model provider: its entry point ('name = module:function') and the function."""

    entry_point: str
    function: Callable[..., dict]


def loop_model(notes: list[str] | None = None) -> LoopModel | None:
    """The first installed provider of :data:`LOOP_MODEL_GROUP` (by name); None (noted) when none is installed."""
    entries = sorted(importlib.metadata.entry_points(group=LOOP_MODEL_GROUP), key=lambda e: e.name)
    for ep in entries:
        try:
            return LoopModel(f"{ep.name} = {ep.value}", ep.load())
        except Exception as exc:  # a broken provider is a note, the measured ETFs still come
            if notes is not None:
                notes.append(f"loop model {ep.value} could not be loaded: {type(exc).__name__}: {exc}")
    if notes is not None and not entries:
        notes.append(f"no loop model installed (entry-point group {LOOP_MODEL_GROUP}, declared by wavedriver_control): "
                     "the ETFs are measured only, without their model")
    return None


@dataclass(frozen=True)
class Controller:
    """A loop's controller as the bag recorded it: rate (Hz), latency (s), gain and leak (the median over the
    group's modes; None when not an integrator), its type, where they come from."""

    name: str
    rate_hz: float
    latency_s: float
    gain: float | None
    leak: float | None
    kind: str = "integrator"
    source: str = ""

    def to_json_dict(self) -> dict[str, Any]:
        return {"name": self.name, "rate_hz": self.rate_hz, "latency_s": self.latency_s, "gain": self.gain,
                "leak": self.leak, "controller": self.kind, "source": self.source}


def telemetry_controller(name: str, telemetry, columns: slice, rate_hz: float, latency_s: float,
                         notes: list[str]) -> Controller | None:
    """The controller of ``columns`` of a loop's telemetry (a :class:`wavedriver_sim.bag.read.Telemetry`): from
    its first window with gains and leaks for those columns; a later change, or gains that differ between the
    modes, are noted (the median is used).  None (noted) when no window has them."""
    first = None
    for i in range(telemetry.n_windows):
        g, lk = telemetry.gain[i], telemetry.leak[i]
        if telemetry.controller[i] == "integrator" and g.size >= columns.stop and lk.size >= columns.stop:
            first = i
            break
    if first is None:
        kinds = sorted(set(telemetry.controller))
        notes.append(f"{name}: {telemetry.topic} has no integrator gain and leak for its modes (controller "
                     f"{', '.join(kinds) or 'none'}): no model")
        return None
    g, lk = telemetry.gain[first][columns], telemetry.leak[first][columns]
    if np.ptp(g) > 1e-9 or np.ptp(lk) > 1e-9:
        notes.append(f"{name}: the gains ({g.min():.4g}..{g.max():.4g}) or leaks ({lk.min():.4g}..{lk.max():.4g}) "
                     "differ between the modes: the model uses their medians")
    for i in range(first + 1, telemetry.n_windows):
        gi, li = telemetry.gain[i], telemetry.leak[i]
        if (telemetry.controller[i] != "integrator" or gi.size < columns.stop or li.size < columns.stop
                or not (np.array_equal(gi[columns], g) and np.array_equal(li[columns], lk))):
            notes.append(f"{name}: the controller changed at {telemetry.stamp[i]:.4g} s (telemetry window "
                         f"{i}): the model is the first window's")
            break
    return Controller(name=name, rate_hz=float(rate_hz), latency_s=float(latency_s), gain=float(np.median(g)),
                      leak=float(np.median(lk)), source=f"{telemetry.topic} window {first} "
                      f"(t = {telemetry.stamp[first]:.4g} s), tau_s from the scenario")


def integrator_fit(commands: np.ndarray, inputs: np.ndarray, gain: float, leak: float) -> float:
    """How well c_k = leak c_(k-1) + gain x_k explains ``commands`` (n, m) of consecutive frames from ``inputs``
    (n, m): the rms of the mismatch over the rms of the commands, from the second frame on (0: exactly); inf for
    an all-zero command series."""
    c = np.asarray(commands, dtype=float)
    x = np.asarray(inputs, dtype=float)
    norm = float(np.linalg.norm(c[1:]))
    return float(np.linalg.norm(c[1:] - leak * c[:-1] - gain * x[1:])) / norm if norm > 0 else float("inf")


@dataclass
class Etf:
    """One loop's ETF over one mode group, measured and modelled (see the module docstring).

    Frequencies in Hz, PSDs in m^2/Hz, ratios unitless (power).  ``form``: which model form applies
    ('sampled': the measurement is on the loop's frames; 'continuous': sampled faster than the loop).
    ``extra``: other measured ratios shown beside it (label -> BinnedRatio).
    """

    loop: str
    group: str
    title: str
    closed_label: str
    open_label: str
    sample_rate_hz: float
    n_modes: int
    closed: BinnedPSD
    open: BinnedPSD
    measured: BinnedRatio
    controller: Controller | None = None
    form: str | None = None
    model_name: str | None = None
    model_f: np.ndarray | None = None
    model: np.ndarray | None = None
    model_binned: np.ndarray | None = None
    noise_psd: float | None = None  # the flat sensor-noise PSD (m^2/Hz per mode) in model_binned, if any
    time_domain: dict[str, Any] | None = None  # :func:`time_domain_check`
    model_bandwidth_fine: float | None = None  # the model's bandwidth and peak on N_MODEL_FINE points
    model_peak_fine: tuple[float, float] | None = None
    extra: dict[str, BinnedRatio] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)

    @property
    def measured_bandwidth_hz(self) -> float | None:
        return unity_crossing(self.measured.f, self.measured.ratio)

    @property
    def measured_bandwidth_band_hz(self) -> tuple[float | None, float | None]:
        """(where the band's upper limit crosses 1, where its lower limit does): the measured bandwidth's range."""
        return unity_crossing(self.measured.f, self.measured.upper), unity_crossing(self.measured.f,
                                                                                    self.measured.lower)

    @property
    def model_bandwidth_hz(self) -> float | None:
        if self.model_bandwidth_fine is not None:
            return self.model_bandwidth_fine
        return None if self.model is None or self.model_f is None else unity_crossing(self.model_f, self.model)

    @property
    def measured_peak(self) -> tuple[float, float] | None:
        return peak_ratio(self.measured.f, self.measured.ratio)

    @property
    def model_peak(self) -> tuple[float, float] | None:
        if self.model_peak_fine is not None:
            return self.model_peak_fine
        return None if self.model is None or self.model_f is None else peak_ratio(self.model_f, self.model)

    @property
    def model_binned_peak(self) -> tuple[float, float] | None:
        return None if self.model_binned is None else peak_ratio(self.measured.f, self.model_binned)

    @property
    def within_band(self) -> float | None:
        """Fraction of the bins whose model (as measured) lies inside the measured ratio's band."""
        if self.model_binned is None:
            return None
        ok = np.isfinite(self.measured.ratio) & np.isfinite(self.model_binned)
        inside = (self.model_binned >= self.measured.lower) & (self.model_binned <= self.measured.upper)
        return float(np.mean(inside[ok])) if ok.any() else None

    @property
    def outside_band_hz(self) -> np.ndarray | None:
        """The bins' frequencies (Hz) whose model (as measured) lies outside the measured band."""
        if self.model_binned is None:
            return None
        out = (self.model_binned < self.measured.lower) | (self.model_binned > self.measured.upper)
        return self.measured.f[out & np.isfinite(self.model_binned)]

    def to_json_dict(self, digits: int = 6, curves: bool = True) -> dict[str, Any]:
        """JSON-ready: both curves (measured with its band, model dense and per bin; left out without ``curves``),
        both bandwidths and peaks (peaks also in dB: 10 log10 of the power ratio)."""
        def arr(x):
            if not curves:
                return None
            return None if x is None else [_round(v, digits) for v in np.asarray(x, dtype=float)]

        def peak(p):
            return None if p is None else {"f_hz": p[0], "ratio": p[1], "db": 10.0 * float(np.log10(p[1]))
                                           if p[1] > 0 else None}
        lo, hi = self.measured_bandwidth_band_hz
        return {
            "loop": self.loop, "group": self.group, "title": self.title,
            "closed": self.closed_label, "open": self.open_label, "sample_rate_hz": self.sample_rate_hz,
            "n_modes": self.n_modes, "controller": None if self.controller is None else self.controller.to_json_dict(),
            "model_form": self.form, "model": self.model_name,
            "confidence": self.measured.confidence, "bins_per_decade": BINS_PER_DECADE,
            "measured": {"f_hz": arr(self.measured.f), "ratio": arr(self.measured.ratio),
                         "lower": arr(self.measured.lower), "upper": arr(self.measured.upper),
                         "bandwidth_hz": self.measured_bandwidth_hz,
                         "bandwidth_band_hz": [lo, hi], "peak": peak(self.measured_peak)},
            "modelled": None if self.model is None else {
                "f_hz": arr(self.model_f), "ratio": arr(self.model), "binned_ratio": arr(self.model_binned),
                "bandwidth_hz": self.model_bandwidth_hz, "peak": peak(self.model_peak),
                "binned_peak": peak(self.model_binned_peak),
                "noise_psd_pm2_per_hz": None if self.noise_psd is None else self.noise_psd * 1e24,
                "fraction_of_bins_within_band": self.within_band,
                "bins_outside_band_hz": arr(self.outside_band_hz), "time_domain": self.time_domain},
            "extra": {k: {"f_hz": arr(v.f), "ratio": arr(v.ratio), "lower": arr(v.lower), "upper": arr(v.upper),
                          "bandwidth_hz": unity_crossing(v.f, v.ratio), "peak": peak(peak_ratio(v.f, v.ratio))}
                      for k, v in self.extra.items()},
            "notes": list(self.notes),
        }


def _round(v: float, digits: int) -> float | None:
    if not np.isfinite(v):
        return None
    return float(f"{v:.{digits}g}")


TIME_DOMAIN_SETTLE = 0.1  # fraction of the frames left out of the time-domain check (a start from another state)


def time_domain_check(filters: dict, closed: np.ndarray, open_: np.ndarray, measurement: np.ndarray,
                      photon_noise: np.ndarray | None = None) -> dict[str, Any]:
    """The sampled model against a run's series on the loop's frames (n, m), in the time domain.

    filters: the provider's {'rejection': (b, a), 'noise': (b, a)} (R = 1/(1+L), T = L/(1+L) in z^-1);
    measurement: what the loop's sensor reported (closed + what the sensor added); photon_noise: its noisy minus
    noiseless reconstruction.  Returns the rms of (closed - prediction) over the rms of closed, after the first
    TIME_DOMAIN_SETTLE of the frames (the loop and the filter may start from different states), for the
    prediction R(open) - T(measurement - closed) ('loop_mismatch': the loop's dynamics against the model) and,
    with photon_noise, R(open) - T(photon_noise) ('photon_noise_only_mismatch': the sensor's error beyond its
    photon noise, as it reaches the residual); and the sensor's added error beyond photon noise over the rms of
    closed ('sensor_error_beyond_noise').
    """
    from scipy.signal import lfilter

    closed, open_, measurement = (np.asarray(x, dtype=float) for x in (closed, open_, measurement))
    start = int(TIME_DOMAIN_SETTLE * closed.shape[0])
    rejected = lfilter(*filters["rejection"], open_, axis=0)
    norm = float(np.sqrt(np.mean(closed[start:] ** 2)))

    def mismatch(added: np.ndarray) -> float | None:
        pred = rejected - lfilter(*filters["noise"], added, axis=0)
        return float(np.sqrt(np.mean((closed[start:] - pred[start:]) ** 2))) / norm if norm > 0 else None

    out: dict[str, Any] = {"frames": int(closed.shape[0] - start), "settle_frames": start,
                           "loop_mismatch": mismatch(measurement - closed),
                           "definition": "rms(closed - prediction) / rms(closed) on the loop's frames; prediction "
                                         "R(open) - T(sensor's addition), R = 1/(1+L), T = L/(1+L) of the model"}
    if photon_noise is not None:
        pn = np.asarray(photon_noise, dtype=float)
        out["photon_noise_only_mismatch"] = mismatch(pn)
        beyond = measurement - closed - pn
        out["sensor_error_beyond_noise"] = float(np.sqrt(np.mean(beyond[start:] ** 2))) / norm if norm > 0 else None
    return out


def binned_pair(f: np.ndarray, closed_psd: np.ndarray, open_psd: np.ndarray, f_min: float, f_max: float,
                closed_series=1.0, open_series=1.0) -> tuple[BinnedPSD, BinnedPSD]:
    """The closed- and open-loop PSDs binned on the same log bins (BINS_PER_DECADE)."""
    return (log_binned_psd(f, closed_psd, f_min, f_max, bins_per_decade=BINS_PER_DECADE, n_series=closed_series),
            log_binned_psd(f, open_psd, f_min, f_max, bins_per_decade=BINS_PER_DECADE, n_series=open_series))


def measure_etf(loop: str, group: str, title: str, f: np.ndarray, closed_psd: np.ndarray, open_psd: np.ndarray,
                f_min: float, f_max: float, *, sample_rate_hz: float, n_modes: int, closed_label: str,
                open_label: str, closed_series=1.0, open_series=1.0, controller: Controller | None = None,
                form: str | None = None, model: LoopModel | None = None, noise_psd: float | None = None,
                notes: list[str] | None = None, series: tuple | None = None) -> Etf:
    """The measured ETF of one loop and group from its mode-averaged raw PSDs (f, closed_psd, open_psd over
    [f_min, f_max]) and, with a ``controller``, a ``form`` and a ``model``, the model beside it.

    noise_psd: the flat sensor-noise PSD per mode (m^2/Hz) the loop feeds back (its WFS's sigma_n^2 over the
    band), added to the model-as-measured through the provider's 'noise' transfer ('sampled' form only).
    series: (closed, open, measurement, photon noise or None), (n, m) each on the loop's frames, for
    :func:`time_domain_check` ('sampled' form, with a provider that gives 'filters').
    """
    f = np.asarray(f, dtype=float)
    closed_b, open_b = binned_pair(f, closed_psd, open_psd, f_min, f_max, closed_series, open_series)
    etf = Etf(loop=loop, group=group, title=title, closed_label=closed_label, open_label=open_label,
              sample_rate_hz=sample_rate_hz, n_modes=n_modes, closed=closed_b, open=open_b,
              measured=psd_ratio(closed_b, open_b), controller=controller, form=form, notes=list(notes or []))
    if controller is None or model is None or form is None or controller.gain is None or controller.leak is None:
        return etf
    if form not in FORMS:
        raise ValueError(f"model form must be one of {FORMS}, got {form!r}")
    dense = np.logspace(np.log10(f_min), np.log10(f_max), N_MODEL)
    args = (controller.rate_hz, controller.latency_s, controller.gain, controller.leak)
    curve = model.function(*args, dense)
    sel = (f >= f_min * (1 - 1e-9)) & (f <= f_max * (1 + 1e-9)) & (f > 0)
    fs, op = f[sel], np.asarray(open_psd, dtype=float)[sel]
    raw = model.function(*args, fs)
    expected = np.asarray(raw[form], dtype=float) * op
    if noise_psd is not None and form == "sampled":
        expected = expected + np.asarray(raw["noise"], dtype=float) * noise_psd
        etf.noise_psd = float(noise_psd)
    # the same bins and trapezoid weights as the measurement: the model's closed-loop PSD binned over the open one
    expected_b = log_binned_psd(fs, expected, f_min, f_max, bins_per_decade=BINS_PER_DECADE).psd
    with np.errstate(divide="ignore", invalid="ignore"):
        etf.model_binned = np.where(open_b.psd > 0, expected_b / np.where(open_b.psd > 0, open_b.psd, 1.0), np.nan)
    etf.model_f, etf.model = dense, np.asarray(curve[form], dtype=float)
    fine = np.logspace(np.log10(f_min), np.log10(f_max), N_MODEL_FINE)
    fine_curve = np.asarray(model.function(*args, fine)[form], dtype=float)
    etf.model_bandwidth_fine, etf.model_peak_fine = unity_crossing(fine, fine_curve), peak_ratio(fine, fine_curve)
    if series is not None and form == "sampled" and "filters" in curve:
        etf.time_domain = time_domain_check(curve["filters"], *series)
    out = etf.outside_band_hz
    if out is not None and out.size:
        n_raw = closed_b.n_raw[np.isin(closed_b.f, out)]
        etf.notes.append(f"model outside the measured band in {out.size} of {closed_b.f.size} bins, at "
                         + ", ".join(f"{f:.3g} Hz ({n} raw frequenc{'y' if n == 1 else 'ies'})"
                                     for f, n in zip(out, n_raw))
                         + ("; bins this narrow where the ratio rises steeply carry the Hann window's leakage (a bias "
                            "of the estimate; the time-domain check has none)" if n_raw.max() <= 3 else ""))
    etf.model_name = f"{model.entry_point}: {curve.get('description', '')} ({form} form)"
    return etf


__all__ = ["CONFIDENCE", "LOOP_MODEL_GROUP", "Controller", "Etf", "LoopModel", "binned_pair", "integrator_fit",
           "loop_model", "measure_etf", "telemetry_controller", "time_domain_check"]
