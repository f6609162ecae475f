"""``wavedriver requirements --end-to-end``: the paper's HBDM rate requirements tested through the node graph.

Inputs as the paper's limits figure: WFE_in per segment mode (default 100 pm rms over 1/600 s..5 Hz),
alpha (-2), latency tau (1.5 ms), a bright LGS (ZWFS at mV -15: photon noise negligible), on the
default scenario; two cases per f0: the HBDM loop alone (M1 off: m1_metrology_loop.gain = 0, so
the M1 commands stay zero) and HBDM + M1 (the scenario's M1 loop: it offloads the HBDM with the split, so
this case's residual is the first's and only the HBDM's stroke differs; see wavedriver_control.model.two_stage).

For each f0 and case, every HBDM rate on the rate grid is run through the graph (one composed
launch per point on the dask engine, :mod:`wavedriver_sim.batch.sweep`) with

- the 1D budget's optimal leaky integrator for that rate and noise under both tuning rules: ``refine``
  (exact discrete stability, since the graph loop is discrete) and ``grid`` (the paper's GUI rule, whose
  margins are read off the continuous model: its pair can keep a gain margin of about 1.3 only), each
  giving its own slowest rate and claim verdict, and
- every pair of a small gain x leak grid.  The time-domain-tuned pair is the best run among the
  pairs that keep the 1D rule's margins on the exact discrete loop (gain margin > 2.5, phase
  margin > 45 deg), so it is compared with the 1D optimum on equal terms; the best run of any
  pair is reported beside it (``*_any_margin``).

The measured figure is the segment-mode closed-loop residual (/telescope/residual) without the
global piston: in every frame the mean of the segments' piston coefficients is subtracted from
each of them (the global piston is not sensed by any WFS and does not change the image; the
segments have equal areas, so that mean is the piston's projection), then the per-mode rms is
sqrt(sum of the modes' band-integrated variances / (n_segment_modes - 1)) over 1/duration..Nyquist.
The slowest rate meeting sigma_10 on the grid is reported with its bracket, beside the 1D
model's continuous answer (slowest rate by scan and bisection to 1 %, ``grid`` and ``refine``).
The 1D model has no M1 loop: its prediction is the same for both cases.
"""
from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from wavedriver_control.model.budget import BudgetParams, discrete_stability, optimize
from wavedriver_sim.atomic_file import write_text_atomic
from wavedriver_sim.errors import InputError, number_list, require
from wavedriver_sim.physics.conventions import MODES_PER_SEGMENT

SCENARIO = "default"
SEGMENT_RESIDUAL = "wavedriver_control.studies.requirements_e2e:segment_residual"
HBDM_GAIN_MAX = 2.0     # hbdm_loop.gain's allowed range is [0, 2]
RATE_SCAN_HZ = (10.0, 1000.0)
RATE_SCAN_PER_DECADE = 5
REL_TOL = 0.01
GRIDS = {  # rates (Hz), gains, leaks of the graph study
    "quick": ((50.0, 100.0, 150.0), (0.7, 1.4), (0.999,)),
    "default": ((40.0, 60.0, 80.0, 100.0, 120.0, 140.0, 160.0, 200.0), (0.5, 1.0, 1.5), (0.99, 0.999)),
}
PAPER_CLAIMS = (
    (2.0, 137.0, "the HBDM needs about 137 Hz for sigma_10 at f0 = 2 Hz"),
    (1.0, 50.0, "at f0 = 1 Hz, sigma_10 holds for Ts <~ 20 ms (rate >~ 50 Hz)"),
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The end-to-end flags (the budget's --wfe-in, --alpha, --mv, --beta, --target, --tau-search are shared)."""
    from wavedriver_sim.batch.engine import add_engine_arguments

    group = parser.add_argument_group("end to end (--end-to-end)")
    group.add_argument("--end-to-end", action="store_true",
                       help="test the slowest HBDM rate through node-graph runs (dask engine) beside the 1D model")
    group.add_argument("--f0", default="1,2", metavar="F1,F2", help="spectral breaks, Hz (default 1,2)")
    group.add_argument("--duration", type=float, default=30.0, metavar="S",
                       help="simulated seconds per graph run (default 30)")
    group.add_argument("--quick", action="store_true", help="the small grid: rates 50,100,150 Hz, gains 0.7,1.4, "
                       "leak 0.999 (else rates 40..200 Hz, gains 0.5,1,1.5, leaks 0.99,0.999)")
    group.add_argument("--rates", metavar="R1,R2", help="HBDM rates, Hz (multiples of 10; overrides the grid)")
    group.add_argument("--gains", metavar="G1,G2", help="tuning grid gains (overrides the grid)")
    group.add_argument("--leaks", metavar="L1,L2", help="tuning grid leaks (overrides the grid)")
    group.add_argument("--out", type=Path, default=Path("runs/requirements-e2e"), metavar="DIR",
                       help="sweep results and cache (a rerun resumes; default runs/requirements-e2e)")
    add_engine_arguments(group)


def _floats(text: str, flag: str) -> tuple[float, ...]:
    values = number_list(text, flag)
    require(len(values) > 0 and all(np.isfinite(values)), f"{flag}: no finite values in {text!r}")
    return tuple(sorted(set(values)))


@dataclass(frozen=True)
class Study:
    """What the end-to-end study runs: inputs (pm, Hz, s) and the graph grid."""

    f0s: tuple[float, ...]
    rates: tuple[float, ...]
    gains: tuple[float, ...]
    leaks: tuple[float, ...]
    wfe_in_pm: float
    alpha: float
    tau_s: float
    mv: float
    beta: float
    target_pm: float
    duration_s: float

    def budget(self, f0: float, rate: float) -> BudgetParams:
        return BudgetParams(ts=1.0 / rate, tau=self.tau_s, wfe_in_pm=self.wfe_in_pm, f0=f0, alpha=self.alpha,
                            mv=self.mv, beta=self.beta)

    def overrides(self, f0: float, m1_loop: bool, rate: float, gain: float, leak: float) -> list[str]:
        sets = [f"telescope.f0_hz={f0!r}", f"telescope.alpha={self.alpha!r}",
                f"telescope.segment_wfe_in_pm={self.wfe_in_pm!r}", f"/**.tau_s={self.tau_s!r}",
                f"/**.hbdm_rate_hz={rate!r}", f"/**.duration_s={self.duration_s!r}", "lgs_wfs.wfs=zwfs",
                f"lgs_wfs.lgs_mv={self.mv!r}", "hbdm_loop.controller=integrator", f"hbdm_loop.gain={gain!r}",
                f"hbdm_loop.leak={leak!r}"]
        return sets if m1_loop else [*sets, "m1_metrology_loop.gain=0.0"]


def study_from_args(args: argparse.Namespace) -> Study:
    grid = GRIDS["quick" if args.quick else "default"]
    study = Study(f0s=_floats(args.f0, "--f0"), rates=_floats(args.rates, "--rates") if args.rates else grid[0],
                  gains=_floats(args.gains, "--gains") if args.gains else grid[1],
                  leaks=_floats(args.leaks, "--leaks") if args.leaks else grid[2], wfe_in_pm=args.wfe_in,
                  alpha=args.alpha, tau_s=args.tau_search, mv=args.mv, beta=args.beta, target_pm=args.target,
                  duration_s=args.duration)
    require(all(f > 0 for f in study.f0s), f"--f0 values must be > 0 Hz, got {args.f0!r}")
    require(all(0 <= g <= HBDM_GAIN_MAX for g in study.gains), f"--gains must be in [0, {HBDM_GAIN_MAX:g}]")
    require(all(0 <= x <= 1 for x in study.leaks), "--leaks must be in [0, 1]")
    study.budget(study.f0s[0], study.rates[0])  # InputError for bad 1D inputs, before anything runs
    return study


# ------------------------------------------------------------------ the measured figure (runs on a worker)

def segment_residual(bag: Path) -> dict:
    """Segment-mode residual without the global piston, and with it, from a run's bag (pm rms per mode)."""
    from wavedriver_sim.bag.analysis import analysis_band, bag_topics
    from wavedriver_sim.bag.read import read_bag
    from wavedriver_sim.physics.psd import band_integral, one_sided_psd

    topics = bag_topics(bag)
    closed, open_ = (topics.namespace + str(name) for name in (topics.closed_loop, topics.open_loop))
    data = read_bag(bag, (closed, open_))
    if data.scenario is None:
        raise InputError(f"{bag}: the bag has no scenario (n_segment_modes, base_rate_hz)")
    n_seg = int(data.scenario["n_segment_modes"])
    rate = float(data.scenario["base_rate_hz"])
    require(n_seg % MODES_PER_SEGMENT == 0, f"{n_seg} segment modes is not {MODES_PER_SEGMENT} per segment")
    out: dict[str, Any] = {"n_segment_modes": n_seg, "rate_hz": rate}
    for name, topic in (("closed", closed), ("open", open_)):
        values = np.asarray(data.streams[topic].values[:, :n_seg], dtype=float)
        pistons = values[:, ::MODES_PER_SEGMENT]
        global_piston = pistons.mean(axis=1)
        no_piston = values.copy()
        no_piston[:, ::MODES_PER_SEGMENT] -= global_piston[:, None]
        band = analysis_band(values.shape[0], 1.0 / rate)
        f, psd = one_sided_psd(no_piston, 1.0 / rate, axis=0)
        var = np.atleast_1d(band_integral(f, psd, band.f_min, band.f_max))
        f, psd_all = one_sided_psd(values, 1.0 / rate, axis=0)
        var_all = np.atleast_1d(band_integral(f, psd_all, band.f_min, band.f_max))
        f, psd_gp = one_sided_psd(global_piston, 1.0 / rate, axis=0)
        var_gp = float(np.atleast_1d(band_integral(f, psd_gp, band.f_min, band.f_max))[0])
        out[f"{name}_wfe_pm"] = float(np.sqrt(var.sum() / (n_seg - 1)) * 1e12)
        out[f"{name}_wfe_with_global_piston_pm"] = float(np.sqrt(var_all.mean()) * 1e12)
        out[f"{name}_global_piston_pm"] = float(np.sqrt(var_gp) * 1e12)
        out["f_min_hz"], out["f_max_hz"] = band.f_min, band.f_max
    return out


# ------------------------------------------------------------------ the 1D model

def budget_pair(params: BudgetParams, optimizer: str) -> dict:
    """The 1D optimum for ``params``: output WFE (pm), gain, leak (None when no pair is stable)."""
    r = optimize(params, optimizer)
    return {"wfe_pm": r.output_wfe_pm, "gain": r.gain, "leak": r.leak}


def budget_min_rate(study: Study, f0: float, optimizer: str) -> float | None:
    """Slowest rate (Hz) where the 1D optimum meets the target: scan 5 per decade, bisect the bracket to 1 %."""
    def ok(rate: float) -> bool:
        wfe = optimize(study.budget(f0, rate), optimizer).output_wfe_pm
        return wfe is not None and wfe <= study.target_pm

    lo, hi = RATE_SCAN_HZ
    scan = np.logspace(np.log10(lo), np.log10(hi), int(round(np.log10(hi / lo) * RATE_SCAN_PER_DECADE)) + 1)
    scan = scan[scan < 1.0 / study.tau_s]
    passing = [i for i, r in enumerate(scan) if ok(r)]
    if not passing:
        return None
    first = passing[0]
    if first == 0:
        return float(scan[0])
    slow, fast = float(scan[first - 1]), float(scan[first])   # fails, meets
    while np.log(fast / slow) > np.log1p(REL_TOL):
        mid = np.sqrt(slow * fast)
        slow, fast = (slow, mid) if ok(mid) else (mid, fast)
    return fast


# ------------------------------------------------------------------ the study

def plan(study: Study, out: Path) -> tuple[list, dict]:
    """The 1D pairs per (f0, rate) and the validated graph jobs (InputError before anything runs)."""
    from wavedriver_sim.batch.sweep import job_for
    from wavedriver_sim.graph.launch.plan import resolve_scenario

    scenario = resolve_scenario(SCENARIO)
    for f0 in study.f0s:          # every (f0, case, rate) validated before the 1D optimisations run
        for rate in study.rates:
            for m1_loop in (False, True):
                job_for(scenario, {}, study.overrides(f0, m1_loop, rate, 0.5, 0.99), None, out)
    budgets: dict[tuple[float, float], dict] = {}
    jobs, seen = [], set()
    progress = _progress(len(study.f0s) * len(study.rates), "1D budget (grid, refine)")
    for f0 in study.f0s:
        for rate in study.rates:
            params = study.budget(f0, rate)
            b = {"grid": budget_pair(params, "grid"), "refine": budget_pair(params, "refine")}
            budgets[(f0, rate)] = b
            progress.update(1)
            pairs = [(p, g, lk) for p, g, lk in
                     [("budget", b["refine"]["gain"], b["refine"]["leak"]),
                      ("budget_grid", b["grid"]["gain"], b["grid"]["leak"])] +
                     [("tuning", g, lk) for g in study.gains for lk in study.leaks] if g is not None]
            for m1_loop in (False, True):
                for pair, gain, leak in pairs:
                    gain, leak = round(min(float(gain), HBDM_GAIN_MAX), 6), round(float(leak), 6)
                    job = job_for(scenario, {"f0_hz": f0, "m1_loop": m1_loop, "rate_hz": rate, "gain": gain,
                                             "leak": leak, "pair": pair},
                                  study.overrides(f0, m1_loop, rate, gain, leak), None, out, extra=SEGMENT_RESIDUAL)
                    if job.key not in seen:
                        seen.add(job.key)
                        jobs.append(job)
    progress.close()
    return jobs, budgets


def _progress(total: int, desc: str):
    from tqdm import tqdm
    return tqdm(total=total, desc=desc, file=sys.stderr, dynamic_ncols=True)


def _slowest_meeting(rates: Sequence[float], meets: Sequence[bool | None]) -> tuple[float | None, float | None]:
    """(slowest grid rate meeting the target, the fastest failing rate below it) (None when absent)."""
    for i, (rate, ok) in enumerate(zip(rates, meets)):
        if ok:
            below = [r for r, m in zip(rates[:i], meets[:i]) if m is False]
            return rate, (below[-1] if below else None)
    return None, None


def assemble(study: Study, budgets: dict, points: Sequence[dict], budget_min: dict) -> dict:
    """The --json document: one case per (f0, m1_loop) with its per-rate table."""
    by: dict[tuple, list[dict]] = {}
    for p in points:
        q = p["params"]
        by.setdefault((q["f0_hz"], q["m1_loop"], q["rate_hz"]), []).append(p)
    cases = []
    for f0 in study.f0s:
        for m1_loop in (False, True):
            rows = []
            for rate in study.rates:
                runs = by.get((f0, m1_loop, rate), [])
                b = budgets[(f0, rate)]
                table = [{"gain": r["params"]["gain"], "leak": r["params"]["leak"], "pair": r["params"]["pair"],
                          "status": r["status"], "error": r["error"],
                          "segment_wfe_pm": (r.get("extra") or {}).get("closed_wfe_pm"),
                          "segment_wfe_with_global_piston_pm": (r.get("extra") or {}).get(
                              "closed_wfe_with_global_piston_pm"),
                          "global_piston_pm": (r.get("extra") or {}).get("closed_global_piston_pm"),
                          "discrete_margins": margins(1.0 / rate, study.tau_s, r["params"]["gain"],
                                                      r["params"]["leak"])} for r in runs]
                ref = b["refine"]
                budget_run, grid_run = (_run_of(table, b[rule]) for rule in ("refine", "grid"))
                measured = [t for t in table if t["segment_wfe_pm"] is not None]
                robust = [t for t in measured if t["discrete_margins"]["meets_1d_margins"]]
                tuned = _best(robust)
                tuned_any = _best(measured)
                wfe_b = None if budget_run is None else budget_run["segment_wfe_pm"]
                wfe_g = None if grid_run is None else grid_run["segment_wfe_pm"]
                rows.append({
                    "rate_hz": rate, "budget_grid": b["grid"], "budget_refine": ref,
                    "end_to_end": {"gain": None if budget_run is None else budget_run["gain"],
                                   "leak": None if budget_run is None else budget_run["leak"], "segment_wfe_pm": wfe_b,
                                   "segment_wfe_with_global_piston_pm": None if budget_run is None
                                   else budget_run["segment_wfe_with_global_piston_pm"]},
                    "end_to_end_grid_pair": None if grid_run is None else {
                        k: grid_run[k] for k in ("gain", "leak", "segment_wfe_pm", "discrete_margins")},
                    "end_to_end_tuned": tuned, "end_to_end_tuned_any_margin": tuned_any,
                    "meets_end_to_end": None if wfe_b is None else wfe_b <= study.target_pm,
                    "meets_end_to_end_grid_pair": None if wfe_g is None else wfe_g <= study.target_pm,
                    "meets_end_to_end_tuned": None if tuned is None else tuned["segment_wfe_pm"] <= study.target_pm,
                    "meets_end_to_end_tuned_any_margin": None if tuned_any is None
                    else tuned_any["segment_wfe_pm"] <= study.target_pm,
                    "runs": table,
                })
            rates = [r["rate_hz"] for r in rows]
            e2e, e2e_fail = _slowest_meeting(rates, [r["meets_end_to_end"] for r in rows])
            e2e_grid, e2e_grid_fail = _slowest_meeting(rates, [r["meets_end_to_end_grid_pair"] for r in rows])
            tuned_hz, tuned_fail = _slowest_meeting(rates, [r["meets_end_to_end_tuned"] for r in rows])
            any_margin, _ = _slowest_meeting(rates, [r["meets_end_to_end_tuned_any_margin"] for r in rows])
            cases.append({"f0_hz": f0, "m1_loop": m1_loop, "min_rate_hz_end_to_end": e2e,
                          "min_rate_hz_end_to_end_grid_pair": e2e_grid,
                          "fastest_failing_below_grid_pair_hz": e2e_grid_fail,
                          "min_rate_hz_end_to_end_tuned": tuned_hz,
                          "min_rate_hz_end_to_end_tuned_any_margin": any_margin,
                          "min_rate_hz_budget_grid": budget_min[(f0, "grid")],
                          "min_rate_hz_budget_refine": budget_min[(f0, "refine")],
                          "fastest_failing_below_hz": e2e_fail, "fastest_failing_below_tuned_hz": tuned_fail,
                          "rates": rows})
    return {"cases": cases, "claims": claims(cases, study), "inputs": {
        "wfe_in_pm": study.wfe_in_pm, "alpha": study.alpha, "tau_s": study.tau_s, "lgs_mv": study.mv,
        "beta_1d": study.beta, "target_pm": study.target_pm, "duration_s": study.duration_s, "rates_hz": study.rates,
        "gains": study.gains, "leaks": study.leaks, "scenario": SCENARIO,
        "segment_residual": "closed-loop /telescope/residual segment modes, global piston (mean segment piston) "
                            "projected out, per-mode rms over n_segment_modes - 1, 1/duration..Nyquist"}}


def _run_of(table: Sequence[dict], pair: dict) -> dict | None:
    """The graph run of a 1D pair (its gain capped at the node's range), None if that rule found no stable pair."""
    if pair["gain"] is None:
        return None
    gain, leak = _r6(min(pair["gain"], HBDM_GAIN_MAX)), _r6(pair["leak"])
    return next((t for t in table if t["gain"] == gain and t["leak"] == leak), None)


def _best(runs: Sequence[dict]) -> dict | None:
    """The run with the lowest segment residual (its gain, leak, residual and margins), None if none."""
    if not runs:
        return None
    best = min(runs, key=lambda t: t["segment_wfe_pm"])
    return {k: best[k] for k in ("gain", "leak", "segment_wfe_pm", "discrete_margins")}


def margins(ts: float, tau: float, gain: float, leak: float) -> dict:
    """The exact discrete loop's stability of a pair, and whether it keeps the 1D rule's margins."""
    st = discrete_stability(ts, tau, gain, leak)
    return {"max_pole_radius": st.max_pole_radius, "gain_margin": _finite(st.gain_margin),
            "phase_margin_deg": _finite(st.phase_margin_deg), "meets_1d_margins": st.stable}


def _finite(x: float) -> float | None:
    return float(x) if np.isfinite(x) else None


def _r6(x: float) -> float:
    return round(float(x), 6)


def _verdict(claim_hz: float, slowest: float | None, failing_below: float | None, rates: Sequence[float]) -> str:
    """Whether a claimed minimum rate is consistent with a grid answer (slowest meeting, fastest failing below)."""
    if slowest is None:
        return f"does not hold: no rate up to {max(rates):g} Hz meets sigma_10"
    if failing_below is None:
        if slowest <= claim_hz:
            return (f"holds or better: already the slowest rate run ({slowest:g} Hz) meets sigma_10; the claim "
                    f"of {claim_hz:g} Hz is an upper bound here")
        return f"not tested: {slowest:g} Hz meets, no slower rate was run"
    if failing_below < claim_hz <= slowest:
        return f"holds at the grid's resolution: {failing_below:g} Hz fails, {slowest:g} Hz meets"
    if claim_hz <= failing_below:
        return f"does not hold: {failing_below:g} Hz (>= the claim) fails; the graph needs {slowest:g} Hz"
    return f"holds with margin: {failing_below:g} Hz fails but {slowest:g} Hz (< the claim) already meets"


def claims(cases: Sequence[dict], study: Study) -> list[dict]:
    out: list[dict[str, Any]] = []
    for f0, rate, text in PAPER_CLAIMS:
        case = next((c for c in cases if c["f0_hz"] == f0 and not c["m1_loop"]), None)
        if case is None:
            out.append({"claim": text, "verdict": f"not run (f0 = {f0:g} Hz not in --f0)"})
            continue
        out.append({"claim": text, "f0_hz": f0, "claimed_rate_hz": rate,
                    "end_to_end": _verdict(rate, case["min_rate_hz_end_to_end"], case["fastest_failing_below_hz"],
                                           study.rates),
                    "end_to_end_grid_pair": _verdict(rate, case["min_rate_hz_end_to_end_grid_pair"],
                                                     case["fastest_failing_below_grid_pair_hz"], study.rates),
                    "end_to_end_tuned": _verdict(rate, case["min_rate_hz_end_to_end_tuned"],
                                                 case["fastest_failing_below_tuned_hz"], study.rates),
                    "budget_grid_hz": case["min_rate_hz_budget_grid"],
                    "budget_refine_hz": case["min_rate_hz_budget_refine"]})
    return out


def run(args: argparse.Namespace) -> int:
    from wavedriver_sim.batch.engine import check_engine_arguments, engine_info, open_client
    from wavedriver_sim.batch.sweep import sweep

    check_engine_arguments(args)
    study = study_from_args(args)
    jobs, budgets = plan(study, args.out)
    print(f"[requirements] end to end: {len(jobs)} graph runs of {study.duration_s:g} s, results in {args.out}",
          file=sys.stderr)
    with open_client(args.workers, args.scheduler) as client:
        searches = {(f0, opt): client.submit(budget_min_rate, study, f0, opt, pure=False)
                    for f0 in study.f0s for opt in ("grid", "refine")}
        doc = sweep(jobs, args.out, client=client)
        budget_min = {k: f.result() for k, f in searches.items()}
        engine = engine_info(client).to_json_dict()
    result = assemble(study, budgets, doc["points"], budget_min)
    result["engine"] = engine
    write_text_atomic(args.out / "requirements_e2e.json", json.dumps(result, indent=1) + "\n")
    if args.json:
        print(json.dumps(result, allow_nan=False))
    else:
        print(text_report(result))
    return 0


def _f(x: float | None, fmt: str = ".3g") -> str:
    return "n/a" if x is None else format(x, fmt)


def text_report(doc: dict) -> str:
    inp = doc["inputs"]
    lines = [f"end-to-end requirements (graph runs of {inp['duration_s']:g} s simulated, scenario {inp['scenario']}): "
             f"WFE_in {inp['wfe_in_pm']:g} pm, alpha {inp['alpha']:g}, tau {inp['tau_s'] * 1e3:g} ms, LGS mV "
             f"{inp['lgs_mv']:g} (1D beta {inp['beta_1d']:g}), target {inp['target_pm']:g} pm rms per mode",
             f"segment residual: {inp['segment_residual']}"]
    for c in doc["cases"]:
        lines.append("")
        lines.append(f"f0 = {c['f0_hz']:g} Hz, {'HBDM + M1' if c['m1_loop'] else 'HBDM alone (M1 off)'}:")
        lines.append(f"  {'rate':>6} {'1D grid':>8} {'1D refine':>9} {'refine g/l':>13} {'graph':>7} "
                     f"{'(w/ piston)':>11} {'grid pair':>9} {'tuned':>7} {'tuned g/l':>12} {'any margin':>10} "
                     f"{'g/l':>11}   [pm rms]")
        for r in c["rates"]:
            e, t, ref = r["end_to_end"], r["end_to_end_tuned"] or {}, r["budget_refine"]
            grid_pair = r["end_to_end_grid_pair"] or {}
            a = r["end_to_end_tuned_any_margin"] or {}
            lines.append(f"  {r['rate_hz']:6g} {_f(r['budget_grid']['wfe_pm']):>8} {_f(ref['wfe_pm']):>9} "
                         f"{_f(ref['gain']) + '/' + _f(ref['leak'], '.4g'):>13} {_f(e['segment_wfe_pm']):>7} "
                         f"{_f(e['segment_wfe_with_global_piston_pm']):>11} {_f(grid_pair.get('segment_wfe_pm')):>9} "
                         f"{_f(t.get('segment_wfe_pm')):>7} "
                         f"{_f(t.get('gain')) + '/' + _f(t.get('leak'), '.4g'):>12} {_f(a.get('segment_wfe_pm')):>10} "
                         f"{_f(a.get('gain')) + '/' + _f(a.get('leak'), '.4g'):>11}")
            for run_ in r["runs"]:
                if run_["status"] != "ok":
                    lines.append(f"         run g {run_['gain']:g} l {run_['leak']:g} failed: "
                                 f"{(run_['error'] or '').splitlines()[0]}")
        lines.append(f"  slowest rate meeting sigma_10: end to end {_f(c['min_rate_hz_end_to_end'])} Hz "
                     f"(1D refine pair), {_f(c['min_rate_hz_end_to_end_grid_pair'])} Hz (1D grid pair), "
                     f"{_f(c['min_rate_hz_end_to_end_tuned'])} Hz (tuned), "
                     f"{_f(c['min_rate_hz_end_to_end_tuned_any_margin'])} Hz (tuned, any margin); 1D model: grid "
                     f"{_f(c['min_rate_hz_budget_grid'], '.4g')} Hz, refine {_f(c['min_rate_hz_budget_refine'], '.4g')}"
                     " Hz")
    lines.append("")
    lines.append("tuned: the best graph run whose pair keeps the 1D rule's margins (exact discrete loop: gain margin "
                 "> 2.5, phase margin > 45 deg); any margin: the best graph run of all pairs")
    lines.append("")
    lines.append("paper's claims (HBDM alone):")
    for cl in doc["claims"]:
        lines.append(f"  {cl['claim']}:")
        if "end_to_end" in cl:
            lines.append(f"    end to end, 1D refine pair: {cl['end_to_end']}")
            lines.append(f"    end to end, 1D grid pair:   {cl['end_to_end_grid_pair']}")
            lines.append(f"    end to end, tuned:          {cl['end_to_end_tuned']}")
            lines.append(f"    1D model: grid {_f(cl['budget_grid_hz'], '.4g')} Hz, refine "
                         f"{_f(cl['budget_refine_hz'], '.4g')} Hz")
        else:
            lines.append(f"    {cl['verdict']}")
    return "\n".join(lines)
