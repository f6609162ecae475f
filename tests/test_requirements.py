"""Requirement limits: the paper's text checks and the robustness of the search."""
from __future__ import annotations

import contextlib
import io
import json

import numpy as np
import pytest

from wavedriver_control.model import requirements as rq
from wavedriver_control.model.budget import BudgetParams
from wavedriver_sim.cli.main import main as cli_main
from wavedriver_sim.errors import InputError

pytestmark = pytest.mark.unit

BRIGHT = BudgetParams(mv=-15.0)          # noise negligible: the paper's "all other variables free"


def test_f0_2hz_10hz_loop_too_slow_at_any_brightness():
    for mv in (-15.0, -3.0):
        for tau in (0.0, 1.5e-3):
            assert rq.best_output_wfe_pm(BudgetParams(mv=mv, tau=tau)) > 10.0


def test_f0_1hz_tau_1p5ms_needs_ts_about_20ms():
    p = rq.requirement_point(BRIGHT.replace(f0=1.0), 10.0, tau_search=1.5e-3)
    assert 0.017 <= p.ts_limit_s <= 0.022 and p.ts_s <= p.ts_limit_s     # paper: Ts <~ 20 ms
    assert rq.best_output_wfe_pm(BRIGHT.replace(f0=1.0, ts=p.ts_s)) <= 10.0
    assert rq.best_output_wfe_pm(BRIGHT.replace(f0=1.0, ts=1.1 * p.ts_limit_s)) > 10.0
    assert p.tau_s >= 1.5e-3
    # with the paper's default mV = -3 the noise alone keeps it above 10 pm at every Ts
    assert min(rq.best_output_wfe_pm(BudgetParams(f0=1.0, ts=ts)) for ts in (0.03, 0.01, 3e-3)) > 10.0


def test_f0_below_0p25hz_allows_ts_0p1_tau_1p5ms():
    for mv in (-15.0, -8.0):                          # holds for a bright source (mV <~ -8) ...
        assert rq.best_output_wfe_pm(BudgetParams(f0=0.24, mv=mv)) <= 10.0
        assert rq.best_output_wfe_pm(BudgetParams(f0=0.26, mv=mv)) > 10.0
    assert rq.best_output_wfe_pm(BudgetParams(f0=0.24, mv=-3.0)) > 10.0   # ... not at mV = -3


def test_ts_scan_finds_a_passing_island_beyond_a_failing_gap(monkeypatch):
    # synthetic non-monotonic WFE(Ts): passes below 5 ms and again in 30-40 ms, fails elsewhere
    def fake(params, loops=None):
        ok = params.ts < 5e-3 or 0.03 <= params.ts <= 0.04
        return 5.0 if ok and params.tau <= 2e-3 else 50.0

    monkeypatch.setattr(rq, "best_output_wfe_pm", fake)
    p = rq.requirement_point(BRIGHT, 10.0, tau_search=1e-3)
    assert 0.035 < p.ts_s <= 0.04 and p.ts_limit_s == pytest.approx(0.04, rel=0.011)
    assert p.tau_s == pytest.approx(2e-3, rel=0.011)


def test_a_curve_sharing_its_coarse_loop_grids_equals_its_points_computed_alone():
    """The loop grid does not depend on f0: a curve reusing it across points gives each point exactly."""
    f0s = [0.1, 0.5, 1.0, 3.0]
    curve = rq.requirements_curve(f0s, ts_per_decade=10)
    alone = [rq.requirement_point(BRIGHT.replace(f0=f0), ts_per_decade=10) for f0 in f0s]
    assert curve.points == alone and sum(p.ts_s is not None for p in alone) >= 3
    from wavedriver_control.model.budget import evaluate_grid, loop_grid
    with pytest.raises(InputError, match="loop grid of ts=0.01"):
        evaluate_grid(BudgetParams(ts=0.02), loop=loop_grid(0.01, 1.5e-3))


def test_unreachable_target_reports_none():
    p = rq.requirement_point(BudgetParams(f0=2.0, mv=5.0), 10.0)
    assert p.ts_s is None and p.tau_s is None and p.frame_rate_hz is None


def test_bad_input():
    with pytest.raises(InputError, match="target"):
        rq.requirements_curve([1.0], target_pm=0.0)
    with pytest.raises(InputError, match="alpha"):
        rq.requirements_curve([1.0], alpha=1.0)


def test_cli_json_and_plot(tmp_path):
    out, err = io.StringIO(), io.StringIO()
    png = tmp_path / "r.png"
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = cli_main(["requirements", "--f0-min", "1", "--f0-max", "3", "--n-f0", "2", "--ts-per-decade", "5",
                         "--json", "--plot", str(png)])
    assert code == 0 and png.stat().st_size > 10_000
    d = json.loads(out.getvalue())
    f0s = [p["f0_hz"] for p in d["points"]]
    assert np.allclose(f0s, [1.0, 2.0, 3.0])            # f0 = 2 Hz always included
    at2 = d["points"][1]
    assert at2["frame_rate_hz"] > 10.0 and d["m1_limit_ts_s"] == 0.1
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        assert cli_main(["requirements", "--target", "-1"]) == 2


def test_end_to_end_reports_each_tuning_rule_with_its_own_verdict():
    """``requirements --end-to-end`` runs the budget's refine pair and its grid pair at every rate; a rate that
    only the grid pair meets makes the two rules' slowest rates and claim verdicts differ (graph results here
    are stand-ins: which pair meets at which rate)."""
    from wavedriver_control.studies import requirements_e2e as e2e

    study = e2e.Study(f0s=(1.0,), rates=(40.0, 50.0, 100.0), gains=(0.7,), leaks=(0.999,), wfe_in_pm=100.0,
                      alpha=-2.0, tau_s=1.5e-3, mv=-15.0, beta=0.5, target_pm=10.0, duration_s=30.0)
    budgets = {(1.0, r): {rule: e2e.budget_pair(study.budget(1.0, r), rule) for rule in ("grid", "refine")}
               for r in study.rates}
    meets = {("budget", 40.0): False, ("budget", 50.0): False, ("budget", 100.0): True,
             ("budget_grid", 40.0): False, ("budget_grid", 50.0): True, ("budget_grid", 100.0): True}
    points = []
    for rate in study.rates:
        for pair, rule in (("budget", "refine"), ("budget_grid", "grid")):
            b = budgets[(1.0, rate)][rule]
            points.append({"params": {"f0_hz": 1.0, "m1_loop": False, "rate_hz": rate, "pair": pair,
                                      "gain": round(min(b["gain"], 2.0), 6), "leak": round(b["leak"], 6)},
                           "status": "ok", "error": None,
                           "extra": {"closed_wfe_pm": 8.0 if meets[(pair, rate)] else 12.0}})
    doc = e2e.assemble(study, budgets, points, {(1.0, "grid"): 45.0, (1.0, "refine"): 60.0})
    case = next(c for c in doc["cases"] if not c["m1_loop"])
    assert case["min_rate_hz_end_to_end"] == 100.0 and case["min_rate_hz_end_to_end_grid_pair"] == 50.0
    claim = next(c for c in doc["claims"] if c.get("f0_hz") == 1.0)
    assert claim["end_to_end"].startswith("does not hold") and claim["end_to_end_grid_pair"].startswith("holds")
    assert "1D grid pair" in e2e.text_report(doc)
