"""Time-domain closed-loop simulator: timing, exact fractional latency, and agreement with the 1D budget."""
import numpy as np
import pytest

from wavedriver_control.controllers.integrator import LeakyIntegrator
from wavedriver_control.model import budget
from wavedriver_control.model.loop_sim import LoopTiming, noise_rms_from_psd, simulate, zoh_average
from wavedriver_sim.errors import InputError
from wavedriver_sim.physics.disturbances import generate_modal_series

pytestmark = pytest.mark.unit


def test_subframe_weights_fractional_latency():
    w = LoopTiming(0.1, 10, 1.5e-3).subframe_weights()
    assert w.shape == (10, 2)
    np.testing.assert_allclose(w.sum(axis=1), 1.0)
    # c_{k-1} starts 1.5 ms into the first 10 ms subframe: 85 % of it, c_{k-2} the rest
    np.testing.assert_allclose(w[0], [0.85, 0.15])
    np.testing.assert_allclose(w[1:], np.tile([1.0, 0.0], (9, 1)))
    # latency a whole number of subframes (20 ms): two subframes still hold c_{k-2}
    w2 = LoopTiming(0.1, 10, 0.02).subframe_weights()
    np.testing.assert_allclose(w2[:, 1], [1, 1, 0, 0, 0, 0, 0, 0, 0, 0])
    # latency longer than a frame: only c_{k-2}, c_{k-3} can be held in frame k
    w3 = LoopTiming(0.1, 10, 0.125).subframe_weights()
    np.testing.assert_allclose(w3[:, 0], 0.0)
    np.testing.assert_allclose(w3[2], [0.0, 0.5, 0.5])


def test_plant_weights_match_budget_discrete_loop():
    for tau in (0.0, 1.5e-3, 0.037, 0.1, 0.163):
        tm = LoopTiming(0.1, 10, tau)
        wbar = tm.plant_weights()
        n, r = divmod(tau / 0.1, 1.0)
        expected = np.zeros(len(wbar))
        expected[int(n)] += 1.0 - r
        if r > 0:
            expected[int(n) + 1] += r
        np.testing.assert_allclose(wbar, expected, atol=1e-12)
        num = np.asarray(budget.discrete_loop(0.1, tau, 1.0, 1.0).num[0][0], dtype=float)
        np.testing.assert_allclose(num[num != 0], expected[expected != 0], atol=1e-9)


def test_step_response_exact_fractional_average():
    """Constant disturbance D, pure integrator g = 1: first correction held from Ts + tau."""
    tm = LoopTiming(0.1, 10, 1.5e-3)
    d = np.full((30, 1), 1.0)
    res = simulate(LeakyIntegrator(1, gain=1.0, leak=1.0), d, tm)
    np.testing.assert_allclose(res.measurements[0], 1.0)
    np.testing.assert_allclose(res.residual[:10, 0], 1.0)
    np.testing.assert_allclose(res.residual[10, 0], 0.15)  # 1.5 ms of 10 ms still uncorrected
    np.testing.assert_allclose(res.residual[11:20, 0], 0.0, atol=1e-15)
    np.testing.assert_allclose(res.measurements[1], 0.015)


def test_zoh_average_of_a_ramp():
    tm = LoopTiming(0.1, 10, 1.5e-3)
    dt = tm.dt
    t_mid = (np.arange(200) + 0.5) * dt  # subframe averages of d(t) = t are the mid-times
    target = zoh_average(t_mid[:, None], tm)
    k = np.arange(len(target))
    expected = (k + 1) * 0.1 + 1.5e-3 + 0.05  # mean of t over [(k+1) Ts + tau, (k+2) Ts + tau)
    np.testing.assert_allclose(target[:, 0], expected, rtol=1e-12)
    assert len(target) == 18  # the last hold interval must end inside the series


def test_open_loop_residual_is_the_disturbance():
    rng = np.random.default_rng(0)
    d = rng.standard_normal((500, 3))
    res = simulate(LeakyIntegrator(3, gain=0.0, leak=1.0), d, LoopTiming())
    np.testing.assert_allclose(res.residual, d)
    np.testing.assert_allclose(res.pseudo_open_loop(), d.reshape(50, 10, 3).mean(axis=1))


@pytest.mark.parametrize("f0, gain, leak", [(2.0, 1.1621, 0.4596), (0.5, 0.5, 0.99), (0.05, 0.8, 0.999)])
def test_integrator_residual_matches_1d_budget(f0, gain, leak):
    """Noise-free integrator: simulated residual over [1/600 s, 5 Hz] vs the 1D continuous model.

    The paper's loop (Ts = 0.1 s, tau = 1.5 ms); 4 modes x 40000 frames (4.4 h each), the input
    normalised to 100 pm over [1/600, 5] Hz with the same spectral shape above 5 Hz.  The first
    pair is the paper's optimum (63 pm).  A 30 % gain error moves the prediction by more than
    twice the 3 % tolerance (checked below).  At higher gains the continuous model's sinc^2
    roll-off of the two zero-order holds departs from the sampled loop (measured: -3.4 % at
    f0 = 0.5 Hz, g = 1), and g = 1.5, l = 0.2 is stable in the 1D model but diverges here.
    """
    params = budget.BudgetParams(ts=0.1, tau=1.5e-3, wfe_in_pm=100.0, f0=f0, alpha=-2.0, mv=-40.0)
    predicted_pm = budget.output_wfe_pm(params, gain, leak)
    d = generate_modal_series(4, 400_000, 0.01, 100e-12, f0, -2.0, f_max=5.0, rng=np.random.default_rng(11))
    res = simulate(LeakyIntegrator(4, gain, leak), d, LoopTiming(0.1, 10, 1.5e-3), settle_frames=300)
    simulated_pm = 1e12 * np.sqrt(np.mean(res.band_rms() ** 2))
    assert simulated_pm == pytest.approx(predicted_pm, rel=0.03)
    # meaningful: a 30 % gain error moves the prediction by more than twice the tolerance
    assert abs(budget.output_wfe_pm(params, 0.7 * gain, leak) / predicted_pm - 1) > 0.06


def test_noise_propagation_matches_exact_discrete_transfer():
    """d = 0: closed-loop measurements are H_rej(z) n, variance sigma^2 (1/pi) int_0^pi |H_rej|^2."""
    tm = LoopTiming(0.1, 10, 1.5e-3)
    g, lk, sigma = 0.8, 0.95, 1e-11
    d = np.zeros((200_000, 2))
    res = simulate(LeakyIntegrator(2, g, lk), d, tm, noise_rms=sigma, rng=np.random.default_rng(3), settle_frames=100)
    w = np.linspace(0, np.pi, 20001)
    zinv = np.exp(-1j * w)
    loop = g / (1 - lk * zinv) * (0.985 * zinv + 0.015 * zinv**2)
    expected = sigma**2 * np.trapezoid(np.abs(1 / (1 + loop)) ** 2, w) / np.pi
    measured = np.var(res.measurements[100:])
    assert measured == pytest.approx(expected, rel=0.02)


def test_noise_rms_from_psd():
    # flat one-sided PSD N up to 1/(2 Ts) integrates to sigma^2 = N / (2 Ts)
    assert noise_rms_from_psd(8e-24, 0.1) == pytest.approx(np.sqrt(8e-24 / 0.2))


def test_unstable_gain_detected_as_divergence():
    d = generate_modal_series(1, 20_000, 0.01, 1e-10, 2.0, -2.0, rng=np.random.default_rng(1))
    res = simulate(LeakyIntegrator(1, gain=2.5, leak=1.0), d, LoopTiming())
    assert res.diverged
    assert "unstable" in res.notes[0]


def test_bad_inputs():
    with pytest.raises(InputError, match="modes"):
        simulate(LeakyIntegrator(2), np.zeros((100, 3)), LoopTiming())
    with pytest.raises(InputError, match="latency"):
        LoopTiming(0.1, 10, -1e-3)
    with pytest.raises(InputError, match="subframes"):
        LoopTiming(0.1, 0, 1e-3)
    with pytest.raises(InputError, match="rng"):
        simulate(LeakyIntegrator(1), np.zeros((100, 1)), LoopTiming(), noise_rms=1e-12)
