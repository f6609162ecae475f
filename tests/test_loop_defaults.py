"""The loops' default gain and leak: the 1D budget's optimum for each loop's rate, input and noise."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from wavedriver_control.model import loop_defaults as ld
from wavedriver_control.model.budget import discrete_stability, noise_psd, open_loop_wfe_pm, output_wfe_pm

pytestmark = pytest.mark.graph

OLD_DEFAULTS = {"hbdm_ttf": (0.3, 0.999)}  # the default scenario's tip/tilt/focus pair before these defaults


@pytest.fixture(scope="module")
def optima():
    return {name: ld.sampled_optimum(design) for name, design in ld.DESIGN_INPUTS.items()}


def test_node_defaults_are_the_sampled_optima_of_their_design_inputs(optima):
    assert set(ld.NODE_DEFAULTS) == set(ld.DESIGN_INPUTS)
    for name, opt in optima.items():
        assert ld.NODE_DEFAULTS[name] == pytest.approx(ld.rounded(opt), abs=2e-3), name


@pytest.mark.parametrize("name", sorted(ld.DESIGN_INPUTS))
def test_no_default_loop_amplifies(name):
    """Closed < open on the loop's own frames, and in the budget's model, and the sampled loop has the margins."""
    design = ld.DESIGN_INPUTS[name]
    gain, leak = ld.NODE_DEFAULTS[name]
    closed, open_ = ld.sampled_loop_wfe_pm(design, gain, leak)
    assert closed < open_
    params = ld.budget_params(design)
    assert output_wfe_pm(params, gain, leak) < open_loop_wfe_pm(params)
    assert discrete_stability(design.ts, design.tau_s, gain, leak).stable


def test_the_old_and_the_budget_tip_tilt_focus_pairs_amplify_on_the_loop_frames():
    """The sampled check fails for the pair the graph measured amplifying (103 pm closed, 101 pm open) and for
    the budget's own optimum there (g 0.30, l 0), which the continuous model calls an improvement."""
    design = ld.DESIGN_INPUTS["hbdm_ttf"]
    budget_pair = ld.loop_optimum(design)
    assert output_wfe_pm(budget_pair.params, budget_pair.gain, budget_pair.leak) < open_loop_wfe_pm(budget_pair.params)
    for gain, leak in (OLD_DEFAULTS["hbdm_ttf"], (budget_pair.gain, budget_pair.leak)):
        closed, open_ = ld.sampled_loop_wfe_pm(design, gain, leak)
        assert closed > 1.02 * open_, (gain, leak)


def test_sampled_input_of_a_fast_loop_is_the_continuous_psd():
    """Far below a high Nyquist frequency, frame averaging and folding leave the input PSD as it is."""
    from wavedriver_sim.physics.disturbances import target_psd
    design = ld.LoopDesign(rate_hz=1000.0, tau_s=1e-4, wfe_in_pm=100.0, f0_hz=2.0, alpha=-2.0, noise_pm=0.0)
    nu = np.array([0.01, 0.1, 1.0, 5.0])
    np.testing.assert_allclose(ld.sampled_input_psd(design, nu), target_psd(nu, 100.0, 2.0, -2.0), rtol=1e-3)


def test_sampled_loop_equals_a_time_domain_loop():
    """The sampled model's closed/open ratio equals a simulated leaky-integrator loop on frame averages."""
    from wavedriver_control.controllers.integrator import LeakyIntegrator
    from wavedriver_control.model.loop_sim import LoopTiming, simulate
    from wavedriver_sim.physics.disturbances import generate_modal_series
    design = ld.LoopDesign(rate_hz=10.0, tau_s=1.5e-3, wfe_in_pm=100.0, f0_hz=2.0, alpha=-2.0, noise_pm=0.0)
    gain, leak = 0.5, 0.9
    rng = np.random.default_rng(5)
    d = generate_modal_series(40, 6000 * 10, 0.01, 100e-12, 2.0, -2.0, f_max=5.0, rng=rng)
    res = simulate(LeakyIntegrator(40, gain=gain, leak=leak), d, LoopTiming(0.1, 10, 1.5e-3))
    measured = np.std(res.residual.reshape(-1, 10, 40).mean(axis=1)) / np.std(d.reshape(-1, 10, 40).mean(axis=1))
    closed, open_ = ld.sampled_loop_wfe_pm(design, gain, leak)
    # 40 modes x 600 s: a few % scatter (the variance sits at the lowest frequencies)
    assert measured == pytest.approx(float(closed) / open_, rel=0.05)


def test_model_input_keeps_the_disturbance_psd_level_below_a_low_nyquist():
    """At 1 Hz the model's input is the part of the 1/600..5 Hz disturbance below 0.5 Hz (alpha -2: closed form)."""
    def integral(f, f0):  # of (f^2 + f0^2)^-2
        return f / (2 * f0**2 * (f**2 + f0**2)) + math.atan(f / f0) / (2 * f0**3)

    f0, lo = 2.0, 1 / 600
    one_hz = ld.LoopDesign(rate_hz=1.0, tau_s=1.5e-3, wfe_in_pm=100.0, f0_hz=f0, alpha=-2.0, noise_pm=1.0)
    expected = 100.0 * math.sqrt((integral(0.5, f0) - integral(lo, f0)) / (integral(5.0, f0) - integral(lo, f0)))
    assert ld.model_wfe_in_pm(one_hz) == pytest.approx(expected, rel=2e-3)
    fast = ld.LoopDesign(rate_hz=100.0, tau_s=1.5e-3, wfe_in_pm=100.0, f0_hz=f0, alpha=-2.0, noise_pm=1.0)
    assert ld.model_wfe_in_pm(fast) == pytest.approx(100.0, rel=2e-3)


@pytest.mark.parametrize("sigma_pm, ts", [(0.3, 0.01), (8.0, 1.0), (1.0, 0.1)])
def test_model_noise_is_the_white_noise_of_sigma_per_frame(sigma_pm, ts):
    level = noise_psd(np.array([1.0]), ld.model_mv(sigma_pm, ts), ld.MODEL_BETA)[0]
    assert level == pytest.approx(2 * sigma_pm**2 * ts, rel=1e-12)


def test_loop_nodes_declare_the_defaults():
    pytest.importorskip("rclpy")
    from wavedriver_control.nodes.hbdm_loop import HbdmLoop
    from wavedriver_control.nodes.m1_metrology_loop import M1MetrologyLoop

    def default(node, name):
        return next(p.default for p in node.TABLE if p.name == name)

    assert (default(M1MetrologyLoop, "gain"), default(M1MetrologyLoop, "leak")) == ld.NODE_DEFAULTS["m1_metrology"]
    assert (default(HbdmLoop, "gain"), default(HbdmLoop, "leak")) == ld.NODE_DEFAULTS["hbdm_segments"]
    assert (default(HbdmLoop, "ttf_gain"), default(HbdmLoop, "ttf_leak")) == ld.NODE_DEFAULTS["hbdm_ttf"]


def test_command_prints_each_loop(capsys):
    from wavedriver_control.studies.loop_defaults import main

    assert main(["--json", "--optimizer", "grid"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert set(doc["loops"]) == set(ld.DESIGN_INPUTS)
    for name, row in doc["loops"].items():
        assert 0 < row["gain"] <= 2 and row["closed_wfe_pm"] < row["open_wfe_pm"]
        assert row["budget"]["optimizer"] == "grid" and row["budget"]["closed_wfe_pm"] > 0, name
    assert main(["--bag", "/nonexistent/bag"]) == 2
