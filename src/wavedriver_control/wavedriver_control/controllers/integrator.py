"""Leaky integrator c_k = leak * c_{k-1} + gain * m_k, and its optimal gain/leak per mode.

This is the 1D budget's H_c = g / (1 - l z^-1) (z = exp(Ts s)).  Optimisation in the
spirit of Gendron & Lena 1994 (A&A 291, 337, modal control optimisation): per mode,
choose the stable (gain, leak) that minimises the closed-loop residual, either

* on the 1D continuous-time model (:func:`optimize_1d`, delegating to
  ``wavedriver_control.model.budget.optimize``), or
* in the time domain (:func:`optimize_time_domain`), by simulating the loop of
  :mod:`wavedriver_control.model.loop_sim` for every candidate on the same disturbance and
  noise realisation and measuring the residual in the band [f_min, 1/(2 Ts)].

Stability in the time domain is exact: the closed-loop poles and margins of the discrete
loop (plant = the latency-weighted held commands the WFS sees), from ``budget.discrete_stability``.
Candidates with a pole on or outside the unit circle, or with gain / phase margins below
the requested minima (default: the budget's 2.5 and 45 degrees), are refused and reported.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from wavedriver_control.controllers.base import Controller, per_mode
from wavedriver_control.model.budget import GAIN_MARGIN_MIN, GAINS, LEAKS, PHASE_MARGIN_MIN_DEG
from wavedriver_control.model.loop_sim import LoopTiming, simulate
from wavedriver_sim.errors import InputError, require
from wavedriver_sim.physics.conventions import BAND_MIN_HZ


class LeakyIntegrator(Controller):
    """Per-mode leaky integrator; ``gain`` and ``leak`` are scalars or (n_modes,) arrays."""

    kind = "integrator"

    def __init__(self, n_modes: int, gain=0.5, leak=1.0):
        super().__init__(n_modes)
        self.gain = per_mode(gain, self.n_modes, "gain")
        self.leak = per_mode(leak, self.n_modes, "leak")
        require(bool(np.all((self.leak >= 0) & (self.leak <= 1))), f"leak must be in [0, 1], got {leak}")
        require(bool(np.all(self.gain >= 0)), f"gain must be >= 0, got {gain}")
        self._command = np.zeros(self.n_modes)

    def observe(self, measurement):
        m = self._check(measurement)
        self._command = self.leak * self._command + self.gain * m
        return self._command.copy()

    def reset(self):
        self._command = np.zeros(self.n_modes)

    def set_state(self, command) -> None:
        """Make ``command`` the last command (the next is leak * command + gain * m): e.g. the clipped one."""
        self._command = np.array(command, dtype=float).reshape(self.n_modes)

    @property
    def state(self):
        return {"gain": self.gain.copy(), "leak": self.leak.copy(), "command": self._command.copy()}


# --------------------------------------------------------------------------- stability
def stability(gain: float, leak: float, timing: LoopTiming):
    """Exact discrete-loop stability (pole radius, margins) from ``budget.discrete_stability``.

    The budget's discrete loop, (1 - r) z^-(1+n) + r z^-(2+n) for tau = (n + r) Ts, is the same
    plant as :meth:`LoopTiming.plant_weights`.
    """
    import warnings

    from wavedriver_control.model.budget import discrete_stability

    with warnings.catch_warnings():  # python-control evaluates L(z) at the integrator pole z = 1
        warnings.simplefilter("ignore", RuntimeWarning)
        return discrete_stability(timing.frame_period, timing.latency, float(gain), float(leak))


def require_stable(gain, leak, timing: LoopTiming) -> None:
    """Raise InputError unless every mode's (gain, leak) gives a stable discrete loop (poles |z| < 1)."""
    g = np.atleast_1d(np.asarray(gain, dtype=float))
    l_ = np.broadcast_to(np.atleast_1d(np.asarray(leak, dtype=float)), g.shape)
    for i, (gi, li) in enumerate(zip(g, l_)):
        r = stability(gi, li, timing).max_pole_radius
        if r >= 1.0:
            raise InputError(
                f"gain={gi:g}, leak={li:g} (mode {i}) makes the loop unstable: closed-loop pole radius "
                f"{r:.3f} >= 1 for Ts={timing.frame_period} s, latency={timing.latency} s "
                f"(gain must be < {max_stable_gain(timing, li):.3f} at this leak)"
            )


def max_stable_gain(timing: LoopTiming, leak: float = 1.0) -> float:
    """Largest gain whose closed-loop poles are all inside the unit circle, for this leak (bisection)."""
    lo, hi = 0.0, 1.0
    while stability(hi, leak, timing).max_pole_radius < 1.0 and hi < 1e3:
        lo, hi = hi, 2 * hi
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if stability(mid, leak, timing).max_pole_radius < 1.0 else (lo, mid)
    return lo


# --------------------------------------------------------------------------- optimisation
@dataclass
class IntegratorOptimum:
    """Best (gain, leak) per mode and the bookkeeping of refused candidates."""

    gain: np.ndarray  # (n_modes,)
    leak: np.ndarray  # (n_modes,)
    residual_rms: np.ndarray  # (n_modes,) m, in the optimisation band
    candidates: np.ndarray  # (n_cand, 2) (gain, leak) that were simulated
    refused: list  # [(gain, leak, reason)] candidates excluded before simulation
    method: str

    def controller(self) -> LeakyIntegrator:
        return LeakyIntegrator(len(self.gain), gain=self.gain, leak=self.leak)


def _admissible(gains, leaks, timing, min_gain_margin, min_phase_margin_deg):
    ok, refused = [], []
    for g in gains:
        for lk in leaks:
            s = stability(g, lk, timing)
            if s.max_pole_radius >= 1.0:
                refused.append((float(g), float(lk), f"unstable: pole radius {s.max_pole_radius:.3f}"))
            elif s.gain_margin <= min_gain_margin or s.phase_margin_deg <= min_phase_margin_deg:
                refused.append((float(g), float(lk), f"margins GM={s.gain_margin:.2f}, "
                                                     f"PM={s.phase_margin_deg:.1f} deg below the minima"))
            else:
                ok.append((float(g), float(lk)))
    return np.array(ok).reshape(-1, 2), refused


def time_domain_cost(
    candidates: np.ndarray,
    disturbance: np.ndarray,
    timing: LoopTiming,
    noise: np.ndarray,
    *,
    f_min: float = BAND_MIN_HZ,
    f_max: float | None = None,
    settle_frames: int = 100,
    chunk: int = 64,
) -> np.ndarray:
    """Residual rms (n_cand, n_modes) m in [f_min, f_max] for each (gain, leak) candidate.

    All candidates see the same disturbance (n_samples, n_modes) and noise (n_frames, n_modes)
    realisation (common random numbers); candidates x modes are simulated as one vectorised loop.
    """
    d = np.asarray(disturbance, dtype=float)
    n_modes = d.shape[1]
    out = np.empty((len(candidates), n_modes))
    for start in range(0, len(candidates), chunk):
        cand = candidates[start:start + chunk]
        g = np.repeat(cand[:, 0], n_modes)
        lk = np.repeat(cand[:, 1], n_modes)
        ctrl = LeakyIntegrator(len(g), gain=g, leak=lk)
        res = simulate(ctrl, np.tile(d, (1, len(cand))), timing, noise=np.tile(noise, (1, len(cand))),
                       settle_frames=settle_frames)
        rms = res.band_rms(f_min, f_max) if not res.diverged else np.full(len(g), np.inf)
        out[start:start + len(cand)] = rms.reshape(len(cand), n_modes)
    return out


def optimize_time_domain(
    disturbance: np.ndarray,
    timing: LoopTiming = LoopTiming(),
    *,
    noise_rms=0.0,
    rng: np.random.Generator | None = None,
    noise: np.ndarray | None = None,
    gains: np.ndarray | None = None,
    leaks: np.ndarray | None = None,
    min_gain_margin: float = GAIN_MARGIN_MIN,
    min_phase_margin_deg: float = PHASE_MARGIN_MIN_DEG,
    refine: bool = True,
    f_min: float = BAND_MIN_HZ,
    f_max: float | None = None,
    settle_frames: int = 100,
) -> IntegratorOptimum:
    """Per-mode (gain, leak) minimising the simulated residual in [f_min, f_max] (default up to 1/(2 Ts)).

    Grid search over ``gains`` x ``leaks`` (default: the 1D budget's grids), then, if
    ``refine``, a finer 7 x 7 grid around each mode's best point.  Pairs that are unstable
    or violate the margins are refused (listed in ``refused``); if none is admissible an
    InputError is raised.
    """
    d = np.asarray(disturbance, dtype=float)
    require(d.ndim == 2, f"disturbance must be (n_samples, n_modes), got shape {d.shape}")
    n_frames = d.shape[0] // int(timing.subframes)
    if noise is None:
        sigma = np.broadcast_to(np.asarray(noise_rms, dtype=float), (d.shape[1],))
        shape = (n_frames, d.shape[1])
        if np.any(sigma > 0):
            if rng is None:
                raise InputError("a numpy Generator rng is needed to draw measurement noise")
            noise = rng.standard_normal(shape) * sigma
        else:
            noise = np.zeros(shape)
    gains = GAINS if gains is None else np.asarray(gains, dtype=float)
    leaks = LEAKS if leaks is None else np.asarray(leaks, dtype=float)
    cand, refused = _admissible(gains, leaks, timing, min_gain_margin, min_phase_margin_deg)
    if len(cand) == 0:
        raise InputError(
            f"no (gain, leak) candidate is stable with gain margin > {min_gain_margin} and phase margin > "
            f"{min_phase_margin_deg} deg; first refusal: {refused[0] if refused else 'none'}"
        )
    cost = time_domain_cost(cand, d, timing, noise, f_min=f_min, f_max=f_max, settle_frames=settle_frames)
    best = np.argmin(cost, axis=0)
    gain, leak, rms = cand[best, 0].copy(), cand[best, 1].copy(), cost[best, np.arange(d.shape[1])].copy()
    all_cand = [cand]
    if refine:
        dg = (gains.max() - gains.min()) / max(len(gains) - 1, 1)
        for m in range(d.shape[1]):
            g_f = np.clip(gain[m] + np.linspace(-dg, dg, 7), 1e-4, None)
            lk_f = np.clip(1.0 - (1.0 - leak[m]) * np.logspace(-0.5, 0.5, 7), 0.0, 1.0)
            c2, r2 = _admissible(g_f, lk_f, timing, min_gain_margin, min_phase_margin_deg)
            refused += r2
            if len(c2) == 0:
                continue
            cost2 = time_domain_cost(c2, d[:, m:m + 1], timing, noise[:, m:m + 1], f_min=f_min, f_max=f_max,
                                     settle_frames=settle_frames)[:, 0]
            j = int(np.argmin(cost2))
            if cost2[j] < rms[m]:
                gain[m], leak[m], rms[m] = c2[j, 0], c2[j, 1], cost2[j]
            all_cand.append(c2)
    return IntegratorOptimum(gain, leak, rms, np.vstack(all_cand), refused, "time-domain")


def optimize_1d(params, n_modes: int = 1, optimizer: str = "grid") -> IntegratorOptimum:
    """Optimal (gain, leak) of the 1D continuous-time budget, ``budget.optimize(params, optimizer)``.

    ``params`` is a ``budget.BudgetParams``; the same pair is used for all ``n_modes`` (the 1D
    model describes one mode).  ``residual_rms`` is the budget's output WFE converted to m.
    Raises InputError when the budget finds no stable pair.
    """
    from wavedriver_control.model import budget
    res = budget.optimize(params, optimizer)
    if res.gain is None or res.leak is None or res.output_wfe_pm is None:
        raise InputError(f"1D budget ({optimizer}) found no stable (gain, leak): {res.message}")
    g, lk = float(res.gain), float(res.leak)
    return IntegratorOptimum(np.full(n_modes, g), np.full(n_modes, lk), np.full(n_modes, res.output_wfe_pm * 1e-12),
                             np.array([[g, lk]]), [], f"1d-budget:{optimizer}")
