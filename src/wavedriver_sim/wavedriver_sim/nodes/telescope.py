"""Telescope node: owns the simulated clock, the disturbances and the correctors (lockstep).

Each base frame it publishes /clock (while anything subscribes to it), the open-loop and residual wavefronts, at the end of an
M1 frame the M1 segment error (averaged over that frame) and, with WaveDriver, at the end of a
photonic-lantern frame the tip/tilt/focus residual the NGS saw (averaged over it); then it waits until the commands answering that frame have
arrived before simulating the next one.  A command that does not come within
``wall_timeout_s`` of wall time stops the run with an error naming the missing loop.
"""
from __future__ import annotations

import json
import time

import numpy as np
from rclpy.duration import Duration
from rclpy.node import Node
from rosgraph_msgs.msg import Clock as ClockMsg
from std_msgs.msg import String
from wavedriver_msgs.msg import ActuatorCommand, ModalCoefficients

from wavedriver_sim.nodes.ros_common import (CLOCK_QOS, DATA_QOS, DONE_TOPIC, LATCHED_QOS, READY_TOPIC, SCENARIO_TOPIC,
                                             Finishing, declare, float64_field, run, steady_clock)
from wavedriver_sim.params import Param
from wavedriver_sim.scenario import n_segment_modes, rates, telemetry_every
from wavedriver_sim.telescope_model import TelescopeConfig, TelescopeModel, basis_names

NAME = "telescope"
SUMMARY = "telescope disturbances, M1 and HBDM correctors, simulated clock (lockstep)"
TABLE = (
    Param("segment_wfe_in_pm", 100.0, "input WFE per M1 segment mode over [1/600 s, band_max_hz], pm rms",
          0.0, 1e6),
    Param("ttf_wfe_in_pm", 100.0, "input WFE per Zernike tip/tilt/focus mode, pm rms", 0.0, 1e6),
    Param("f0_hz", 2.0, "disturbance PSD spectral break, Hz", 0.0, 1e3),
    Param("alpha", -2.0, "disturbance PSD exponent (high-frequency slope 2*alpha for 'gui')", -10.0, -1e-6),
    Param("psd_form", "gui", "disturbance PSD form", choices=("gui", "knee")),
    Param("band_max_hz", 5.0, "upper end of the band the input WFE is normalised over, Hz", 1e-3, 1e5),
    Param("required_nodes", ["recorder"], "nodes whose readiness the run waits for before frame 0"),
)

PROGRESS_EVERY_S = 2.0  # wall time between "progress:" log lines (the launcher shows the latest)

TOPIC_DISTURBANCE = "/telescope/disturbance"
TOPIC_RESIDUAL = "/telescope/residual"
TOPIC_M1_ERROR = "/telescope/m1_error"
TOPIC_NGS_RESIDUAL = "/telescope/ngs_residual"
NGS_BASIS = "zernike_noll"  # coefficients of Noll 2, 3, 4 (first_mode 2)
TOPIC_M1_COMMAND = "/m1/command"
TOPIC_HBDM_COMMAND = "/hbdm/command"


class TelescopeNode(Finishing, Node):
    def __init__(self, **kwargs):
        super().__init__(NAME, **kwargs)
        p = declare(self, TABLE)
        r = rates(p)
        self.rates = r
        self.pupil_basis, self.segment_basis = basis_names(p["pupil"])
        cfg = TelescopeConfig(
            n_segment_modes=n_segment_modes(p), base_rate_hz=r.base_rate_hz, subframes=p["subframes"],
            m1_ratio=r.m1_ratio, hbdm=r.hbdm, tau_s=p["tau_s"], duration_s=p["duration_s"], seed=p["seed"],
            segment_wfe_m=p["segment_wfe_in_pm"] * 1e-12, ttf_wfe_m=p["ttf_wfe_in_pm"] * 1e-12,
            f0_hz=p["f0_hz"], alpha=p["alpha"], psd_form=p["psd_form"], band_max_hz=p["band_max_hz"],
            ngs_ratio=r.pl_ratio)
        self.params = p
        self.get_logger().info(f"generating {cfg.n_frames * cfg.subframes} subframes x {cfg.n_modes} modes")
        self.model = TelescopeModel(cfg)
        self.timeout_s = p["wall_timeout_s"]
        self.startup_timeout_s = p["startup_timeout_s"]
        self.required = set(p["required_nodes"])
        self.ready: set[str] = set()
        self.pub_clock = self.create_publisher(ClockMsg, "/clock", CLOCK_QOS)
        self.pub_dist = self.create_publisher(ModalCoefficients, TOPIC_DISTURBANCE, DATA_QOS)
        self.pub_res = self.create_publisher(ModalCoefficients, TOPIC_RESIDUAL, DATA_QOS)
        self.pub_m1e = self.create_publisher(ModalCoefficients, TOPIC_M1_ERROR, DATA_QOS)
        self.pub_ngs = self.create_publisher(ModalCoefficients, TOPIC_NGS_RESIDUAL, DATA_QOS)
        self.pub_scenario = self.create_publisher(String, SCENARIO_TOPIC, LATCHED_QOS)
        self.pub_done = self.create_publisher(String, DONE_TOPIC, LATCHED_QOS)
        self.create_subscription(ActuatorCommand, TOPIC_M1_COMMAND, self._on_m1, DATA_QOS)
        if r.hbdm:
            self.create_subscription(ActuatorCommand, TOPIC_HBDM_COMMAND, self._on_hbdm, DATA_QOS)
        self.create_subscription(String, READY_TOPIC, lambda m: self.ready.add(m.data), LATCHED_QOS)
        self.waiting: dict[tuple[str, int], str] = {}
        self.started = False
        self.last_progress = time.monotonic()
        self.frames_done = 0
        self.next_progress_log = 0.0
        self.create_timer(0.05, self._watchdog, clock=steady_clock())

    # --- lockstep ------------------------------------------------------------------------
    def _watchdog(self) -> None:
        if self.finished:
            return
        if not self.started:
            if self.required <= self.ready:
                self._start()
            elif time.monotonic() - self.last_progress > self.startup_timeout_s:
                self._fail(f"nodes not ready after {self.startup_timeout_s:g} s: "
                           f"{', '.join(sorted(self.required - self.ready))}")
            return
        now = time.monotonic()
        if now >= self.next_progress_log:
            n, rate = self.model.n_frames, self.rates.base_rate_hz
            self.get_logger().info(f"progress: frame {self.frames_done} of {n} "
                                   f"({self.frames_done / rate:.0f} of {n / rate:g} s simulated)")
            self.next_progress_log = now + PROGRESS_EVERY_S
        if self.waiting and now - self.last_progress > self.timeout_s:
            missing = ", ".join(f"{topic} for frame {frame} (from {who})"
                                for (topic, frame), who in sorted(self.waiting.items()))
            self._fail(f"stalled: no {missing} within {self.timeout_s:g} s wall time")

    def _fail(self, message: str) -> None:
        self.get_logger().error(message)
        self.finish(3)

    def _start(self) -> None:
        self.started = True
        self.t_start = time.monotonic()
        scenario = {**self.params, "n_segment_modes": self.model.config.n_segment_modes,
                    "base_rate_hz": self.rates.base_rate_hz, "m1_ratio": self.rates.m1_ratio,
                    "pl_ratio": self.rates.pl_ratio, "hbdm": self.rates.hbdm, "n_frames": self.model.n_frames,
                    "pupil_basis": self.pupil_basis, "segment_basis": self.segment_basis}
        self.pub_scenario.publish(String(data=json.dumps(scenario)))
        self.get_logger().info(f"all nodes ready; running {self.model.n_frames} frames "
                               f"at {self.rates.base_rate_hz:g} Hz")
        self._advance()

    def _advance(self) -> None:
        """Simulate the next frame and publish it: what the sensors wait for first, the records last."""
        out = self.model.step()
        stamp_ns = out.t_end_ns
        if self.rates.hbdm:
            self.waiting[(TOPIC_HBDM_COMMAND, out.frame)] = "hbdm_loop"
        self.pub_res.publish(self._modal(out.frame, stamp_ns, self.pupil_basis, out.residual))
        if out.m1_frame is not None:
            self.waiting[(TOPIC_M1_COMMAND, out.m1_frame)] = "m1_metrology_loop"
            self.pub_m1e.publish(self._modal(out.m1_frame, stamp_ns, self.segment_basis, out.m1_error))
        if out.ngs_frame is not None:
            self.pub_ngs.publish(self._modal(out.ngs_frame, stamp_ns, NGS_BASIS, out.ngs_residual, first_mode=2))
        self.pub_dist.publish(self._modal(out.frame, stamp_ns, self.pupil_basis, out.disturbance))
        if self.pub_clock.get_subscription_count():  # ticks for whoever uses sim time (none in the graph)
            clock = ClockMsg()
            clock.clock.sec, clock.clock.nanosec = divmod(stamp_ns, 1_000_000_000)
            self.pub_clock.publish(clock)
        self.last_progress = time.monotonic()

    def _modal(self, frame: int, stamp_ns: int, basis: str, coeffs: np.ndarray, first_mode: int = 0
               ) -> ModalCoefficients:
        msg = ModalCoefficients(frame=frame, basis=basis, first_mode=first_mode, coefficients=float64_field(coeffs))
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
        msg.header.frame_id = "pupil"
        return msg

    def _on_command(self, topic: str, msg: ActuatorCommand, apply) -> None:
        key = (topic, msg.frame)
        if key not in self.waiting:
            self._fail(f"unexpected {topic} for frame {msg.frame}; waiting for {sorted(self.waiting)}")
            return
        apply(msg.frame, np.asarray(msg.command))
        del self.waiting[key]
        if not self.waiting:
            self.frames_done = self.model.frame
            if self.model.done:
                self._complete_run()
            else:
                self._advance()

    def _on_m1(self, msg: ActuatorCommand) -> None:
        self._on_command(TOPIC_M1_COMMAND, msg, self.model.apply_m1)

    def _on_hbdm(self, msg: ActuatorCommand) -> None:
        self._on_command(TOPIC_HBDM_COMMAND, msg, self.model.apply_hbdm)

    def _complete_run(self) -> None:
        n, r = self.model.n_frames, self.rates
        m1 = n // r.m1_ratio
        p = self.params
        expected = {TOPIC_DISTURBANCE: n, TOPIC_RESIDUAL: n, TOPIC_M1_ERROR: m1, TOPIC_M1_COMMAND: m1,
                    "/m1/measurement": m1,
                    "/m1/telemetry": m1 // telemetry_every(p["m1_rate_hz"], p)}
        if r.hbdm:
            expected.update({TOPIC_HBDM_COMMAND: n, "/hbdm/telemetry": n // telemetry_every(r.base_rate_hz, p),
                             "/lgs/state": n, "/lgs_wfs/measurement": n,
                             TOPIC_NGS_RESIDUAL: n // r.pl_ratio, "/pl_wfs/measurement": n // r.pl_ratio})
        self.pub_done.publish(String(data=json.dumps({"frames": n, "expected": expected})))
        # Stay until every subscriber (the recorder above all) has every sample: a publisher that
        # exits takes its unacknowledged samples with it.
        for pub in (self.pub_clock, self.pub_dist, self.pub_res, self.pub_m1e, self.pub_ngs, self.pub_scenario,
                    self.pub_done):
            if not pub.wait_for_all_acked(Duration(seconds=self.timeout_s)):
                self.get_logger().warning(f"{pub.topic_name}: not acknowledged by every subscriber "
                                          f"within {self.timeout_s:g} s")
        wall = time.monotonic() - self.t_start
        sim = n / r.base_rate_hz
        self.get_logger().info(f"run complete: {n} frames, {sim:g} s simulated in {wall:.2f} s wall after start-up "
                               f"(real-time factor {sim / wall:.1f}x, {1e3 * wall / n:.2f} ms per lockstep frame)")
        self.finish(0)


def main(argv=None) -> int:
    import sys
    sys.exit(run(TelescopeNode, NAME, SUMMARY, TABLE, argv))
