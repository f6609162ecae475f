"""Helpers: a simulated integrator loop (wavedriver_control.model.loop_sim) and a bag of it, written with the
project's bag writer as the graph records one (no ROS runtime).

The bag holds what ``analyze`` reads of an HBDM-only run: /telescope/disturbance and /telescope/residual (frame
means at the base rate), /lgs_wfs/measurement (noisy and noiseless), /hbdm/command, /hbdm/telemetry (the loop's
rate, gains and leaks every 10 frames) and the scenario (custom data and topic), with the segment modes of two
segments (the global piston projected out) and tip/tilt/focus, all on the same leaky integrator.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from conftest import write_bag
from wavedriver_control.controllers.integrator import LeakyIntegrator
from wavedriver_control.model.loop_sim import LoopTiming, simulate
from wavedriver_sim.bag.read import SCENARIO_KEY
from wavedriver_sim.graph.messages import typestore
from wavedriver_sim.physics.disturbances import generate_modal_series

W = "wavedriver_msgs/msg/"


@dataclass(frozen=True)
class SimulatedLoop:
    """Frame means (n_frames, n_modes) m of a simulated loop: disturbance, residual, the WFS's measurement and its
    noise, the commands; and the loop's parameters."""

    disturbance: np.ndarray
    residual: np.ndarray
    measurement: np.ndarray
    noise: np.ndarray
    commands: np.ndarray
    rate_hz: float
    latency_s: float
    gain: float
    leak: float


def simulated_loop(n_modes: int = 9, n_frames: int = 3000, rate_hz: float = 100.0, latency_s: float = 1.5e-3,
                   gain: float = 0.6, leak: float = 0.99, noise_pm: float = 0.3, seed: int = 4,
                   subframes: int = 10) -> SimulatedLoop:
    """A leaky-integrator loop on ``n_modes`` independent modes of the budget's input (100 pm per mode, f0 2 Hz,
    alpha -2) with white WFS noise of ``noise_pm`` per frame, at ``subframes`` physics steps per frame."""
    rng = np.random.default_rng(seed)
    timing = LoopTiming(frame_period=1.0 / rate_hz, subframes=subframes, latency=latency_s)
    dist = generate_modal_series(n_modes, n_frames * subframes, timing.dt, 100e-12, 2.0, -2.0, rng=rng)
    noise = rng.standard_normal((n_frames, n_modes)) * noise_pm * 1e-12
    run = simulate(LeakyIntegrator(n_modes, gain=gain, leak=leak), dist, timing, noise=noise)
    mean = lambda x: x.reshape(n_frames, subframes, n_modes).mean(axis=1)  # noqa: E731
    return SimulatedLoop(disturbance=mean(dist), residual=mean(run.residual), measurement=run.measurements,
                         noise=noise, commands=run.commands, rate_hz=rate_hz, latency_s=latency_s, gain=gain,
                         leak=leak)


def _header(store, t_ns: int):
    Time = store.types["builtin_interfaces/msg/Time"]
    return store.types["std_msgs/msg/Header"](stamp=Time(sec=t_ns // 10**9, nanosec=t_ns % 10**9), frame_id="pupil")


def loop_bag(path: Path, loop: SimulatedLoop, n_segment_modes: int = 6, telemetry_every: int = 10) -> dict:
    """Write ``loop`` as an HBDM-only run's bag at ``path``; returns its scenario."""
    store = typestore()
    n_frames, n_modes = loop.residual.shape
    scenario = {"scenario_name": "loop-sim", "seed": 4, "duration_s": n_frames / loop.rate_hz,
                "n_segment_modes": n_segment_modes, "base_rate_hz": loop.rate_hz, "m1_rate_hz": loop.rate_hz / 10,
                "pl_rate_hz": loop.rate_hz / 100, "hbdm": True, "tau_s": loop.latency_s, "n_frames": n_frames}
    text = json.dumps(scenario)
    types = {"/scenario": W + "Scenario", "/telescope/disturbance": W + "ModalCoefficients",
             "/telescope/residual": W + "ModalCoefficients", "/lgs_wfs/measurement": W + "WfsMeasurement",
             "/hbdm/command": W + "ActuatorCommand", "/hbdm/telemetry": W + "LoopTelemetry"}
    messages = [("/scenario", 0, store.serialize_cdr(store.types[W + "Scenario"](
        header=_header(store, 0), name="loop-sim", parameters_json=text), W + "Scenario"))]
    frame_ns = int(round(1e9 / loop.rate_hz))
    for k in range(n_frames):
        t = (k + 1) * frame_ns
        h = _header(store, t)
        for topic, values in (("/telescope/disturbance", loop.disturbance[k]),
                              ("/telescope/residual", loop.residual[k])):
            messages.append((topic, t, store.serialize_cdr(store.types[W + "ModalCoefficients"](
                header=h, frame=k, basis="b", first_mode=0, coefficients=values), W + "ModalCoefficients")))
        messages.append(("/lgs_wfs/measurement", t, store.serialize_cdr(store.types[W + "WfsMeasurement"](
            header=h, sensor_id="lgs", wfs_type="zwfs", frame=k, basis="b", first_mode=0,
            coefficients=loop.measurement[k], noiseless_coefficients=loop.measurement[k] - loop.noise[k],
            photons_per_frame=1e6, exposure_time=1 / loop.rate_hz, photon_noise=True), W + "WfsMeasurement")))
        messages.append(("/hbdm/command", t, store.serialize_cdr(store.types[W + "ActuatorCommand"](
            header=h, actuator=1, frame=k, basis="b", first_mode=0, command=loop.commands[k]), W + "ActuatorCommand")))
        if (k + 1) % telemetry_every == 0:
            messages.append(("/hbdm/telemetry", t, store.serialize_cdr(store.types[W + "LoopTelemetry"](
                header=h, loop_id="hbdm", controller_type="integrator", frame=k, n_frames=telemetry_every,
                rate_hz=loop.rate_hz, gain=np.full(n_modes, loop.gain), leak=np.full(n_modes, loop.leak),
                measured_rms=0.0, command_rms=0.0), W + "LoopTelemetry")))
    write_bag(path, types, messages, custom={SCENARIO_KEY: text})
    return scenario
