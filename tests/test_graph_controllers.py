"""Loop controllers in the node graph: integrator -> LQG-AR(2) switch, NN from saved weights, bad values."""
from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("rclpy")

from graph_runs import band_rms, launch, read_bag  # noqa: E402
from wavedriver_control.controllers.integrator import LeakyIntegrator  # noqa: E402
from wavedriver_control.model.loop_defaults import NODE_DEFAULTS  # noqa: E402
from wavedriver_control.model.loop_sim import LoopTiming, simulate  # noqa: E402
from wavedriver_control.nodes.loop_common import LoopController, load_nn, loop_timing  # noqa: E402
from wavedriver_sim.bag.read import iter_raw  # noqa: E402
from wavedriver_sim.errors import InputError  # noqa: E402
from wavedriver_sim.graph.messages import typestore  # noqa: E402
from wavedriver_sim.physics.disturbances import generate_modal_series  # noqa: E402

pytestmark = pytest.mark.graph

TS, TAU = 0.1, 1.5e-3  # m1_only: 10 Hz M1 loop, 1.5 ms latency
IDENTIFY = 300
M1_RUN = ["m1_only", "--duration", "90"]


def telemetry(bag) -> list:
    """LoopTelemetry messages of /m1/telemetry ordered by frame."""
    store = typestore()
    msgs = [store.deserialize_cdr(data, msgtype) for _, msgtype, _, data in iter_raw(bag, ["/m1/telemetry"])]
    return sorted(msgs, key=lambda m: m.frame)


def frame_rms(values: np.ndarray) -> np.ndarray:
    return np.sqrt(np.mean(values**2, axis=1))


# ----------------------------------------------------------------------------- adapter, no ROS traffic
def test_pol_weights_are_the_telescope_zoh():
    """Frame k sees (1 - tau/Ts) c_{k-1} + (tau/Ts) c_{k-2}: the command answering frame k lands tau after its end."""
    np.testing.assert_allclose(loop_timing(TS, TAU).plant_weights(), [1 - TAU / TS, TAU / TS], rtol=1e-12)


def test_lqg_switch_sees_the_true_pseudo_open_loop():
    """After the switch the LQG's commands are the AR(2) hold-interval prediction from the true POL data.

    With a noiseless WFS the Kalman posterior is [POL_k, POL_{k-1}] exactly, so
    c_k = row . [POL_k, POL_{k-1}], row the first row of (1 - f) A + f A^2 (f = tau/Ts).  A switch that
    forgot the integrator's commands in effect (POL_k = m_k) would miss this by the whole correction.
    """
    rng = np.random.default_rng(4)
    timing = LoopTiming(TS, 10, TAU)
    n_modes, n_frames = 6, 400
    d = generate_modal_series(n_modes, n_frames * 10, TS / 10, 100e-12, 2.0, -2.0, f_max=5.0, rng=rng)
    ctrl = LoopController("lqg", n_modes, loop_timing(TS, TAU), gain=1.1, leak=0.5, identify_frames=IDENTIFY,
                          noise_var=0.0)
    res = simulate(ctrl, d, timing)
    assert ctrl.kind == "lqg" and not res.diverged
    pol = res.pseudo_open_loop()
    f = TAU / TS
    for k in range(IDENTIFY, IDENTIFY + 5):
        for i, (a1, a2) in enumerate(zip(ctrl.active.model.a1, ctrl.active.model.a2)):
            a = np.array([[a1, a2], [1.0, 0.0]])
            row = ((1 - f) * a + f * a @ a)[0]
            assert res.commands[k, i] == pytest.approx(row @ pol[[k, k - 1], i], rel=1e-4, abs=1e-16), (k, i)
    # the integrator was in the loop before the switch
    integ = simulate(LeakyIntegrator(n_modes, 1.1, 0.5), d, timing)
    np.testing.assert_array_equal(res.commands[:IDENTIFY], integ.commands[:IDENTIFY])


# ----------------------------------------------------------------------------- graph runs over DDS
@pytest.fixture(scope="module")
def lqg_and_integrator_bags(tmp_path_factory):
    from conftest import fresh_ros_env
    root = tmp_path_factory.mktemp("ctrl")
    lqg = launch(fresh_ros_env(), root / "lqg", *M1_RUN, "--set", "m1_metrology_loop.controller=lqg",
                 "--set", f"m1_metrology_loop.identify_frames={IDENTIFY}")
    assert lqg.returncode == 0, lqg.stderr
    integ = launch(fresh_ros_env(), root / "int", *M1_RUN)
    assert integ.returncode == 0, integ.stderr
    return root / "lqg", root / "int"


def test_m1_loop_switches_to_lqg_and_performs_like_the_integrator(lqg_and_integrator_bags):
    lqg_path, int_path = lqg_and_integrator_bags
    tel = telemetry(lqg_path)
    kinds = np.array([m.controller_type for m in tel])
    frames = np.array([m.frame for m in tel])
    assert (kinds[frames < IDENTIFY] == "integrator").all() and (kinds[frames >= IDENTIFY] == "lqg").all()
    assert len(tel) == 900
    kalman = np.array(tel[-1].gain)
    assert kalman.shape == (111,) and np.all((kalman > 0) & (kalman <= 1.0)) and len(tel[-1].leak) == 0
    gain, leak = NODE_DEFAULTS["m1_metrology"]  # the identification phase runs the default integrator
    assert np.array(tel[0].gain) == pytest.approx(gain) and np.array(tel[0].leak) == pytest.approx(leak)

    lqg, integ = read_bag(lqg_path).streams, read_bag(int_path).streams
    e_lqg, e_int = lqg["/telescope/m1_error"].values, integ["/telescope/m1_error"].values
    # same seed: identical until the first LQG command lands (it answers frame IDENTIFY)
    np.testing.assert_array_equal(e_lqg[:IDENTIFY + 1], e_int[:IDENTIFY + 1])
    after_lqg, after_int = band_rms(e_lqg[IDENTIFY:], 1 / TS), band_rms(e_int[IDENTIFY:], 1 / TS)
    open_loop = band_rms(lqg["/telescope/disturbance"].values[IDENTIFY:, :111], 1 / TS)
    print(f"after the switch: LQG {after_lqg * 1e12:.1f} pm, integrator {after_int * 1e12:.1f} pm, "
          f"open loop {open_loop * 1e12:.1f} pm")
    assert after_lqg < 1.2 * after_int and after_lqg < 0.8 * open_loop
    # bumpless: the first LQG frames are no worse than the loop's steady state
    assert frame_rms(e_lqg[IDENTIFY + 1:IDENTIFY + 6]).max() < 1.3 * np.sqrt(np.mean(e_int[IDENTIFY:] ** 2))


def test_m1_pseudo_open_loop_relation_holds_in_the_bag(lqg_and_integrator_bags):
    """m1_error_k + (1 - tau/Ts) c_{k-1} + (tau/Ts) c_{k-2} is the frame-averaged disturbance (to rounding)."""
    s = read_bag(lqg_and_integrator_bags[0]).streams
    err, cmd = s["/telescope/m1_error"].values, s["/m1/command"].values
    dist = s["/telescope/disturbance"].values[:, :111]
    pol = err.copy()
    for p, w in enumerate(loop_timing(TS, TAU).plant_weights(), start=1):
        pol[p:] += w * cmd[:-p]
    assert np.max(np.abs(pol - dist)) < 1e-9 * np.std(dist)


def test_bad_controller_values_are_refused_before_any_node_starts(tmp_path, ros_env):
    run = launch(ros_env, tmp_path / "bag", "m1_only", "--duration", "5", "--set", "m1_metrology_loop.controller=foo")
    assert run.returncode == 2, run.stderr
    assert "not one of integrator, lqg, nn" in run.stderr and "[launch] scenario" not in run.stderr, run.stderr
    assert not (tmp_path / "bag").exists()
    # the same validation (what launch runs before starting anything), in process
    from wavedriver_sim.graph.manifest import load
    tables = load().tables
    from wavedriver_sim.graph.launch.plan import resolve_scenario
    from wavedriver_sim.graph.scenario import load_scenario
    for setting, words in (("nn_weights=/no/such/weights.pt", "file not found"),
                           ("identify_frames=5", "outside the allowed range"),
                           ("controller=LQG", "not one of")):
        with pytest.raises(InputError, match=words):
            load_scenario(resolve_scenario("m1_only"), tables(), [f"m1_metrology_loop.{setting}"])
    with pytest.raises(InputError, match="hbdm_loop.ttf_controller"):
        load_scenario(resolve_scenario("default"), tables(), ["hbdm_loop.ttf_controller=pid"])


def test_m1_loop_runs_a_saved_nn_controller(tmp_path, ros_env):
    pytest.importorskip("torch")
    from wavedriver_control.controllers import nn

    rng = np.random.default_rng(5)
    timing = LoopTiming(TS, 10, TAU)
    d = generate_modal_series(16, 1500 * 10, TS / 10, 100e-12, 2.0, -2.0, f_max=5.0, rng=rng)
    config = nn.NNTrainConfig(hidden=(32, 32), n_history=10, epochs=3, rounds=1, seed=0)
    ctrl, _ = nn.train_supervised(d, timing, LeakyIntegrator(16, 1.1, 0.5), noise_rms=1e-12, rng=rng, config=config)
    weights = tmp_path / "nn.pt"
    ctrl.save(weights)

    run = launch(ros_env, tmp_path / "bag", "m1_only", "--duration", "20", "--set", "m1_metrology_loop.controller=nn",
                 "--set", f"m1_metrology_loop.nn_weights={weights}")
    assert run.returncode == 0, run.stderr
    tel = telemetry(tmp_path / "bag")
    assert len(tel) == 200 and {m.controller_type for m in tel} == {"nn"} and len(tel[0].gain) == 0
    s = read_bag(tmp_path / "bag").streams
    closed = band_rms(s["/telescope/m1_error"].values[50:], 1 / TS)
    open_loop = band_rms(s["/telescope/disturbance"].values[50:, :111], 1 / TS)
    print(f"NN in the M1 loop: closed loop {closed * 1e12:.1f} pm, open loop {open_loop * 1e12:.1f} pm")
    assert np.isfinite(closed) and closed < 0.8 * open_loop, (closed, open_loop)



def test_nn_weights_that_do_not_fit_are_refused(tmp_path):
    torch = pytest.importorskip("torch")
    from wavedriver_control.controllers.nn import NNController

    with pytest.raises(InputError, match="needs nn_weights"):
        load_nn("", 111)
    bad = tmp_path / "bad.pt"
    bad.write_text("not a torch file")
    with pytest.raises(InputError, match="not an NNController weights file"):
        load_nn(str(bad), 111)
    good = tmp_path / "good.pt"
    NNController(3, n_history=4, hidden=(8,)).save(good)
    assert load_nn(str(good), 111).n_modes == 111  # one network shared by every mode
    blob = torch.load(good, weights_only=True)
    blob["n_history"] = 5
    torch.save(blob, tmp_path / "history.pt")
    with pytest.raises(InputError, match="history length n_history=5"):
        load_nn(str(tmp_path / "history.pt"), 111)
    timed = tmp_path / "timed.pt"  # the trainings record the loop timing they learned
    NNController(3, n_history=4, hidden=(8,), trained_for=loop_timing(TS, TAU)).save(timed)
    assert load_nn(str(timed), 111, timing=loop_timing(TS, TAU)).trained_for.frame_period == TS
    with pytest.raises(InputError, match="trained for a 10 Hz loop with tau 1.5 ms; this loop runs at 100 Hz"):
        load_nn(str(timed), 111, timing=loop_timing(0.01, TAU))


def test_telemetry_window_summarises_the_frames_it_closes():
    """One message per ``every`` frames: the last frame, the frame count, rms over frames of the quadrature sums."""
    from wavedriver_control.nodes.loop_common import TelemetryWindow

    ctrl = LoopController("integrator", 2, loop_timing(TS, TAU), gain=0.5, leak=0.99, identify_frames=IDENTIFY)
    window = TelemetryWindow("hbdm", [ctrl], 100.0, every=3)
    measured = np.array([[3.0, 4.0], [0.0, 0.0], [1.0, 0.0], [2.0, 0.0]])  # quadrature sums 25, 0, 1, 4
    out = [window.add(k, k, m, 2 * m) for k, m in enumerate(measured)]
    assert out[0] is None and out[1] is None and out[3] is None
    msg = out[2]
    assert (msg.frame, msg.n_frames, msg.loop_id, msg.rate_hz) == (2, 3, "hbdm", 100.0)
    assert msg.measured_rms == pytest.approx(np.sqrt(26 / 3)) and msg.command_rms == pytest.approx(2 * np.sqrt(26 / 3))
    assert list(msg.gain) == [0.5, 0.5] and list(msg.leak) == [0.99, 0.99]
