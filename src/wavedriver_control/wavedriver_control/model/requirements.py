"""AO requirement limits vs input spectral break f0 (the paper's "limits" figure).

For each f0 (WFE_in, alpha, mv, beta fixed), with the paper-compatible ``grid`` optimiser:

1. the slowest frame period Ts that still reaches the target (default sigma_10 = 10 pm rms),
   searched at a fixed latency ``tau_search`` (default 1.5 ms, the paper's adopted total latency;
   0 gives the slowest loop any latency allows);
2. for that Ts, the largest latency tau that still reaches the target.

Ts is chosen from a fixed log-spaced candidate list (``ts_per_decade``, default 20 per decade from
1e-4 s to 1 s, the reference GUI's slider range): at the exact continuous limit the largest
latency would be ``tau_search`` by construction, so the latency curve (>= tau_search) shows the
slack that a loop running at the listed frame period has.  The continuous Ts limit at ``tau_search`` is also
reported (``ts_limit_s``).

The output WFE is not always monotonic in Ts or tau (the 20 x 20 gain/leak grid jumps from one
pair to another, and for Ts > 0.1 s the PSD normalisation band changes), so no search assumes
monotonicity globally: every candidate on a coarse list (5 per decade for Ts; 0 and 3 per decade
from 1 us to 0.1 s for tau, those >= tau_search) is evaluated and the largest passing one taken; then all fine
candidates up to the next coarse one are evaluated (Ts), or the bracket up to the next failing
coarse candidate is bisected to 1 % (ts_limit_s and tau).  Only inside that last bracket is
monotonicity assumed.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from wavedriver_control.model.budget import BudgetParams, LoopGrid, evaluate_grid, loop_grid
from wavedriver_sim.errors import require
from wavedriver_sim.physics.conventions import SIGMA_10_PM

TS_MIN_S, TS_MAX_S = 1e-4, 1.0        # reference GUI slider range
TAU_MAX_S = 0.1
M1_LIMIT_TS_S = 0.1                   # 10 Hz HWO M1 laser-metrology loop
COARSE_PER_DECADE = 5
TAU_PER_DECADE = 3
REL_TOL = 0.01


def best_output_wfe_pm(params: BudgetParams, loops: dict[tuple[float, float], LoopGrid] | None = None) -> float:
    """Grid-optimal output WFE (pm rms); +inf when no pair is stable.

    ``loops``: (ts, tau) -> :func:`~wavedriver_control.model.budget.loop_grid`, used and filled (the loop grid
    does not depend on the spectra, so points of other f0 share it).
    """
    loop = None
    if loops is not None:
        key = (params.ts, params.tau)
        if key not in loops:
            loops[key] = loop_grid(params.ts, params.tau)
        loop = loops[key]
    ev = evaluate_grid(params, loop=loop)
    return float(np.min(ev.wfe_pm[ev.stable])) if np.any(ev.stable) else np.inf


@dataclass(frozen=True)
class RequirementPoint:
    """One f0: Ts and tau in s (None when the target is unreachable on the Ts list)."""

    f0_hz: float
    ts_s: float | None            # slowest listed Ts reaching the target at tau_search
    ts_limit_s: float | None      # continuous limit at tau_search (bisection, 1 %)
    tau_s: float | None           # largest latency at ts_s (bisection, 1 %)
    wfe_at_ts_pm: float | None    # output WFE at (ts_s, tau_search)

    @property
    def frame_rate_hz(self) -> float | None:
        return None if self.ts_s is None else 1.0 / self.ts_s


def _log_list(lo: float, hi: float, per_decade: int) -> np.ndarray:
    n = int(round(np.log10(hi / lo) * per_decade)) + 1
    return np.logspace(np.log10(lo), np.log10(hi), n)


def _bisect_log(ok, good: float, bad: float, rel_tol: float = REL_TOL) -> float:
    """Largest x between ``good`` (ok) and ``bad`` (not ok), geometric bisection to ``rel_tol``."""
    while abs(np.log(bad / good)) > np.log1p(rel_tol):
        mid = np.sqrt(good * bad)
        good, bad = (mid, bad) if ok(mid) else (good, mid)
    return good


def requirement_point(base: BudgetParams, target_pm: float = SIGMA_10_PM, tau_search: float = 1.5e-3,
                      ts_per_decade: int = 20, coarse_loops: dict | None = None) -> RequirementPoint:
    """Slowest Ts and then largest tau reaching ``target_pm`` for ``base`` (its ts and tau are ignored).

    ``coarse_loops``: the loop grids of the coarse Ts scan, shared by the points of one curve (see
    :func:`best_output_wfe_pm`); about 3 MB each.
    """
    def wfe(ts: float, tau: float, loops: dict | None = None) -> float:
        return best_output_wfe_pm(base.replace(ts=float(ts), tau=float(tau)), loops)

    fine = _log_list(TS_MIN_S, TS_MAX_S, ts_per_decade)
    step = max(1, ts_per_decade // COARSE_PER_DECADE)
    coarse_idx = np.arange(0, fine.size, step)
    passing = [int(i) for i in coarse_idx if wfe(fine[i], tau_search, coarse_loops) <= target_pm]
    if not passing:
        return RequirementPoint(base.f0, None, None, None, None)
    i0 = passing[-1]
    best = i0
    for i in range(i0 + 1, min(i0 + step, fine.size)):
        if wfe(fine[i], tau_search) <= target_pm:
            best = i
    ts = float(fine[best])
    ts_limit = ts
    if best + 1 < fine.size:
        ts_limit = _bisect_log(lambda t: wfe(t, tau_search) <= target_pm, ts, float(fine[best + 1]))

    taus = np.r_[0.0, _log_list(1e-6, TAU_MAX_S, TAU_PER_DECADE)]
    tau_ok = [t for t in taus if t >= tau_search and wfe(ts, t) <= target_pm]
    tau = max(tau_ok) if tau_ok else tau_search
    nxt = taus[taus > tau]
    if nxt.size:
        lo = tau if tau > 0 else 1e-7
        if wfe(ts, lo) <= target_pm:
            tau = _bisect_log(lambda t: wfe(ts, t) <= target_pm, lo, float(nxt[0]))
    return RequirementPoint(base.f0, ts, float(ts_limit), float(tau), wfe(ts, tau_search))


@dataclass(frozen=True)
class RequirementCurve:
    """The limits curve and the inputs it was computed with."""

    points: list[RequirementPoint]
    wfe_in_pm: float
    alpha: float
    mv: float
    beta: float
    target_pm: float
    tau_search_s: float
    ts_per_decade: int

    def to_json_dict(self) -> dict:
        return {
            "wfe_in_pm": self.wfe_in_pm, "alpha": self.alpha, "mv": self.mv, "beta": self.beta,
            "target_pm": self.target_pm, "tau_search_s": self.tau_search_s, "ts_per_decade": self.ts_per_decade,
            "m1_limit_ts_s": M1_LIMIT_TS_S,
            "points": [asdict(p) | {"frame_rate_hz": p.frame_rate_hz} for p in self.points],
        }


def requirements_curve(f0s, wfe_in_pm: float = 100.0, alpha: float = -2.0, mv: float = -15.0, beta: float = 0.5,
                       target_pm: float = SIGMA_10_PM, tau_search: float = 1.5e-3, ts_per_decade: int = 20,
                       progress=None) -> RequirementCurve:
    """Requirement points for each f0 (Hz). ``progress(i, n)`` is called after each point if given."""
    f0s = np.atleast_1d(np.asarray(f0s, dtype=float))
    require(f0s.size > 0, "f0 list must not be empty")
    require(target_pm > 0, f"target must be > 0 pm rms, got {target_pm!r}")
    require(0 <= tau_search <= TAU_MAX_S, f"tau_search must be in [0, {TAU_MAX_S}] s, got {tau_search!r}")
    require(1 <= ts_per_decade <= 200, f"ts_per_decade must be in [1, 200], got {ts_per_decade!r}")
    points = []
    coarse_loops: dict = {}
    for i, f0 in enumerate(f0s):
        base = BudgetParams(wfe_in_pm=wfe_in_pm, f0=float(f0), alpha=alpha, mv=mv, beta=beta)
        points.append(requirement_point(base, target_pm, tau_search, ts_per_decade, coarse_loops))
        if progress is not None:
            progress(i + 1, f0s.size)
    return RequirementCurve(points, wfe_in_pm, alpha, mv, beta, target_pm, tau_search, ts_per_decade)
