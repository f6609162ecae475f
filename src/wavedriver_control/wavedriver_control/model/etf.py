"""The modelled error transfer function (ETF) of a leaky-integrator loop, for ``wavedriver analyze`` (no ROS).

``wavedriver_sim`` may not import this package, so the analysis finds this function through the entry-point group
``wavedriver.loop_models`` (this package's setup.py: ``integrator = wavedriver_control.model.etf:integrator_etf``)
and draws it beside the ETF it measures in a bag (closed- over open-loop PSD).

:func:`integrator_etf` evaluates the 1D budget's loop (:mod:`wavedriver_control.model.budget`) at a loop's rate,
latency, gain and leak in two forms:

``sampled``  -- on the loop's own frames: the frame-averaged residual sequence is 1 / (1 + L(z)) times the
    frame-averaged disturbance sequence, L(z) = budget.discrete_loop's leaky integrator with the latency and the
    hold, z = exp(2 pi i f Ts) (exact, no approximation: what a bag's closed/open ratio on the loop's frames
    measures, and the loop of ``loop_defaults.sampled_loop_wfe_pm``); periodic in f with period 1/Ts.
``continuous`` -- the paper's 1D model, |1 / (1 + H_ol)|^2 with H_ol = H_wfs H_lag H_c H_zoh at s = 2 pi i f
    (``budget.rejection_tf``: the unaliased term only), for a series sampled faster than the loop (e.g. the
    100 Hz residual of the 1 Hz tip/tilt/focus loop).

and ``noise``: |L / (1 + L)|^2, the sampled loop's transfer of white sensor noise to the residual; ``filters``: the
sampled loop as polynomials in z^-1 (scipy.signal.lfilter's b, a), 'rejection' 1 / (1 + L) and 'noise' L / (1 + L),
so that on the loop's frames residual = lfilter(*rejection, disturbance) - lfilter(*noise, sensor noise) exactly
(the analysis checks a run against it in the time domain).
"""
from __future__ import annotations

import math

import numpy as np

from wavedriver_control.model.budget import rejection_tf
from wavedriver_sim.errors import require

DESCRIPTION = ("leaky integrator c_k = l c_(k-1) + g m_k with latency and zero-order hold: sampled |1/(1+L(z))|^2 "
               "of budget.discrete_loop on the loop's frames, continuous |1/(1+H_ol)|^2 of budget.rejection_tf")


def sampled_loop(ts: float, tau: float, gain: float, leak: float, f: np.ndarray) -> np.ndarray:
    """budget.discrete_loop's L(z) at z = exp(2 pi i f ts) (complex, unitless): with tau = (n + r) ts,
    L = g / (1 - l z^-1) ((1 - r) z^-(1+n) + r z^-(2+n))."""
    n = int(math.floor(tau / ts + 1e-12))
    r = max(0.0, tau / ts - n)
    z1 = np.exp(-2j * np.pi * np.asarray(f, dtype=float) * ts)
    return gain / (1.0 - leak * z1) * ((1.0 - r) * z1 ** (1 + n) + r * z1 ** (2 + n))


def sampled_filters(ts: float, tau: float, gain: float, leak: float) -> dict[str, tuple[list[float], list[float]]]:
    """The sampled loop's 1 / (1 + L) and L / (1 + L) as (b, a) polynomials in z^-1 (scipy.signal.lfilter):
    1 + L = ((1 - l z^-1) + g ((1 - r) z^-(1+n) + r z^-(2+n))) / (1 - l z^-1)."""
    n = int(math.floor(tau / ts + 1e-12))
    r = max(0.0, tau / ts - n)
    plant = [0.0] * (n + 1) + [gain * (1.0 - r), gain * r]  # g ((1 - r) z^-(1+n) + r z^-(2+n))
    den = list(np.polyadd(np.r_[1.0, -leak, np.zeros(n + 1)][::-1], np.asarray(plant)[::-1])[::-1])
    return {"rejection": ([1.0, -leak], [float(x) for x in den]), "noise": (plant, [float(x) for x in den])}


def integrator_etf(rate_hz: float, latency_s: float, gain: float, leak: float, f) -> dict:
    """The modelled ETF of one loop at frequencies ``f`` (Hz): {'sampled', 'continuous', 'noise': power ratios
    (arrays like f), 'filters': the sampled loop's z-domain filters, 'description': text}.  See the module
    docstring.  InputError for a rate <= 0, a negative latency, gain or leak outside [0, 1]."""
    require(math.isfinite(rate_hz) and rate_hz > 0, f"rate must be > 0 Hz, got {rate_hz}")
    require(math.isfinite(latency_s) and latency_s >= 0, f"latency must be >= 0 s, got {latency_s}")
    require(math.isfinite(gain) and gain >= 0, f"gain must be >= 0, got {gain}")
    require(math.isfinite(leak) and 0 <= leak <= 1, f"leak must be in [0, 1], got {leak}")
    f = np.asarray(f, dtype=float)
    ts = 1.0 / rate_hz
    loop = sampled_loop(ts, latency_s, gain, leak, f)
    with np.errstate(divide="ignore", invalid="ignore"):
        sampled = 1.0 / np.abs(1.0 + loop) ** 2
        noise = np.abs(loop) ** 2 * sampled
        positive = np.where(f > 0, f, 1.0)  # the continuous model has no DC value (H_zoh = 0/0): its limit
        continuous = np.where(f > 0, np.abs(rejection_tf(positive, ts, latency_s, gain, leak)) ** 2,
                              ((1 - leak) / (1 - leak + gain)) ** 2 if leak < 1 or gain > 0 else 1.0)
    return {"sampled": sampled, "continuous": continuous, "noise": noise,
            "filters": sampled_filters(ts, latency_s, gain, leak), "description": DESCRIPTION}
