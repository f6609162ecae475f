"""LoopController (wavedriver_control.controllers.loop) on its own: no rclpy, a frame-level closed loop."""
from __future__ import annotations

import logging
import subprocess
import sys

import numpy as np
import pytest

from wavedriver_control.controllers.integrator import LeakyIntegrator
from wavedriver_control.controllers.loop import LoopController, load_nn, loop_timing
from wavedriver_sim.errors import InputError

pytestmark = pytest.mark.unit

TS, TAU = 0.01, 1.5e-3  # 100 Hz loop, 1.5 ms latency
IDENTIFY = 300
N_MODES, N_FRAMES = 4, 1200
NOISE_RMS = 3e-11  # m per frame


def ar2_disturbance(rng, radius=0.98, cycles_per_frame=0.02, excitation_rms=1e-10) -> np.ndarray:
    """Frame-averaged disturbance (N_FRAMES, N_MODES) m: one AR(2) resonance per mode."""
    a1, a2 = 2 * radius * np.cos(2 * np.pi * cycles_per_frame), -radius**2
    e = rng.normal(0.0, excitation_rms, (N_FRAMES, N_MODES))
    d = np.zeros_like(e)
    for k in range(2, N_FRAMES):
        d[k] = a1 * d[k - 1] + a2 * d[k - 2] + e[k]
    return d


def closed_loop(ctrl, d: np.ndarray, noise: np.ndarray):
    """Residuals and commands (N_FRAMES, N_MODES) m: frame k sees wbar_0 c_{k-1} + wbar_1 c_{k-2}."""
    w = loop_timing(TS, TAU).plant_weights()
    held = np.zeros((len(d) + 2, d.shape[1]))  # held[k + 2] = c_k
    residual, command = np.zeros_like(d), np.zeros_like(d)
    for k in range(len(d)):
        residual[k] = d[k] - w[0] * held[k + 1] - w[1] * held[k]
        command[k] = held[k + 2] = ctrl.observe(residual[k] + noise[k], residual[k])
    return residual, command


class Integrator(LeakyIntegrator):
    """The bare library integrator, taking (and ignoring) the noiseless reconstruction."""

    def observe(self, measurement, noiseless=None):
        return super().observe(measurement)


def rms(x) -> float:
    return float(np.sqrt(np.mean(np.square(x))))


def make(kind: str, **kw) -> LoopController:
    return LoopController(kind, N_MODES, loop_timing(TS, TAU), gain=0.5, leak=0.999, identify_frames=IDENTIFY, **kw)


def test_library_module_does_not_import_rclpy():
    code = ("import sys, wavedriver_control.controllers.loop; "
            "print(sorted(m for m in sys.modules if m.split('.')[0] in ('rclpy', 'wavedriver_msgs')))")
    run = subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, text=True, timeout=60)
    assert run.stdout.strip() == "[]"


def test_integrator_kind_is_the_leaky_integrator():
    rng = np.random.default_rng(0)
    d, noise = ar2_disturbance(rng), rng.normal(0.0, NOISE_RMS, (N_FRAMES, N_MODES))
    ctrl = make("integrator")
    _, commands = closed_loop(ctrl, d, noise)
    _, reference = closed_loop(Integrator(N_MODES, 0.5, 0.999), d, noise)
    np.testing.assert_array_equal(commands, reference)
    assert ctrl.kind == "integrator"
    assert ctrl.telemetry_gains() == ([0.5] * N_MODES, [0.999] * N_MODES)


def test_lqg_switch_estimates_the_noise_and_is_bumpless(caplog):
    rng = np.random.default_rng(1)
    d, noise = ar2_disturbance(rng), rng.normal(0.0, NOISE_RMS, (N_FRAMES, N_MODES))
    ctrl = make("lqg", logger=logging.getLogger("test.loop"))
    with caplog.at_level(logging.INFO, logger="test.loop"):
        res_lqg, cmd_lqg = closed_loop(ctrl, d, noise)
    res_int, cmd_int = closed_loop(Integrator(N_MODES, 0.5, 0.999), d, noise)
    assert ctrl.kind == "lqg" and "switched to LQG-AR(2) after 300 frames" in caplog.text
    # the integrator answers frames 0..IDENTIFY-1, the LQG every frame from IDENTIFY on
    np.testing.assert_array_equal(cmd_lqg[:IDENTIFY], cmd_int[:IDENTIFY])
    assert not np.allclose(cmd_lqg[IDENTIFY], cmd_int[IDENTIFY], rtol=1e-3, atol=0)
    # noise variance from the noisy minus noiseless reconstructions over the window
    np.testing.assert_allclose(np.sqrt(ctrl.active.noise_var), NOISE_RMS, rtol=0.25)
    # bumpless: the frames right after the switch are already better than the integrator's
    first = slice(IDENTIFY + 1, IDENTIFY + 11)
    print(f"after the switch: LQG {rms(res_lqg[first]) * 1e12:.0f} pm, integrator {rms(res_int[first]) * 1e12:.0f}"
          f" pm, disturbance {rms(d[first]) * 1e12:.0f} pm")
    assert rms(res_lqg[first]) < rms(res_int[first]) and rms(res_lqg[first]) < 0.3 * rms(d[first])
    assert rms(res_lqg[IDENTIFY + 10:]) < 0.5 * rms(res_int[IDENTIFY + 10:])
    gain, leak = ctrl.telemetry_gains()
    assert len(gain) == N_MODES and leak == [] and all(0 < g <= 1 for g in gain)


def test_lqg_forms_the_true_pseudo_open_loop_across_the_switch():
    """Noiseless WFS: the Kalman posterior is [POL_k, POL_{k-1}] = [d_k, d_{k-1}], so the command is
    c_k = row . [d_k, d_{k-1}], row the first row of (1 - f) A + f A^2 (f = tau/Ts).  A switch that
    forgot the integrator's commands still in effect would take the residual for the POL."""
    d = ar2_disturbance(np.random.default_rng(2))
    ctrl = make("lqg", noise_var=0.0)
    _, commands = closed_loop(ctrl, d, np.zeros_like(d))
    f = TAU / TS
    for i, (a1, a2) in enumerate(zip(ctrl.active.model.a1, ctrl.active.model.a2)):
        a = np.array([[a1, a2], [1.0, 0.0]])
        row = ((1 - f) * a + f * a @ a)[0]
        for k in range(IDENTIFY, IDENTIFY + 5):
            assert commands[k, i] == pytest.approx(row @ d[[k, k - 1], i], rel=1e-6), (k, i)


def test_lqg_without_a_noise_estimate_stays_on_the_integrator(caplog):
    rng = np.random.default_rng(3)
    d = ar2_disturbance(rng)
    ctrl = make("lqg", logger=logging.getLogger("test.loop"))
    w = loop_timing(TS, TAU).plant_weights()
    held = np.zeros((2, N_MODES))
    with caplog.at_level(logging.ERROR, logger="test.loop"):
        for k in range(IDENTIFY + 5):  # no noiseless reconstructions passed
            c = ctrl.observe(d[k] - w @ held)
            held = np.vstack([c, held[:-1]])
    assert ctrl.kind == "integrator" and ctrl.requested == "integrator"
    assert "no noiseless reconstructions" in caplog.text


def test_bad_kinds_and_nn_weights_are_refused(tmp_path):
    with pytest.raises(InputError, match="controller must be one of integrator, lqg, nn, got 'pid'"):
        make("pid")
    with pytest.raises(InputError, match="needs nn_weights"):
        make("nn")
    with pytest.raises(InputError, match="nn_weights file not found"):
        load_nn(str(tmp_path / "missing.pt"), N_MODES)
    # a file that is not NN weights: tests/test_nn_controllers.py (it needs torch)
