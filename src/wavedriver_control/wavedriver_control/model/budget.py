"""1D AO temporal error budget of one mode (the paper's hwo1dGUI model, appendix "1D GUI Tutorial").

Continuous-time (Laplace) loop model evaluated at s = 2 pi i f:

    H_wfs = H_zoh = (1 - exp(-Ts s)) / (Ts s)     WFS integration and DM zero-order hold
    H_lag = exp(-tau s)                            latency
    H_c   = g / (1 - l exp(-Ts s))                 leaky integrator (gain g, leak l)
    H_ol  = H_wfs H_lag H_c H_zoh,   H_rej = 1 / (1 + H_ol)   (error transfer function, ETF)

Output WFE = sqrt(trapz(|H_rej|^2 (P_in + P_noise), f)) over the frequency grid below.
Units: seconds and hertz; wavefront PSDs in pm^2/Hz and WFEs in pm rms (the model's own units,
labelled ``_pm``), as in the reference code.

Two optimisers pick the controller:

``grid`` (paper-compatible) reproduces the reference code LLNL/hwo1dGUI exactly:
  * 1000 log-spaced frequencies from 1/(10 min) to the Nyquist frequency 1/(2 Ts);
  * input PSD (f^2 + f0^2)^alpha normalised so that its trapezoidal integral over the grid points
    with f <= 5 Hz is WFE_in^2 (so for Ts < 0.1 s the input above 5 Hz comes on top of WFE_in;
    at Ts = 0.1 s the last point is 5.000000000000001 Hz, outside the normalisation, so the whole
    input is 100.2 pm for WFE_in = 100 pm: reproduced as the reference has it);
  * flat noise PSD 0.5^2 / beta^2 * 8 * 10^((mv + 3) / 2.5) pm^2/Hz;
  * gains linspace(0.01, 2, 20) x leaks flip(1 - logspace(-5, log10(0.99), 20));
  * stability read off the sampled Nyquist curve of H_ol (the +f and -f branches; H_ol(-f) is the
    complex conjugate of H_ol(+f), so both give the same crossings and only +f is evaluated):
      - phase margin: at each grid index i where |H_ol|^2 - 1 changes sign between i and i+1,
        180 - |arg H_ol(f_i)| in degrees; the smallest; 180 if the curve never crosses the unit circle;
      - gain-margin crossing: at each index i where Im H_ol changes sign, Re H_ol(f_i); the smallest
        (most negative). Where Im H_ol never changes sign (the reference code crashes there;
        it happens for tau = 0, whose curve meets the real axis only at the Nyquist end, where
        the +f and -f branches join) we read Re H_ol at the Nyquist frequency instead.
        Both numbers are rounded to 0.1 (numpy rounding) before the rule;
      - a pair is excluded when  pm <= 45  or  -1 / round(Re crossing, 1) <= 2.5.
        Consequences kept from the reference: a crossing that rounds to +0.0 gives -inf and is
        excluded, one that rounds to -0.0 gives +inf and is kept; a crossing on the positive real
        axis is excluded;
  * the stable pair with the lowest output WFE wins (first in gain-major order on ties);
  * 0 dB bandwidth: the grid frequency f_i of the lowest index where |H_rej|^2 - 1 changes sign
    between i and i+1 (None if it never does).

``refine`` goes beyond the reference: a continuous optimisation of (gain, log10(1 - leak)) with
scipy's COBYLA, started from the best grid pair, minimising the same continuous-model output WFE,
but with stability judged on the exact discrete-time loop (see :func:`discrete_loop`): all
closed-loop poles strictly inside the unit circle, gain margin > 2.5 and phase margin > 45 deg from
python-control's ``stability_margins`` of the discrete loop transfer function.

Where the two criteria disagree (``refine["stability_disagreement"]``; 20 x 20 grid at the paper
defaults Ts 0.1 s, tau 1.5 ms, measured with this module):

    ===================================  =====  =====================================================
    grid rule / exact discrete loop      pairs  why
    ===================================  =====  =====================================================
    stable / stable                        153  -
    stable / unstable                      151  the continuous H_wfs H_zoh keeps only the unaliased
                                                term, |.| = sinc^2 = 4/pi^2 at Nyquist; the sampled
                                                loop sums all aliases, |G(-1)| = 1.  Pure integrator,
                                                tau = 0: grid Delta g = pi^2/(2 g), exact GM = 2/g,
                                                so the grid admits gains ~2.5x too high.  All 151
                                                are closed-loop stable, with exact gain margins
                                                1.27 to 2.43 (below the 2.5 requirement).
    unstable / stable                        0  -
    unstable / unstable                     96  -
    ===================================  =====  =====================================================

At the paper defaults the grid optimum (g 1.16, l 0.46, 64 pm) has an exact gain margin of only
1.29, so ``refine`` ends above the grid (about 73 pm, gain-margin limited at g 0.65, l 0.58): its
"improvement" is negative there.  ``refine["best_discrete_grid_wfe_pm"]`` is the best grid pair
that passes the exact criterion, the like-for-like baseline for what continuous optimisation adds.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import TypedDict

import numpy as np

from wavedriver_sim.errors import require
from wavedriver_sim.physics.conventions import BAND_MIN_HZ
from wavedriver_sim.physics.disturbances import psd_shape
from wavedriver_sim.physics.paper_photometry import PM2_TO_M2, noise_psd_m2_hz

N_FREQ = 1000
NORM_F_MAX_HZ = 5.0             # input PSD normalised over f <= 5 Hz (Nyquist of the 10 Hz M1 loop)
GAINS = np.linspace(0.01, 2.0, 20)  # hwo1dGUI's gain x leak grid (also the time-domain optimiser's default)
LEAKS = np.flip(1.0 - np.logspace(np.log10(1e-5), np.log10(0.99), 20))
GAINS.flags.writeable = LEAKS.flags.writeable = False
GAIN_MARGIN_MIN = 2.5
PHASE_MARGIN_MIN_DEG = 45.0
TS_MAX_S = 1.0 / (2.0 * BAND_MIN_HZ)   # Nyquist must stay above 1/(10 min)


@dataclass(frozen=True)
class BudgetParams:
    """Inputs of the 1D budget. ts, tau in s; wfe_in_pm in pm rms; f0 in Hz; alpha, mv, beta unitless.

    Defaults are the paper's (Fig. GUI tutorial). Out-of-range values raise InputError naming the
    parameter and the allowed range.
    """

    ts: float = 0.1
    tau: float = 1.5e-3
    wfe_in_pm: float = 100.0
    f0: float = 2.0
    alpha: float = -2.0
    mv: float = -3.0
    beta: float = 0.5

    def __post_init__(self) -> None:
        for name in ("ts", "tau", "wfe_in_pm", "f0", "alpha", "mv", "beta"):
            value = getattr(self, name)
            require(isinstance(value, (int, float, np.floating, np.integer)) and math.isfinite(value),
                    f"{name} must be a finite number, got {value!r}")
        require(0.0 < self.ts < TS_MAX_S,
                f"ts (frame period) must be in (0, {TS_MAX_S:g}) s, got {self.ts!r}")
        require(self.tau >= 0.0, f"tau (latency) must be >= 0 s, got {self.tau!r}")
        require(self.wfe_in_pm > 0.0, f"wfe_in_pm (input WFE) must be > 0 pm rms, got {self.wfe_in_pm!r}")
        require(self.f0 >= 0.0, f"f0 (spectral break) must be >= 0 Hz, got {self.f0!r}")
        require(self.alpha < 0.0, f"alpha (PSD power law) must be < 0, got {self.alpha!r}")
        require(0.0 < self.beta <= 1.0, f"beta (WFS sensitivity) must be in (0, 1], got {self.beta!r}")

    def replace(self, **changes: float) -> "BudgetParams":
        """A copy with some fields changed (validated again)."""
        return BudgetParams(**{**asdict(self), **changes})


# --------------------------------------------------------------------------- spectra

def frequencies(ts: float) -> np.ndarray:
    """The model's frequency grid (Hz): 1000 log-spaced points from 1/(10 min) to 1/(2 ts)."""
    return np.logspace(np.log10(BAND_MIN_HZ), np.log10(1.0 / ts / 2.0), N_FREQ)


def input_psd(f: np.ndarray, wfe_in_pm: float, f0: float, alpha: float) -> np.ndarray:
    """Open-loop dynamic PSD (pm^2/Hz) on grid ``f``: (f^2 + f0^2)^alpha with its trapezoidal
    integral over the grid points f <= 5 Hz equal to wfe_in_pm^2."""
    f = np.asarray(f, dtype=float)
    shape = psd_shape(f, f0, alpha, form="gui")
    low = f <= NORM_F_MAX_HZ
    require(np.count_nonzero(low) >= 2, "input_psd needs at least two frequencies <= 5 Hz")
    return shape * (wfe_in_pm**2 / np.trapezoid(shape[low], x=f[low]))


def noise_psd(f: np.ndarray, mv: float, beta: float) -> np.ndarray:
    """Flat measurement-noise PSD (pm^2/Hz): 0.5^2/beta^2 * 8 * 10^((mv + 3)/2.5) (Douglas et al. 2019)."""
    return np.full(np.shape(f), noise_psd_m2_hz(mv, beta) / PM2_TO_M2)


# --------------------------------------------------------------------------- transfer functions

def _plant(f: np.ndarray, ts: float, tau: float) -> tuple[np.ndarray, np.ndarray]:
    """(H_wfs H_lag H_zoh, exp(-ts s)) at s = 2 pi i f; the parts that do not depend on the controller."""
    s = 2j * np.pi * np.asarray(f, dtype=float)
    z1 = np.exp(-ts * s)
    hzoh = (1.0 - z1) / (ts * s)
    return hzoh * np.exp(-tau * s) * hzoh, z1


def open_loop_tf(f, ts: float, tau: float, gain, leak) -> np.ndarray:
    """Complex H_ol(f) (unitless). ``gain`` and ``leak`` broadcast against ``f`` (numpy rules)."""
    plant, z1 = _plant(f, ts, tau)
    return plant * (np.asarray(gain) / (1.0 - np.asarray(leak) * z1))


def rejection_tf(f, ts: float, tau: float, gain, leak) -> np.ndarray:
    """Complex error transfer function H_rej = 1 / (1 + H_ol) (unitless)."""
    return 1.0 / (1.0 + open_loop_tf(f, ts, tau, gain, leak))


def discrete_loop(ts: float, tau: float, gain: float, leak: float):
    """Exact discrete-time loop transfer function L(z) (python-control, dt = ts).

    Frame k integrates the residual over [k ts, (k+1) ts]; its command, computed with the leaky
    integrator c_k = l c_{k-1} + g y_k, is applied tau after the frame ends and held one frame.
    With tau = (n + r) ts (n integer, 0 <= r < 1) the frame-average of the DM position is
    y_k = (1 - r) c_{k-1-n} + r c_{k-2-n}, so with no Pade or other approximation

        L(z) = g / (1 - l z^-1) * ((1 - r) z^-(1+n) + r z^-(2+n)).

    (tau < ts gives the usual mix of z^-1 and z^-2.)  Negative feedback: e = phi - DM.
    """
    import control

    n = int(math.floor(tau / ts))
    r = tau / ts - n
    num = [gain * (1.0 - r), gain * r]
    den = np.polymul([1.0, -leak], np.r_[1.0, np.zeros(n + 1)])
    return control.tf(num, list(den), dt=ts)


@dataclass(frozen=True)
class DiscreteStability:
    """Stability of the exact discrete loop: max |closed-loop pole|, gain margin (factor), phase margin (deg)."""

    max_pole_radius: float
    gain_margin: float
    phase_margin_deg: float

    @property
    def stable(self) -> bool:
        """Poles inside the unit circle and margins above 2.5 / 45 deg (strict, as the grid rule)."""
        return (self.max_pole_radius < 1.0 and self.gain_margin > GAIN_MARGIN_MIN
                and self.phase_margin_deg > PHASE_MARGIN_MIN_DEG)


def discrete_stability(ts: float, tau: float, gain: float, leak: float) -> DiscreteStability:
    """Closed-loop poles and margins of :func:`discrete_loop` (python-control).

    python-control 0.10's ``stability_margins`` only finds phase crossovers strictly inside
    (0, pi/ts); the leaky-integrator loop reaches -180 deg exactly at the Nyquist frequency, where
    L(-1) is real and negative, so that end point is added: gain margin = min(found, -1 / L(-1)).
    """
    import warnings

    import control

    loop = discrete_loop(ts, tau, gain, leak)
    poles = control.poles(control.feedback(loop, 1))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)      # 'poly' -> 'frd' fallback notice
        warnings.simplefilter("ignore", RuntimeWarning)   # L(z = 1) of the pure integrator (leak = 1)
        gm, pm, *_ = control.stability_margins(loop)
    gm = math.inf if gm is None or not np.isfinite(gm) else float(gm)
    pm = math.inf if pm is None or not np.isfinite(pm) else float(pm)
    l_nyq = complex(loop(-1.0)).real
    if l_nyq < 0.0:
        gm = min(gm, -1.0 / l_nyq)
    return DiscreteStability(float(np.max(np.abs(poles))), gm, pm)


# --------------------------------------------------------------------------- Nyquist reading (reference rule)

def _first_axis_reduce(cross: np.ndarray, values: np.ndarray, fill: float) -> np.ndarray:
    """Per leading index: min of ``values`` where ``cross`` (shape (m, n)), ``fill`` where none."""
    out = np.full(cross.shape[0], fill)
    rows, cols = np.nonzero(cross)
    np.minimum.at(out, rows, values[rows, cols])
    return out


def gain_margin_from_crossing(real_cross) -> np.ndarray:
    """Delta g = -1 / Re(crossing) (reference convention)."""
    with np.errstate(divide="ignore"):
        return -1.0 / np.asarray(real_cross, dtype=float)


def grid_rule_stable(pm_deg, real_cross) -> np.ndarray:
    """The reference exclusion rule on rounded readings: stable unless pm <= 45 or -1/gm <= 2.5."""
    pm_r = np.round(np.asarray(pm_deg, dtype=float), 1)
    dg_r = gain_margin_from_crossing(np.round(np.asarray(real_cross, dtype=float), 1))
    return ~((pm_r <= PHASE_MARGIN_MIN_DEG) | (dg_r <= GAIN_MARGIN_MIN))


def bandwidth_hz(f: np.ndarray, h_rej: np.ndarray) -> float | None:
    """0 dB bandwidth: lowest grid frequency where |H_rej|^2 - 1 changes sign (None if never)."""
    sign = np.sign(np.abs(h_rej) ** 2 - 1.0)
    idx = np.flatnonzero(sign[:-1] != sign[1:])
    return float(f[idx[0]]) if idx.size else None


# --------------------------------------------------------------------------- evaluation

def total_psd(params: BudgetParams, f: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(f, input PSD, noise PSD) in Hz and pm^2/Hz for ``params``."""
    f = frequencies(params.ts) if f is None else f
    return f, input_psd(f, params.wfe_in_pm, params.f0, params.alpha), noise_psd(f, params.mv, params.beta)


def output_wfe_pm(params: BudgetParams, gain, leak) -> np.ndarray | float:
    """Closed-loop output WFE (pm rms) of the continuous model; gain/leak scalars or broadcastable arrays."""
    f, p_in, p_n = total_psd(params)
    g = np.asarray(gain, dtype=float)[..., None]
    lk = np.asarray(leak, dtype=float)[..., None]
    h = open_loop_tf(f, params.ts, params.tau, g, lk)
    etf = 1.0 / ((1.0 + h.real) ** 2 + h.imag**2)
    wfe = np.sqrt(np.trapezoid(etf * (p_in + p_n), x=f, axis=-1))
    return float(wfe) if wfe.ndim == 0 else wfe


def open_loop_wfe_pm(params: BudgetParams) -> float:
    """sqrt of the integral of input + noise PSD over the grid (pm rms): the no-correction output."""
    f, p_in, p_n = total_psd(params)
    return float(np.sqrt(np.trapezoid(p_in + p_n, x=f)))


@dataclass
class BudgetResult:
    """Chosen controller and its figures. WFEs in pm rms, bandwidth in Hz, phase margin in degrees.

    ``gain_margin`` is Delta g (factor; None = infinite): for ``grid`` the unrounded -1 / Re(crossing)
    (the exclusion rule itself uses the 0.1-rounded crossing, as the reference; its GUI title shows
    -1 / rounded crossing, e.g. 3.3 where we report 2.96 at the paper defaults); for ``refine`` the
    exact discrete loop's gain margin. Controller fields are None when no pair is
    stable (``stable_pairs == 0``, see ``message``). ``wfe_grid_pm`` is the (gain x leak) grid of the
    continuous-model output WFE with NaN for pairs the grid rule excludes.
    """

    params: BudgetParams
    optimizer: str
    output_wfe_pm: float | None
    gain: float | None
    leak: float | None
    bandwidth_hz: float | None
    gain_margin: float | None
    phase_margin_deg: float | None
    stable_pairs: int
    gains: np.ndarray
    leaks: np.ndarray
    wfe_grid_pm: np.ndarray
    open_loop_wfe_pm: float
    message: str = ""
    refine: dict = field(default_factory=dict)

    @property
    def stable(self) -> bool:
        return self.output_wfe_pm is not None

    def to_json_dict(self, include_grid: bool = False) -> dict:
        """JSON-ready dict (no NaN/inf: those become null)."""
        out = {
            "output_wfe_pm": _clean(self.output_wfe_pm),
            "gain": _clean(self.gain),
            "leak": _clean(self.leak),
            "bandwidth_hz": _clean(self.bandwidth_hz),
            "gain_margin": _clean(self.gain_margin),
            "phase_margin_deg": _clean(self.phase_margin_deg),
            "stable_pairs": int(self.stable_pairs),
            "optimizer": self.optimizer,
            "open_loop_wfe_pm": _clean(self.open_loop_wfe_pm),
            "params": asdict(self.params),
            "message": self.message,
        }
        if self.refine:
            out["refine"] = _clean_tree(self.refine)
        if include_grid:
            out["gains"] = [float(g) for g in self.gains]
            out["leaks"] = [float(x) for x in self.leaks]
            out["wfe_grid_pm"] = [[_clean(v) for v in row] for row in self.wfe_grid_pm]
        return out


class _SearchFields(TypedDict):
    # The BudgetResult fields that describe the search, shared by its stable and unstable outcome.
    params: BudgetParams
    optimizer: str
    stable_pairs: int
    gains: np.ndarray
    leaks: np.ndarray
    wfe_grid_pm: np.ndarray
    open_loop_wfe_pm: float


def _clean(x):
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def _clean_tree(obj):
    if isinstance(obj, dict):
        return {k: _clean_tree(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_clean_tree(v) for v in obj]
    if isinstance(obj, (float, np.floating)):
        return _clean(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    return obj


@dataclass(frozen=True)
class GridEvaluation:
    """Everything the grid optimiser computes: arrays of shape (n_gain, n_leak)."""

    wfe_pm: np.ndarray          # output WFE, all pairs (pm rms)
    phase_margin_deg: np.ndarray
    real_crossing: np.ndarray
    stable: np.ndarray          # grid rule verdict


def trapezoid_weights(x: np.ndarray) -> np.ndarray:
    """Weights w with w @ y == np.trapezoid(y, x) (to rounding)."""
    dx = np.diff(x)
    w = np.zeros_like(x)
    w[:-1] += dx / 2.0
    w[1:] += dx / 2.0
    return w


@dataclass(frozen=True)
class LoopGrid:
    """What a grid evaluation takes from (ts, tau) and the gain x leak grid alone, not from the spectra.

    inv_den: (n_gain, n_leak, n_f) 1 / |1 + H_ol|^2 on ``frequencies(ts)``; the rest as in GridEvaluation.
    """

    ts: float
    tau: float
    inv_den: np.ndarray
    phase_margin_deg: np.ndarray
    real_crossing: np.ndarray
    stable: np.ndarray


def loop_grid(ts: float, tau: float, gains: np.ndarray = GAINS, leaks: np.ndarray = LEAKS) -> LoopGrid:
    """The loop's side of :func:`evaluate_grid` for every (gain, leak) pair at frame period ``ts``, latency ``tau``.

    Uses H_ol = g q_l with q_l = H_wfs H_lag H_zoh / (1 - l exp(-Ts s)) and g > 0: arg H_ol and the
    sign of Im H_ol do not depend on g, so the real-axis crossings are read once per leak, and
    |1 + H_ol|^2 = 1 + 2 g Re q + g^2 |q|^2.  Same readings as evaluating H_ol pair by pair.
    """
    gains = np.asarray(gains, dtype=float)
    leaks = np.asarray(leaks, dtype=float)
    require(bool(np.all(gains > 0)), "gains must be > 0")
    plant, z1 = _plant(frequencies(ts), ts, tau)
    q = plant / (1.0 - leaks[:, None] * z1)                       # (n_leak, n_f)
    qr, qi = q.real, q.imag
    q2 = qr * qr + qi * qi
    # 1 / |1 + g q|^2 = 1 / (1 + 2 g Re q + g^2 |q|^2), in place over (n_gain, n_leak, n_f)
    g = gains[:, None, None]
    den = g * (2.0 * qr)
    den += 1.0
    den += (g * g) * q2
    np.reciprocal(den, out=den)
    pm = _phase_margins(q, q2, gains)
    # real-axis crossing: indices depend on the leak only; min(g Re q) = g min(Re q) for g > 0
    im_sign = np.sign(qi)
    real_cross_q = _first_axis_reduce(im_sign[:, :-1] != im_sign[:, 1:], qr[:, :-1], math.inf)
    real_cross_q = np.where(np.isinf(real_cross_q), qr[:, -1], real_cross_q)
    real_cross = gains[:, None] * real_cross_q[None, :]
    return LoopGrid(float(ts), float(tau), den, pm, real_cross, grid_rule_stable(pm, real_cross))


def evaluate_grid(params: BudgetParams, gains: np.ndarray = GAINS, leaks: np.ndarray = LEAKS,
                  loop: LoopGrid | None = None) -> GridEvaluation:
    """Vectorised evaluation of all (gain, leak) pairs: WFE, Nyquist readings and grid verdict.

    ``loop``: :func:`loop_grid` of ``params.ts``, ``params.tau`` and these gains and leaks, when the
    caller already has it (it does not depend on the spectra); computed here otherwise.
    """
    if loop is None:
        loop = loop_grid(params.ts, params.tau, gains, leaks)
    require(loop.ts == params.ts and loop.tau == params.tau,
            f"loop grid of ts={loop.ts}, tau={loop.tau} given for ts={params.ts}, tau={params.tau}")
    f, p_in, p_n = total_psd(params)
    wfe = np.sqrt(loop.inv_den @ ((p_in + p_n) * trapezoid_weights(f)))
    return GridEvaluation(wfe, loop.phase_margin_deg, loop.real_crossing, loop.stable)


def _phase_margins(q: np.ndarray, q2: np.ndarray, gains: np.ndarray) -> np.ndarray:
    """Reference phase-margin reading for every (gain, leak), shape (n_gain, n_leak).

    |g q|^2 - 1 changes sign between grid points i and i+1 exactly when the threshold 1/g^2 lies
    in [min, max] of |q|^2 over that interval (an end point equal to the threshold is a sign
    change to/from 0, as np.sign counts it).  Thresholds are sorted once, so each interval finds
    its crossing gains by binary search instead of testing every gain at every frequency.
    """
    order = np.argsort(1.0 / gains**2)
    thr = (1.0 / gains**2)[order]
    lo = np.minimum(q2[:, :-1], q2[:, 1:])
    hi = np.maximum(q2[:, :-1], q2[:, 1:])
    start = np.searchsorted(thr, lo, side="left")
    count = np.where(lo < hi, np.searchsorted(thr, hi, side="right") - start, 0)
    leak_i, freq_i = np.nonzero(count)
    cnt = count[leak_i, freq_i]
    seg = np.repeat(np.arange(cnt.size), cnt)
    offset = np.arange(seg.size) - np.repeat(np.cumsum(cnt) - cnt, cnt)
    gain_i = order[start[leak_i, freq_i][seg] + offset]
    pm_at = 180.0 - np.abs(np.degrees(np.angle(q[leak_i, freq_i])))
    pm = np.full((gains.size, q.shape[0]), 180.0)
    np.minimum.at(pm, (gain_i, leak_i[seg]), pm_at[seg])
    return pm


def optimize(params: BudgetParams, optimizer: str = "grid", *, gains: np.ndarray = GAINS,
             leaks: np.ndarray = LEAKS) -> BudgetResult:
    """Optimal leaky-integrator (gain, leak) for ``params`` with the ``grid`` or ``refine`` optimiser.

    ``gains``/``leaks``: the search grid (default: the reference's 20 x 20).
    """
    require(optimizer in ("grid", "refine"), f"optimizer must be 'grid' or 'refine', got {optimizer!r}")
    gains, leaks = np.asarray(gains, dtype=float), np.asarray(leaks, dtype=float)
    grid = _grid_result(params, evaluate_grid(params, gains, leaks), gains, leaks)
    if optimizer == "grid":
        return grid
    return _refine(params, grid, gains, leaks)


def _grid_result(params: BudgetParams, ev: GridEvaluation, gains: np.ndarray, leaks: np.ndarray) -> BudgetResult:
    wfe_grid = np.where(ev.stable, ev.wfe_pm, np.nan)
    n_stable = int(np.count_nonzero(ev.stable))
    common = _SearchFields(params=params, optimizer="grid", stable_pairs=n_stable, gains=gains.copy(),
                           leaks=leaks.copy(), wfe_grid_pm=wfe_grid, open_loop_wfe_pm=open_loop_wfe_pm(params))
    if n_stable == 0:
        return BudgetResult(output_wfe_pm=None, gain=None, leak=None, bandwidth_hz=None, gain_margin=None,
                            phase_margin_deg=None, message="no stable controller: every (gain, leak) pair on "
                            "the grid fails pm > 45 deg and gain margin > 2.5", **common)
    i, j = np.unravel_index(np.nanargmin(wfe_grid), wfe_grid.shape)
    g, lk = float(gains[i]), float(leaks[j])
    return BudgetResult(output_wfe_pm=float(wfe_grid[i, j]), gain=g, leak=lk,
                        bandwidth_hz=pair_bandwidth_hz(params, g, lk),
                        gain_margin=float(gain_margin_from_crossing(ev.real_crossing[i, j])),
                        phase_margin_deg=float(ev.phase_margin_deg[i, j]), **common)


def pair_bandwidth_hz(params: BudgetParams, gain: float, leak: float) -> float | None:
    """0 dB bandwidth (Hz) of one controller on the model grid."""
    f = frequencies(params.ts)
    return bandwidth_hz(f, rejection_tf(f, params.ts, params.tau, gain, leak))


# --------------------------------------------------------------------------- refine

def discrete_verdicts(params: BudgetParams, gains: np.ndarray = GAINS, leaks: np.ndarray = LEAKS) -> np.ndarray:
    """Exact discrete-loop stability verdict (bool, shape (n_gain, n_leak)) of every grid pair.

    Same verdict as ``discrete_stability(...).stable``; pairs whose Nyquist-end gain margin
    -1/L(-1) is already <= 2.5, or with a closed-loop pole on or outside the unit circle, are
    rejected without the (slower) python-control margin search.
    """
    import control

    n = int(math.floor(params.tau / params.ts))
    r = params.tau / params.ts - n
    out = np.zeros((gains.size, leaks.size), dtype=bool)
    for i, g in enumerate(gains):
        for j, lk in enumerate(leaks):
            # L(-1) = g / (1 + l) * ((1 - r) (-1)^(1+n) + r (-1)^(2+n))
            l_nyq = g / (1.0 + lk) * (-1.0) ** (n + 1) * (1.0 - 2.0 * r)
            if l_nyq < 0.0 and -1.0 / l_nyq <= GAIN_MARGIN_MIN:
                continue
            loop = discrete_loop(params.ts, params.tau, float(g), float(lk))
            if np.max(np.abs(control.poles(control.feedback(loop, 1)))) >= 1.0:
                continue
            out[i, j] = discrete_stability(params.ts, params.tau, float(g), float(lk)).stable
    return out


def stability_disagreement(grid_stable: np.ndarray, discrete_stable: np.ndarray) -> dict:
    """Counts of (grid rule, discrete loop) verdict combinations over the gain x leak grid."""
    return {
        "stable_both": int(np.count_nonzero(grid_stable & discrete_stable)),
        "grid_stable_discrete_unstable": int(np.count_nonzero(grid_stable & ~discrete_stable)),
        "grid_unstable_discrete_stable": int(np.count_nonzero(~grid_stable & discrete_stable)),
        "unstable_both": int(np.count_nonzero(~grid_stable & ~discrete_stable)),
    }


def _leak_from_u(u: float) -> float:
    return 1.0 - 10.0**u


def _refine(params: BudgetParams, grid: BudgetResult, gains: np.ndarray, leaks: np.ndarray) -> BudgetResult:
    """Continuous (gain, log10(1 - leak)) optimisation under the exact discrete-loop stability constraint."""
    from scipy.optimize import minimize

    ev = evaluate_grid(params, gains, leaks)
    disc = discrete_verdicts(params, gains, leaks)
    starts: list[tuple[float, float]] = []
    if grid.gain is not None and grid.leak is not None:  # the grid found a stable pair
        starts.append((grid.gain, grid.leak))
    wfe_disc = np.where(disc, ev.wfe_pm, np.nan)
    if np.any(disc):
        i, j = np.unravel_index(np.nanargmin(wfe_disc), wfe_disc.shape)
        if (float(gains[i]), float(leaks[j])) not in starts:
            starts.append((float(gains[i]), float(leaks[j])))

    cache: dict[tuple[float, float], DiscreteStability] = {}

    def stab(x) -> DiscreteStability:
        key = (float(x[0]), float(x[1]))
        if key not in cache:
            cache[key] = discrete_stability(params.ts, params.tau, key[0], _leak_from_u(key[1]))
        return cache[key]

    constraints = [
        {"type": "ineq", "fun": lambda x: 1.0 - 1e-9 - stab(x).max_pole_radius},
        {"type": "ineq", "fun": lambda x: min(stab(x).gain_margin, 1e3) - GAIN_MARGIN_MIN - 1e-6},
        {"type": "ineq", "fun": lambda x: min(stab(x).phase_margin_deg, 1e3) - PHASE_MARGIN_MIN_DEG - 1e-6},
    ]

    def objective(x) -> float:
        return float(output_wfe_pm(params, x[0], _leak_from_u(x[1])))

    best = None
    for g0, l0 in starts:
        x0 = np.array([g0, np.log10(1.0 - l0)])
        sol = minimize(objective, x0, method="COBYLA", constraints=constraints,
                       bounds=[(1e-4, 2.5), (-8.0, 0.0)], options={"maxiter": 120, "rhobeg": 0.05})
        for x in (sol.x, x0):
            if stab(x).stable:
                wfe = objective(x)
                if best is None or wfe < best[0]:
                    best = (wfe, float(x[0]), _leak_from_u(float(x[1])))
                break

    info = {
        "grid_output_wfe_pm": grid.output_wfe_pm,
        "grid_gain": grid.gain,
        "grid_leak": grid.leak,
        "stability_disagreement": stability_disagreement(ev.stable, disc),
        "criterion": "exact discrete loop: closed-loop poles |z| < 1, gain margin > 2.5, phase margin > 45 deg",
    }
    if grid.gain is not None and grid.leak is not None:
        gs = discrete_stability(params.ts, params.tau, grid.gain, grid.leak)
        info["grid_pair_discrete"] = {"stable": gs.stable, "max_pole_radius": gs.max_pole_radius,
                                      "gain_margin": gs.gain_margin, "phase_margin_deg": gs.phase_margin_deg}
    common = _SearchFields(params=params, optimizer="refine", stable_pairs=int(np.count_nonzero(disc)),
                           gains=gains.copy(), leaks=leaks.copy(), wfe_grid_pm=wfe_disc,
                           open_loop_wfe_pm=grid.open_loop_wfe_pm)
    if best is None:
        return BudgetResult(output_wfe_pm=None, gain=None, leak=None, bandwidth_hz=None, gain_margin=None,
                            phase_margin_deg=None, message="no stable controller: no (gain, leak) found whose "
                            "exact discrete loop has poles inside the unit circle, gain margin > 2.5 and phase "
                            "margin > 45 deg", refine=info, **common)
    wfe, g, lk = best
    s = discrete_stability(params.ts, params.tau, g, lk)
    if grid.output_wfe_pm is not None:
        info["improvement_pm"] = grid.output_wfe_pm - wfe
    if np.any(disc):
        info["best_discrete_grid_wfe_pm"] = float(np.nanmin(wfe_disc))
        info["improvement_over_best_discrete_grid_pm"] = float(np.nanmin(wfe_disc)) - wfe
    return BudgetResult(output_wfe_pm=wfe, gain=g, leak=lk, bandwidth_hz=pair_bandwidth_hz(params, g, lk),
                        gain_margin=s.gain_margin, phase_margin_deg=s.phase_margin_deg, refine=info, **common)
