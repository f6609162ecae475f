"""The diagnostics' figures without ROS: rate windows, sigma_n so far, value texts, the divergence flag, the CDR
of a DiagnosticArray, the launcher's progress line."""
from __future__ import annotations

import math
import time

import numpy as np
import pytest

from wavedriver_control.controllers.divergence import FACTOR, DivergenceWatch
from wavedriver_sim.graph import diagnostics
from wavedriver_sim.graph.launch.runner import progress_line

pytestmark = pytest.mark.unit


def test_rate_window_gives_simulated_and_wall_rates_and_the_real_time_factor():
    progress = diagnostics.Progress()
    window = diagnostics.RateWindow(10.0)
    assert window.close(10.5, progress) == {"rate_sim_hz": 0.0, "rate_wall_hz": 0.0, "real_time_factor": 0.0}
    progress.handled(49, 500_000_000)  # frames 0..49 of a 100 Hz loop, 0.5 s simulated, in 0.1 s wall
    assert window.close(10.6, progress) == pytest.approx({"rate_sim_hz": 100.0, "rate_wall_hz": 500.0,
                                                          "real_time_factor": 5.0})
    progress.handled(149, 1_500_000_000)  # 100 more frames, 1 s simulated, in 0.5 s wall
    assert window.close(11.1, progress) == pytest.approx({"rate_sim_hz": 100.0, "rate_wall_hz": 200.0,
                                                          "real_time_factor": 2.0})
    values = dict(diagnostics.common_values("active", progress, {"rate_sim_hz": 100.0, "rate_wall_hz": 200.0,
                                                                 "real_time_factor": 2.0}, 1_530_000_000, 100.0))
    assert values["lag_s"] == pytest.approx(0.03) and values["lag_frames"] == 3 and values["frame"] == 149


def test_noise_so_far_is_the_rms_of_noisy_minus_noiseless_over_frames_and_modes():
    noise = diagnostics.NoiseSoFar()
    assert math.isnan(noise.rms)
    rng = np.random.default_rng(3)
    clean = rng.standard_normal((200, 5))
    noisy = clean + 2e-12 * rng.standard_normal((200, 5))
    for a, b in zip(noisy, clean, strict=True):
        noise.add(a, b)
    assert noise.rms == pytest.approx(float(np.sqrt(np.mean((noisy - clean) ** 2))), rel=1e-9)


def test_values_are_texts():
    assert [diagnostics.text(v) for v in (True, np.bool_(False), 0.1234567891, 3, float("nan"), "x")] == [
        "true", "false", "0.123457", "3", "nan", "x"]
    assert diagnostics.spread([0.5, 0.5]) == "0.5" and diagnostics.spread([0.2, 0.6, 0.4]) == "0.2..0.6"
    assert diagnostics.spread([]) == "-"


def test_a_diagnostic_array_round_trips_through_cdr():
    status = diagnostics.Status("hbdm_loop", "/sim2", diagnostics.ERROR, "diverging", [("gain", 0.5), ("x", True)])
    data = diagnostics.encode(1_234_000_000, [status, diagnostics.Status("recorder: /a", "/sim2")])
    from wavedriver_sim.graph.messages import cdr_leading_stamp_ns
    assert cdr_leading_stamp_ns(data) == 1_234_000_000
    back = diagnostics.decode(data)
    assert back[0] == diagnostics.Status("hbdm_loop", "/sim2", 2, "diverging", [("gain", "0.5"), ("x", "true")])
    assert back[1].name == "recorder: /a" and back[1].level == diagnostics.OK


def test_a_stable_loop_is_not_flagged_and_a_growing_one_is():
    rng = np.random.default_rng(1)
    watch = DivergenceWatch()
    assert watch.check() is False  # no frames yet
    for level in (100e-12, 12e-12, 11e-12, 15e-12, 11e-12):  # converging, then a gain change
        for _ in range(50):
            watch.add(level * rng.standard_normal(111))
        assert watch.check() is False
    assert watch.best == pytest.approx(11e-12, rel=0.05)
    grow = DivergenceWatch()
    verdicts = []
    for k in range(8):
        for _ in range(50):
            grow.add(11e-12 * 2.0**k * rng.standard_normal(111))  # doubling every window
        verdicts.append(grow.check())
    assert verdicts == [False] * 4 + [True] * 4  # 16 x the first window: more than FACTOR
    assert FACTOR == 10.0


def test_zeros_are_not_divergence_and_a_non_finite_measurement_is():
    watch = DivergenceWatch()
    for _ in range(3):
        watch.add(np.zeros(5))
        assert watch.check() is False
    watch.add(np.array([np.inf, 0.0]))
    assert watch.check() is True
    watch.add(np.array([np.nan]))
    assert watch.check() is True


class _Status:
    n_frames, duration, frame = 2000, 20.0, 700


def test_the_progress_line_takes_the_real_time_factor_and_the_furthest_behind_from_the_diagnostics():
    t0 = time.monotonic() - 3.2
    reports = {"telescope": {"real_time_factor": "5.43", "lag_s": "0", "rate_sim_hz": "100"},
               "pl_wfs": {"lag_s": "0.9", "rate_sim_hz": "1"},  # within its own 1 s frame: not behind
               "recorder": {"lag_s": "0.25", "rate_sim_hz": "100"},
               "recorder: /telescope/residual": {"messages": "3"}}
    line = progress_line(_Status(), t0, reports, "telescope")
    assert line == ("[launch] running: frame 700 of 2000 (7 of 20 s simulated), 3 s wall, 5.4x real time; "
                    "furthest behind: recorder 0.24 s")
    assert progress_line(None, t0) == "[launch] running: starting up, 3 s wall"
