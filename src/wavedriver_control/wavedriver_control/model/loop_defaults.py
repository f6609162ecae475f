"""Default gain and leak of the graph's loops: the 1D optimum for each loop's own rate, input and noise.

Each loop is a leaky integrator on its modes, designed with the 1D budget's inputs
(:mod:`wavedriver_control.model.budget`: one mode, Ts, tau, the (f^2 + f0^2)^alpha input of wfe_in, white
sensor noise) for

- its frame period Ts (1/rate) and the run's latency tau;
- its input: the telescope's disturbance of its modes, ``wfe_in`` pm rms per mode over
  [1/600 s, band_max] (``wavedriver_sim.physics.disturbances.target_psd``);
- its sensor noise: white, sigma pm rms per mode per frame (one-sided PSD 2 sigma^2 Ts pm^2/Hz).

Two evaluations of a (gain, leak) pair:

``budget`` -- the paper's continuous model, ``budget.optimize(..., 'refine')`` (:func:`loop_optimum`).
  Its input is normalised over its own grid up to min(5 Hz, Nyquist), so it is given the part of
  the PSD on that grid (:func:`model_wfe_in_pm`); the noise as the magnitude at which its noise
  constant has the level 2 sigma^2 Ts (:func:`model_mv`).  It integrates up to Nyquist only,
  puts the noise through the rejection |1/(1+L)|^2 and its H_wfs H_zoh keeps only the unaliased term.
``sampled`` -- the same inputs on the loop's own frames, exactly (:func:`sampled_loop_wfe_pm`):
  the input is the frame-averaged disturbance sequence (the continuous PSD times sinc^2(f Ts),
  folded into [0, Nyquist]), the loop is ``budget.discrete_loop``'s L(z) (leaky integrator,
  latency, hold), the residual PSD is |1/(1+L)|^2 S_in + |L/(1+L)|^2 S_noise, and open loop is
  S_in: what the loop's own error (the M1 error, the LGS/PL frames) shows closed and open.

The defaults (:data:`NODE_DEFAULTS`) are the ``sampled`` optimum (:func:`sampled_optimum`): the pair
with the lowest sampled closed-loop WFE whose exact discrete loop is stable with the budget's
margins (``budget.discrete_stability``: gain margin > 2.5, phase margin > 45 deg).  The two
evaluations agree where the loop's Nyquist frequency is well above f0 (M1 at 10 Hz, HBDM at
100 Hz); at the 1 Hz tip/tilt/focus loop (Nyquist 0.5 Hz < f0 = 2 Hz) the frame averages are
nearly uncorrelated, and the budget's optimum (g 0.30, l 0) makes the sampled loop amplify.

Loops (scenario 'default'): the M1 metrology loop (segment modes at m1_rate_hz, metrology
noise), the HBDM segment loop (hbdm_rate_hz, LGS WFS noise) and the HBDM tip/tilt/focus loop
(pl_rate_hz, photonic-lantern noise).  The HBDM segment loop is designed for the whole segment
disturbance: the 1D model has no M1 loop in front of it, which is exact when the M1 loop offloads the
HBDM with the split (:mod:`wavedriver_control.model.two_stage`: the residual is then the HBDM-alone loop's).

They are written as constants because a loop node knows neither the disturbance (telescope
parameters) nor its WFS's noise (a photon-noise measurement); they are derived from the inputs in
:data:`DESIGN_INPUTS` by

    python -m wavedriver_control.studies.loop_defaults [--bag BAG] [--json]

which prints each loop's optimum under both evaluations (``--bag``: the sensor noise measured
in a run's bag by ``wavedriver analyze`` instead of the recorded figures).
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from wavedriver_control.model.budget import (
    GAIN_MARGIN_MIN,
    NORM_F_MAX_HZ,
    BudgetParams,
    discrete_stability,
    frequencies,
    optimize,
)
from wavedriver_sim.errors import InputError, require
from wavedriver_sim.physics.conventions import PAPER_1D_NOISE_BETA, PAPER_1D_NOISE_MV, PAPER_1D_NOISE_PSD_PM2_HZ
from wavedriver_sim.physics.disturbances import target_psd

MODEL_BETA = PAPER_1D_NOISE_BETA
OPTIMIZER = "refine"
N_ALIASES = 100  # folded PSD: input frequencies nu + m / Ts for |m| <= N_ALIASES
SEARCH_GAINS = np.linspace(0.005, 2.0, 400)  # the sampled optimum's search grid
SEARCH_LEAKS = 1.0 - np.logspace(-5.0, 0.0, 60)  # 0.99999 .. 0 (0: proportional)


@dataclass(frozen=True)
class LoopDesign:
    """One loop's 1D design inputs: rate (Hz), latency (s), input (pm rms per mode over 1/600 s..band_max_hz,
    f0 Hz, alpha) and sensor noise (pm rms per mode per frame)."""

    rate_hz: float
    tau_s: float
    wfe_in_pm: float
    f0_hz: float
    alpha: float
    noise_pm: float
    band_max_hz: float = NORM_F_MAX_HZ

    @property
    def ts(self) -> float:
        return 1.0 / self.rate_hz


@dataclass(frozen=True)
class LoopOptimum:
    """The 1D optimum of a loop: gain, leak, and the model's closed- and open-loop WFE (pm rms per mode)."""

    gain: float
    leak: float
    closed_wfe_pm: float
    open_wfe_pm: float
    params: BudgetParams


def model_wfe_in_pm(design: LoopDesign) -> float:
    """The 1D model's wfe_in (pm) giving the disturbance's PSD level: its integral over the model grid up to 5 Hz."""
    f = frequencies(design.ts)
    low = f <= NORM_F_MAX_HZ
    psd = target_psd(f[low], design.wfe_in_pm, design.f0_hz, design.alpha, f_max=design.band_max_hz)
    return float(np.sqrt(np.trapezoid(psd, x=f[low])))


def model_mv(noise_pm: float, ts: float, beta: float = MODEL_BETA) -> float:
    """The magnitude at which budget.noise_psd is 2 noise_pm^2 ts pm^2/Hz (white noise of noise_pm per frame).

    noise_psd = (0.5 / beta)^2 * 8 * 10^((mv + 3) / 2.5) (paper_photometry.noise_psd_m2_hz), solved for mv.
    noise_pm = 0 gives the model a 1e-12 pm per frame noise (its formula has no zero).
    """
    require(noise_pm >= 0 and math.isfinite(noise_pm), f"noise must be >= 0 pm per frame, got {noise_pm}")
    level = 2.0 * max(noise_pm, 1e-12) ** 2 * ts
    reference = (PAPER_1D_NOISE_BETA / beta) ** 2 * PAPER_1D_NOISE_PSD_PM2_HZ
    return 2.5 * math.log10(level / reference) + PAPER_1D_NOISE_MV


def budget_params(design: LoopDesign) -> BudgetParams:
    """The 1D model's inputs for one loop."""
    return BudgetParams(ts=design.ts, tau=design.tau_s, wfe_in_pm=model_wfe_in_pm(design), f0=design.f0_hz,
                        alpha=design.alpha, mv=model_mv(design.noise_pm, design.ts), beta=MODEL_BETA)


@functools.lru_cache(maxsize=64)
def loop_optimum(design: LoopDesign, optimizer: str = OPTIMIZER) -> LoopOptimum:
    """The budget's optimum (gain, leak) of one loop; InputError if no pair is stable.  Cached per design."""
    result = optimize(budget_params(design), optimizer)
    if result.gain is None or result.leak is None or result.output_wfe_pm is None:
        raise InputError(f"no stable leaky integrator for {design}: {result.message}")
    return LoopOptimum(gain=result.gain, leak=result.leak, closed_wfe_pm=result.output_wfe_pm,
                       open_wfe_pm=result.open_loop_wfe_pm, params=result.params)


def sampled_input_psd(design: LoopDesign, nu: np.ndarray) -> np.ndarray:
    """One-sided PSD (pm^2/Hz) at nu (0 < nu <= Nyquist) of the disturbance averaged over each frame, sampled."""
    ts = design.ts
    m = np.arange(-N_ALIASES, N_ALIASES + 1)[:, None]
    f = np.abs(nu[None, :] + m / ts)
    p = target_psd(f, design.wfe_in_pm, design.f0_hz, design.alpha, f_max=design.band_max_hz)
    return np.sum(np.sinc(f * ts) ** 2 * p, axis=0)  # the two-sided halves of +nu and -nu summed


@functools.lru_cache(maxsize=64)
def _sampled_input(design: LoopDesign) -> tuple[np.ndarray, np.ndarray]:
    """(nu, sampled_input_psd) on the design's frequency grid, computed once per design (read-only arrays)."""
    nu = frequencies(design.ts)
    s_in = sampled_input_psd(design, nu)
    nu.flags.writeable = s_in.flags.writeable = False
    return nu, s_in


def _loop_response(ts: float, tau: float, gain, leak, nu: np.ndarray) -> np.ndarray:
    """budget.discrete_loop's L(z) at z = exp(2 pi i nu ts); gain/leak broadcast against nu[None]."""
    n = int(math.floor(tau / ts))
    r = tau / ts - n
    z1 = np.exp(-2j * np.pi * nu * ts)
    return np.asarray(gain)[..., None] / (1.0 - np.asarray(leak)[..., None] * z1) * (
        (1.0 - r) * z1 ** (1 + n) + r * z1 ** (2 + n))


def sampled_loop_wfe_pm(design: LoopDesign, gain, leak) -> tuple[np.ndarray, float]:
    """(closed, open) WFE (pm rms per mode) of the sampled loop over [1/600 s, Nyquist]; gain/leak arrays broadcast.

    Only meaningful for a stable loop (see :func:`sampled_optimum`).
    """
    nu, s_in = _sampled_input(design)
    s_noise = 2.0 * design.noise_pm**2 * design.ts
    loop = _loop_response(design.ts, design.tau_s, gain, leak, nu)
    closed = (s_in + np.abs(loop) ** 2 * s_noise) / np.abs(1.0 + loop) ** 2
    return np.sqrt(np.trapezoid(closed, x=nu, axis=-1)), float(np.sqrt(np.trapezoid(s_in, x=nu)))


def sampled_optimum(design: LoopDesign, budget_pair: LoopOptimum | None = None) -> LoopOptimum:
    """The stable pair (budget margins on the exact discrete loop) with the lowest sampled closed-loop WFE.

    Candidates: SEARCH_GAINS x SEARCH_LEAKS and the budget's own optimum (``budget_pair``, default
    :func:`loop_optimum`), which often sits on the gain-margin limit between grid points; they are
    taken in increasing WFE order until the first stable one.  ``params``: the budget's inputs.
    """
    budget_pair = loop_optimum(design) if budget_pair is None else budget_pair
    gains, leaks = np.meshgrid(SEARCH_GAINS, SEARCH_LEAKS, indexing="ij")
    g, lk = np.append(gains.ravel(), budget_pair.gain), np.append(leaks.ravel(), budget_pair.leak)
    columns = [sampled_loop_wfe_pm(design, SEARCH_GAINS, leak) for leak in SEARCH_LEAKS]  # one leak at a time
    open_ = columns[0][1]
    closed = np.append(np.stack([c for c, _ in columns], axis=1).ravel(),
                       sampled_loop_wfe_pm(design, budget_pair.gain, budget_pair.leak)[0])
    # pairs whose Nyquist-end gain margin -1/L(-1) is already <= 2.5 are left out before the full check
    n = int(math.floor(design.tau_s / design.ts))
    l_nyq = g / (1.0 + lk) * (-1.0) ** (n + 1) * (1.0 - 2.0 * (design.tau_s / design.ts - n))
    with np.errstate(divide="ignore"):
        candidate = ~((l_nyq < 0) & (-1.0 / l_nyq <= GAIN_MARGIN_MIN))
    for k in np.argsort(np.where(candidate, closed, np.inf)):
        if not candidate[k]:
            break
        if discrete_stability(design.ts, design.tau_s, float(g[k]), float(lk[k])).stable:
            return LoopOptimum(gain=float(g[k]), leak=float(lk[k]), closed_wfe_pm=float(closed[k]),
                               open_wfe_pm=open_, params=budget_pair.params)
    raise InputError(f"no stable leaky integrator for {design}")


# Scenario 'default' (src/wavedriver_sim/scenarios/default.yaml): 100 pm rms per mode, f0 2 Hz,
# alpha -2, tau 1.5 ms; the noise per frame as `wavedriver analyze` measured it on a 60 s run of
# that scenario (sensors lgs_wfs 'segment' and pl_wfs 'ttf' sigma_n; the metrology's is its
# metrology_noise_pm parameter).
DESIGN_INPUTS = {
    "m1_metrology": LoopDesign(rate_hz=10.0, tau_s=1.5e-3, wfe_in_pm=100.0, f0_hz=2.0, alpha=-2.0, noise_pm=1.0),
    "hbdm_segments": LoopDesign(rate_hz=100.0, tau_s=1.5e-3, wfe_in_pm=100.0, f0_hz=2.0, alpha=-2.0,
                                noise_pm=0.304),
    "hbdm_ttf": LoopDesign(rate_hz=1.0, tau_s=1.5e-3, wfe_in_pm=100.0, f0_hz=2.0, alpha=-2.0, noise_pm=8.24),
}
# rounded(sampled_optimum(DESIGN_INPUTS[name])); tests check they still are, and that they are stable.
NODE_DEFAULTS = {
    "m1_metrology": (0.651, 0.5787),
    "hbdm_segments": (1.134, 0.9862),
    "hbdm_ttf": (0.065, 0.0),
}


def rounded(opt: LoopOptimum) -> tuple[float, float]:
    """(gain, leak) as written in NODE_DEFAULTS: the gain rounded down to 3 decimals (the optimum often sits on
    the gain-margin limit, which a higher gain would cross), the leak to 4."""
    return math.floor(opt.gain * 1000 + 1e-6) / 1000, round(opt.leak, 4)
