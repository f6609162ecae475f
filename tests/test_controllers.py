"""Leaky integrator, its optimisers and stability checks, and the LQG-AR(2) controller."""
import numpy as np
import pytest

from wavedriver_control.controllers import make_controller
from wavedriver_control.controllers.integrator import (
    LeakyIntegrator,
    max_stable_gain,
    optimize_1d,
    optimize_time_domain,
    require_stable,
)
from wavedriver_control.controllers.lqg import LQGController, fit_ar2
from wavedriver_control.model import budget
from wavedriver_control.model.loop_sim import LoopTiming, simulate
from wavedriver_sim.errors import InputError

pytestmark = pytest.mark.unit


def _ar2_series(a1, a2, q, n, rng, n_modes=1):
    x = np.zeros((n + 200, n_modes))
    w = rng.standard_normal((n + 200, n_modes)) * np.sqrt(q)
    for k in range(2, n + 200):
        x[k] = a1 * x[k - 1] + a2 * x[k - 2] + w[k]
    return x[200:]


def test_integrator_recursion_state_and_reset():
    ctrl = make_controller("integrator", 2, gain=[0.5, 1.0], leak=[0.9, 1.0])
    c1 = ctrl.observe(np.array([1.0, 2.0]))
    c2 = ctrl.observe(np.array([1.0, -1.0]))
    np.testing.assert_allclose(c1, [0.5, 2.0])
    np.testing.assert_allclose(c2, [0.9 * 0.5 + 0.5, 2.0 - 1.0])
    st = ctrl.state
    assert ctrl.kind == "integrator" and ctrl.n_modes == 2
    np.testing.assert_allclose(st["command"], c2)
    ctrl.reset()
    np.testing.assert_allclose(ctrl.state["command"], 0.0)


def test_mismatched_modes_and_bad_parameters():
    ctrl = LeakyIntegrator(3, 0.5, 0.99)
    with pytest.raises(InputError, match=r"shape \(3,\)"):
        ctrl.observe(np.zeros(2))
    with pytest.raises(InputError, match="gain"):
        LeakyIntegrator(3, gain=[0.1, 0.2])
    with pytest.raises(InputError, match="leak"):
        LeakyIntegrator(1, leak=1.5)
    with pytest.raises(InputError, match="kind"):
        make_controller("pid", 1)


def test_stability_limits_and_refusal():
    # tau = 0: z - 1 + g = 0, stable for g < 2 exactly
    assert max_stable_gain(LoopTiming(0.1, 10, 0.0)) == pytest.approx(2.0, abs=1e-6)
    tm = LoopTiming()
    g_max = max_stable_gain(tm)
    # tau = 1.5 ms: z^2 + (0.985 g - 1) z + 0.015 g; at z = -1: 2 - 0.97 g = 0
    assert g_max == pytest.approx(2.0 / 0.97, rel=1e-6)
    require_stable(1.16, 0.46, tm)
    with pytest.raises(InputError, match="unstable.*pole radius"):
        require_stable([0.5, 2.5], [1.0, 1.0], tm)


def test_time_domain_optimiser_refuses_unstable_and_finds_optimum():
    rng = np.random.default_rng(4)
    from wavedriver_sim.physics.disturbances import generate_modal_series

    tm = LoopTiming()
    d = generate_modal_series(2, 60_000, 0.01, 100e-12, 2.0, -2.0, f_max=5.0, rng=rng)
    gains = np.array([0.2, 0.6, 1.0, 1.4, 1.8, 2.2])
    leaks = np.array([0.5, 0.99])
    opt = optimize_time_domain(d, tm, gains=gains, leaks=leaks, refine=False,
                               min_gain_margin=1.0, min_phase_margin_deg=0.0)
    refused = {(g, lk) for g, lk, _ in opt.refused}
    assert (2.2, 0.5) in refused and (2.2, 0.99) in refused
    assert all("unstable" in why for *_, why in opt.refused)
    # every simulated candidate is stable, and the optimum is the best simulated one
    assert np.all(opt.candidates[:, 0] < 2.2)
    assert np.all(opt.residual_rms < 80e-12)
    with pytest.raises(InputError, match="no .*candidate is stable"):
        optimize_time_domain(d, tm, gains=[2.5, 3.0], leaks=[1.0])
    # with the budget's margins (GM > 2.5) the admissible gains are below 2 / 2.5-ish
    opt_m = optimize_time_domain(d, tm, gains=gains, leaks=leaks, refine=False)
    assert np.all(opt_m.gain <= 0.6 + 1e-12)
    assert np.all(opt_m.residual_rms >= opt.residual_rms - 1e-15)


def test_optimize_1d_uses_the_budget():
    params = budget.BudgetParams()
    ref = budget.optimize(params, "grid")
    opt = optimize_1d(params, n_modes=3)
    np.testing.assert_allclose(opt.gain, ref.gain)
    np.testing.assert_allclose(opt.leak, ref.leak)
    np.testing.assert_allclose(opt.residual_rms, ref.output_wfe_pm * 1e-12)


def test_fit_ar2_recovers_coefficients_with_noise_compensation():
    rng = np.random.default_rng(7)
    a1, a2 = 1.6, -0.81  # resonance: poles 0.9 exp(+-i 0.47)
    x = _ar2_series(a1, a2, 1.0, 100_000, rng, n_modes=2)
    m = fit_ar2(x, "least-squares")
    np.testing.assert_allclose(m.a1, a1, atol=0.01)
    np.testing.assert_allclose(m.a2, a2, atol=0.01)
    np.testing.assert_allclose(m.excitation_var, 1.0, rtol=0.02)
    noisy = x + rng.standard_normal(x.shape) * 1.5
    biased = fit_ar2(noisy, "least-squares")
    fixed = fit_ar2(noisy, "yule-walker", noise_var=2.25)
    assert np.all(np.abs(biased.a2 - a2) > 0.05)
    np.testing.assert_allclose(fixed.a1, a1, atol=0.03)
    np.testing.assert_allclose(fixed.a2, a2, atol=0.03)


def test_lqg_kalman_gain_matches_scalar_riccati():
    # AR(1) (a2 = 0): P = a^2 P R / (P + R) + q, K = P / (P + R)
    a, q, r = 0.9, 2e-22, 5e-22
    ctrl = LQGController(1, a, 0.0, q, r, LoopTiming(0.1, 10, 0.0))
    bq = r * (1 - a**2) - q
    p = (-bq + np.sqrt(bq**2 + 4 * q * r)) / 2
    assert ctrl.state["kalman_gain"][0, 0] == pytest.approx(p / (p + r), rel=1e-8)
    # tau = 0: c_k is held over frame k+1 exactly, so the command is a * phi_hat_{k|k}
    c = ctrl.observe(np.array([1e-11]))
    assert c[0] == pytest.approx(a * p / (p + r) * 1e-11, rel=1e-8)


def test_lqg_beats_integrator_on_resonant_ar2():
    """Frame-level AR(2) with a 1.2 Hz resonance (poles 0.95 exp(+-i 2 pi 1.2 Ts)), held per frame."""
    rng = np.random.default_rng(8)
    tm = LoopTiming()
    theta = 2 * np.pi * 1.2 * tm.frame_period
    a1, a2 = 2 * 0.95 * np.cos(theta), -0.95**2
    sigma_n = 5e-12

    def disturbance(n_frames):
        phi = _ar2_series(a1, a2, (10e-12) ** 2, n_frames, rng, n_modes=2)
        return np.repeat(phi, tm.subframes, axis=0)

    n_frames = 3000  # 300 s at 10 Hz each for training and test
    d_train, d_test = disturbance(n_frames), disturbance(n_frames)
    opt = optimize_time_domain(d_train, tm, noise_rms=sigma_n, rng=rng, refine=False,
                               min_gain_margin=1.0, min_phase_margin_deg=0.0)
    # identify the LQG from the integrator's pseudo-open-loop telemetry (noisy)
    telemetry = simulate(opt.controller(), d_train, tm, noise_rms=sigma_n, rng=rng)
    lqg = LQGController.from_pseudo_open_loop(telemetry.pseudo_open_loop(), sigma_n**2, tm)
    np.testing.assert_allclose(lqg.state["a1"], a1, atol=0.05)
    noise = rng.standard_normal((n_frames, 2)) * sigma_n
    r_int = simulate(opt.controller(), d_test, tm, noise=noise, settle_frames=100).band_rms()
    r_lqg = simulate(lqg, d_test, tm, noise=noise, settle_frames=100).band_rms()
    assert np.all(r_lqg < 0.9 * r_int)
