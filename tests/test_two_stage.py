"""The two-rate M1 + HBDM model (two_stage) against the single-rate model and the time-domain simulation
(two_stage_sim, the graph's telescope physics), the joint tuning's result, and the offload under a drift."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from wavedriver_control.controllers.loop import LoopController, loop_timing
from wavedriver_control.controllers.offload import HbdmSegmentStage, M1Stage, PositionAverage
from wavedriver_control.model import two_stage as ts
from wavedriver_control.model.loop_defaults import DESIGN_INPUTS, NODE_DEFAULTS, sampled_loop_wfe_pm
from wavedriver_control.studies.two_stage_sim import simulate
from wavedriver_sim.errors import InputError

pytestmark = pytest.mark.unit

DESIGN = ts.TwoStageDesign()
HBDM = NODE_DEFAULTS["hbdm_segments"]
OLD_DEFAULT = ts.TwoStageGains(*HBDM, 0.3, 0.99)  # the series pair the default scenario ran before (issue 31)
TUNED = ts.TUNED["offload+split"]


def test_with_m1_off_the_model_is_the_single_rate_sampled_loop():
    """M1 off: the lifted model reduces to loop_defaults' sampled HBDM loop (|1/(1+L)|^2 S_in + |L/(1+L)|^2 S_n)."""
    r = ts.evaluate(DESIGN, ts.TwoStageGains(*HBDM), "off")
    closed, open_ = sampled_loop_wfe_pm(DESIGN_INPUTS["hbdm_segments"], *HBDM)
    assert r.residual_pm == pytest.approx(float(closed), rel=2e-4)
    assert r.stable and r.m1_margins is None


def test_the_output_psd_integrates_to_the_phase_averaged_variance():
    """The harmonic (output-frequency) PSD and the input-frequency variance are the same integral."""
    arch = ts.Architecture("metrology")
    f = ts.frequency_grid(DESIGN)
    psd = ts.output_psds(DESIGN, OLD_DEFAULT, arch, f, ("residual",))["residual"]
    var = ts.variances(DESIGN, OLD_DEFAULT, arch)["residual"]
    for source in ("disturbance", "hbdm_noise", "metrology_noise"):
        assert np.trapezoid(psd[source], x=f) == pytest.approx(var[source], rel=2e-3), source


def test_the_m1_loops_margins_are_the_single_rate_budgets_in_metrology_mode():
    """Metrology mode: the M1 loop does not see the HBDM, so its margins are budget.discrete_stability's at 10 Hz."""
    from wavedriver_control.model.budget import discrete_stability

    gm, pm = ts.m1_margins(DESIGN, OLD_DEFAULT, ts.Architecture("metrology"))
    ref = discrete_stability(DESIGN.t1, DESIGN.tau_s, 0.3, 0.99)
    assert gm == pytest.approx(ref.gain_margin, rel=2e-3) and pm == pytest.approx(ref.phase_margin_deg, abs=0.2)


@pytest.mark.parametrize("arch, gains", [("metrology", OLD_DEFAULT), ("offload", ts.TwoStageGains(*HBDM, 0.3, 1.0)),
                                         ("offload+split", TUNED), ("off", ts.TwoStageGains(*HBDM))])
def test_the_model_matches_the_time_domain_simulation(arch, gains):
    """Residual and HBDM stroke of the lifted model vs the time-domain pair (TelescopeModel, the nodes' control
    laws, white sensor noise): 24 modes x 60 s scatter by ~1 %; tolerance 4 %."""
    model = ts.evaluate(DESIGN, gains, arch)
    sim = simulate(DESIGN, gains, arch, n_modes=24, duration_s=60.0, seed=5)
    assert sim.residual_pm() == pytest.approx(model.residual_pm, rel=0.04), arch
    assert sim.stroke_pm() == pytest.approx(model.hbdm_stroke_pm, rel=0.04), arch


def test_todays_series_pair_is_worse_than_the_hbdm_alone():
    """The degradation of issue 31 in the model: the old default (M1 on its metrology, 0.3 / 0.99) and M1 at its
    own 1D optimum against the HBDM alone (graph, 60 s, seed 1: 13.6, 17.3 and 11.1 pm)."""
    alone = ts.evaluate(DESIGN, ts.TwoStageGains(*HBDM), "off").residual_pm
    old = ts.evaluate(DESIGN, OLD_DEFAULT, "metrology").residual_pm
    own = ts.evaluate(DESIGN, ts.TwoStageGains(*HBDM, *NODE_DEFAULTS["m1_metrology"]), "metrology").residual_pm
    assert alone == pytest.approx(11.03, abs=0.05) and old == pytest.approx(13.56, abs=0.1)
    assert own == pytest.approx(17.26, abs=0.1)


def test_without_the_split_every_m1_gain_costs_residual():
    """The unsplit pairs' joint optimum is M1 off: the residual rises with the M1 gain (HBDM fixed here; tune()
    re-tunes it at each gain, with the same result)."""
    for arch in ("metrology", "offload"):
        res = [ts.evaluate(DESIGN, ts.TwoStageGains(*HBDM, g, 1.0), arch).residual_pm for g in (0.0, 0.03, 0.1, 0.3)]
        assert np.all(np.diff(res) > 0), (arch, res)


def test_the_tuned_pair_is_never_worse_than_the_hbdm_alone_and_holds_less():
    """At the tuned gains the split pair's residual is the HBDM-alone loop's (to rounding) at any M1 gain; its
    HBDM stroke is lower, the M1 gain sits at the budget's margins (a 0.003 higher gain fails them)."""
    alone = ts.evaluate(DESIGN, ts.TwoStageGains(*HBDM), "off")
    tuned = ts.evaluate(DESIGN, TUNED, "offload+split")
    assert tuned.stable and tuned.residual_pm <= alone.residual_pm * (1 + 1e-9)
    for g in (0.1, 0.5):
        assert ts.evaluate(DESIGN, dataclasses.replace(TUNED, m1_gain=g), "offload+split").residual_pm == \
            pytest.approx(alone.residual_pm, rel=1e-9)
    assert tuned.hbdm_stroke_pm < 0.85 * alone.hbdm_stroke_pm
    assert not ts.evaluate(DESIGN, dataclasses.replace(TUNED, m1_gain=TUNED.m1_gain + 0.003), "offload+split").stable
    lower = ts.evaluate(DESIGN, dataclasses.replace(TUNED, m1_gain=TUNED.m1_gain - 0.1), "offload+split")
    assert lower.hbdm_stroke_pm > tuned.hbdm_stroke_pm  # the stroke falls up to the margin limit
    assert (TUNED.hbdm_gain, TUNED.hbdm_leak) == HBDM and TUNED.m1_leak == 1.0


def test_offload_keeps_the_hbdm_stroke_bounded_on_a_drift():
    """10 pm/s drift, HBDM range 500 pm, 60 s: alone, the HBDM holds the drift and saturates; with the tuned
    offload it holds ~ v Ts / gain and never reaches its range, at the no-drift residual."""
    kw = {"n_modes": 8, "duration_s": 60.0, "seed": 2, "drift_pm_per_s": 10.0, "stroke_pm": 500.0}
    alone = simulate(DESIGN, ts.TwoStageGains(*HBDM), "off", **kw)
    pair = simulate(DESIGN, TUNED, "offload+split", **kw)
    calm = simulate(DESIGN, TUNED, "offload+split", **{**kw, "drift_pm_per_s": 0.0})
    last = slice(-1000, None)  # the last 10 s
    assert np.all(np.abs(alone.hbdm_command[last].mean(axis=0)) > 400e-12)  # at its range
    assert alone.residual_pm(skip_s=50.0) > 5 * calm.residual_pm(skip_s=50.0)
    held = np.abs(pair.hbdm_command[last].mean(axis=0))
    assert np.all(held < 20e-12), held  # ~ 10 pm/s x 0.1 s / 0.824 = 1.2 pm plus the 10 s mean's scatter
    assert pair.peak_stroke_pm() < 500.0
    assert pair.residual_pm() == pytest.approx(calm.residual_pm(), rel=0.02)


def test_position_average_is_the_telescope_zoh_mean():
    """A constant command from frame 0: the first M1 frame holds it from frame 1 on, less the latency's share."""
    wbar = loop_timing(0.01, 1.5e-3).plant_weights()
    avg = PositionAverage(2, 10, wbar)
    out = []
    for k in range(20):
        out += avg.add(k, np.array([1.0, -2.0]))
    assert [f for f, _ in out] == [0, 1]
    np.testing.assert_allclose(out[0][1], np.array([1.0, -2.0]) * (9 - wbar[1]) / 10)
    np.testing.assert_allclose(out[1][1], [1.0, -2.0])
    one = PositionAverage(1, 1, wbar)
    assert [f for f, _ in one.add(0, np.ones(1))] == [0, 1]


def test_split_stage_applies_the_total_minus_m1_and_clamps_without_windup():
    ctrl = LoopController("integrator", 1, loop_timing(0.01, 1.5e-3), gain=1.0, leak=1.0)
    stage = HbdmSegmentStage(ctrl, 10, compensation="split", stroke_m=5.0)
    for k in range(9):
        c, _ = stage.step(k, np.array([1.0]))
    assert c[0] == pytest.approx(5.0)  # total 9 clamped at 5: the integrator holds 5, not 9
    assert stage.needs_m1(9) == 0
    c, _ = stage.step(9, np.array([1.0]), m1_command=np.array([4.0]))
    assert c[0] == pytest.approx(2.0)  # total 5 + 1 = 6, minus the M1's 4
    fresh = HbdmSegmentStage(LoopController("integrator", 1, loop_timing(0.01, 1.5e-3), gain=1.0, leak=1.0), 10,
                             compensation="split")
    for k in range(9):
        fresh.step(k, np.zeros(1))
    with pytest.raises(InputError, match="needs the M1 command"):
        fresh.step(9, np.zeros(1))
    off = M1Stage("off", LoopController("integrator", 2, loop_timing(0.1, 1.5e-3), gain=0.5, leak=1.0))
    assert np.all(off.step(np.ones(2))[0] == 0)


def test_the_m1_mode_off_survives_yaml():
    """--set m1_metrology_loop.mode=off: YAML 1.1 reads a bare off as false; the parameter takes it as 'off'."""
    import yaml

    from wavedriver_control.controllers.offload import M1_MODES
    from wavedriver_sim.graph.params import Param

    mode = Param("mode", "metrology", "M1 mode", choices=M1_MODES)
    assert mode.check(yaml.safe_load("off"), "m1_metrology_loop") == "off"
    with pytest.raises(InputError, match="must be a string"):
        mode.check(True, "m1_metrology_loop")  # 'on' is not a mode
