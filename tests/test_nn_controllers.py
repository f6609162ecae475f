"""NN controllers (skipped without PyTorch): features, training losses fall, weights round-trip.

PyTorch (about 2 s to import) is imported by the fixtures, so collecting this module costs the
pytest workers that do not run it nothing."""
import numpy as np
import pytest

from wavedriver_control.controllers import make_controller
from wavedriver_control.controllers.integrator import LeakyIntegrator
from wavedriver_control.controllers.loop import LoopController
from wavedriver_control.model.loop_sim import LoopTiming, simulate
from wavedriver_sim.errors import InputError
from wavedriver_sim.physics.disturbances import generate_modal_series

pytestmark = pytest.mark.unit


@pytest.fixture(scope="module")
def torch():
    return pytest.importorskip("torch")


@pytest.fixture(scope="module")
def nn(torch):
    """wavedriver_control.controllers.nn (it imports torch)."""
    from wavedriver_control.controllers import nn
    return nn


TINY = dict(hidden=(16, 16), n_history=5, epochs=6, batch_size=64, lr=3e-3, rounds=1, seed=1, threads=1)


def _disturbance(n_frames=600, n_modes=2, seed=0):
    return generate_modal_series(n_modes, n_frames * 10, 0.01, 100e-12, 2.0, -2.0, f_max=5.0,
                                 rng=np.random.default_rng(seed))


def test_features_match_the_controller_buffers(nn, torch):
    ctrl = nn.NNController(2, scale=1e-10, n_history=3, hidden=(4,))
    rng = np.random.default_rng(0)
    meas = rng.standard_normal((8, 2)) * 1e-10
    cmds = np.array([ctrl.observe(m) for m in meas])
    feats = nn.loop_features(meas, cmds, 3)
    # frame 7's input: m_7, m_6, m_5, m_4 and the commands before it, c_6, c_5, c_4
    expected = np.concatenate([meas[7:3:-1].T, cmds[6:3:-1].T], axis=1)
    np.testing.assert_allclose(feats[-1], expected)
    np.testing.assert_allclose(ctrl.state["measurement_buffer"], meas[7:3:-1].T)
    # the policy sees exactly those features: its output for them is the last command
    with torch.no_grad():
        out = ctrl.policy(torch.as_tensor(feats[-1] / 1e-10, dtype=torch.float32))[:, 0].numpy() * 1e-10
    np.testing.assert_allclose(out, cmds[-1], rtol=1e-5)


def test_mode_mismatch_and_factory(nn):
    ctrl = make_controller("nn", 3, n_history=4, hidden=(8,))
    assert ctrl.kind == "nn" and ctrl.n_modes == 3
    with pytest.raises(InputError, match=r"shape \(3,\)"):
        ctrl.observe(np.zeros(2))


def test_a_loop_controller_refuses_a_file_that_is_not_nn_weights(torch, tmp_path):
    bad = tmp_path / "bad.pt"
    bad.write_text("not a torch file")
    with pytest.raises(InputError, match="not an NNController weights file"):
        LoopController("nn", 2, LoopTiming(), gain=0.5, leak=0.999, nn_weights=str(bad))


def test_supervised_loss_falls_and_weights_round_trip(nn, tmp_path):
    d = _disturbance()
    ctrl, log = nn.train_supervised(d, LoopTiming(), LeakyIntegrator(2, 1.16, 0.46), noise_rms=5e-12,
                                    rng=np.random.default_rng(2), config=nn.NNTrainConfig(**TINY))
    assert log.loss[-1] < 0.7 * log.loss[0]
    path = tmp_path / "policy.pt"
    ctrl.save(path)
    again = nn.NNController.load(path, 2)
    assert (again.trained_for.frame_period, again.trained_for.latency) == (LoopTiming().frame_period,
                                                                           LoopTiming().latency)
    m = np.array([3e-11, -2e-11])
    np.testing.assert_allclose(again.observe(m), ctrl.observe(m), rtol=1e-6)
    res = simulate(ctrl, d, LoopTiming(), settle_frames=50)
    assert not res.diverged


def test_ddpg_dynamics_and_policy_losses_fall(nn):
    d = _disturbance(seed=3)
    ctrl, log = nn.train_ddpg(d, LoopTiming(), LeakyIntegrator(2, 1.16, 0.46), noise_rms=5e-12,
                              rng=np.random.default_rng(4), config=nn.NNTrainConfig(**TINY))
    assert log.dynamics_loss[-1] < 0.7 * log.dynamics_loss[0]
    assert log.loss[-1] < log.loss[0]
    assert isinstance(ctrl, nn.NNController)


def test_seeded_training_is_reproducible(nn, torch):
    d = _disturbance(n_frames=300)
    cfg = nn.NNTrainConfig(**{**TINY, "epochs": 2})
    a, _ = nn.train_supervised(d, LoopTiming(), LeakyIntegrator(2, 1.0, 0.5), rng=np.random.default_rng(5), config=cfg)
    b, _ = nn.train_supervised(d, LoopTiming(), LeakyIntegrator(2, 1.0, 0.5), rng=np.random.default_rng(5), config=cfg)
    for pa, pb in zip(a.policy.parameters(), b.policy.parameters()):
        torch.testing.assert_close(pa, pb)
