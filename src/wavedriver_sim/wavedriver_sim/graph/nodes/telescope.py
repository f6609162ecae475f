"""Telescope node: owns the simulated clock, the disturbances and the correctors (lockstep).

Configure synthesises the run's disturbance; activation (last in the graph) publishes the
scenario and starts frame 0.  Each base frame it publishes ``clock``, the open-loop and residual
wavefronts, at the end of an M1 frame the M1 segment error (averaged over that frame) and, with
WaveDriver, at the end of a photonic-lantern frame the tip/tilt/focus residual the NGS saw; then
it waits until the commands the manifest says answer that frame have arrived before simulating
the next one.  A command that does not come within ``wall_timeout_s`` of steady time stops the
run: ``run_status`` FAILED, naming the missing loop.  ``run_status`` reports progress once per
simulated second and COMPLETE at the end.  Its diagnostics add the run's frames, its state and the commands
it waits for.
"""
from __future__ import annotations

import json
import sys
import time

import numpy as np

from wavedriver_sim.graph import diagnostics, messages
from wavedriver_sim.graph.node import STOP, GraphNode, run, steady_clock
from wavedriver_sim.graph.params import Param
from wavedriver_sim.graph.scenario import n_segment_modes
from wavedriver_sim.physics.telescope_model import TelescopeConfig, TelescopeModel, basis_names

NGS_BASIS = "zernike_noll"  # coefficients of Noll 2, 3, 4 (first_mode 2)
Clock = messages.MessageType("rosgraph_msgs/msg/Clock")
ModalCoefficients = messages.MessageType("wavedriver_msgs/msg/ModalCoefficients")
RunStatus = messages.MessageType("wavedriver_msgs/msg/RunStatus")
Scenario = messages.MessageType("wavedriver_msgs/msg/Scenario")
STATUS_EVERY_S = 1.0  # simulated time between RUNNING statuses


class TelescopeNode(GraphNode):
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
        Param("segment_drift_pm_per_s", 0.0, "linear drift of every segment mode (a slow thermal drift of the "
              "segments; sign per mode drawn from the seed), pm/s", 0.0, 1e6),
        Param("scenario_name", "", "name of the scenario (recorded with the parameters)"),
    )

    def configure(self) -> None:
        p, r = self.p, self.rates
        self.pupil_basis, self.segment_basis = basis_names(p["pupil"])
        cfg = TelescopeConfig(
            n_segment_modes=n_segment_modes(p), base_rate_hz=r.base_rate_hz, subframes=p["subframes"],
            m1_ratio=r.m1_ratio, hbdm=r.hbdm, tau_s=p["tau_s"], duration_s=p["duration_s"], seed=p["seed"],
            segment_wfe_m=p["segment_wfe_in_pm"] * 1e-12, ttf_wfe_m=p["ttf_wfe_in_pm"] * 1e-12,
            f0_hz=p["f0_hz"], alpha=p["alpha"], psd_form=p["psd_form"], band_max_hz=p["band_max_hz"],
            ngs_ratio=r.pl_ratio, segment_drift_m_per_s=p["segment_drift_pm_per_s"] * 1e-12,
            hbdm_stroke_m=p["hbdm_stroke_pm"] * 1e-12)
        self.get_logger().info(f"generating {cfg.n_frames * cfg.subframes} subframes x {cfg.n_modes} modes")
        with STOP.interruptible():  # seconds for a long run; writes nothing
            self.model = TelescopeModel(cfg)
        self._stop_logged = False
        self.pub_clock = self.publisher("clock")
        self.pub_scenario = self.publisher("scenario")
        self.pub_status = self.publisher("run_status")
        self.pub_dist = self.publisher("telescope/disturbance")
        self.pub_res = self.publisher("telescope/residual")
        self.pub_m1e = self.publisher("telescope/m1_error")
        self.pub_ngs = self.publisher("telescope/ngs_residual") if r.hbdm else None
        # The commands that answer a frame, from the manifest: topic -> (per, the corrector it drives)
        self.commands = {}
        for topic in self.manifest.consumed_by(self.NAME, r, {}):
            self.commands[topic.name] = (topic.per, self.model.corrector(topic.applies or ""))
            self.subscribe(topic.name, lambda msg, name=topic.name: self._on_command(name, msg))
        self.waiting: dict[tuple[str, int], str] = {}
        self.producers = {t: self.manifest.topic(t).producers[0] for t in self.commands}
        self.started = self.finished = False
        self.run_state, self.failure = "starting", ""
        self.last_progress = time.monotonic()
        self.status_every = max(1, round(STATUS_EVERY_S * r.base_rate_hz))
        self.next_status_frame = self.status_every
        self.create_timer(0.05, self._watchdog, clock=steady_clock())

    def activate(self) -> None:
        r = self.rates
        scenario = {**self.p, "n_segment_modes": self.model.config.n_segment_modes,
                    "base_rate_hz": r.base_rate_hz, "m1_ratio": r.m1_ratio, "pl_ratio": r.pl_ratio,
                    "hbdm": r.hbdm, "n_frames": self.model.n_frames, "pupil_basis": self.pupil_basis,
                    "segment_basis": self.segment_basis}
        msg = Scenario(header=messages.header(0), name=self.p["scenario_name"], parameters_json=json.dumps(scenario))
        self.send(self.pub_scenario, msg)
        self._status(RunStatus.STARTING, f"running {self.model.n_frames} frames at {r.base_rate_hz:g} Hz")
        self.get_logger().info(f"graph wired; running {self.model.n_frames} frames at {r.base_rate_hz:g} Hz")
        self._start_timer = self.create_timer(0.0, self._start, clock=steady_clock())

    def _start(self) -> None:
        self.destroy_timer(self._start_timer)
        self.started = True
        self.run_state = "running"
        self.t_start = time.monotonic()
        self._advance()

    # --- lockstep ------------------------------------------------------------------------
    def _status(self, state: int, message: str = "") -> None:
        frame = self.model.frame
        msg = RunStatus(header=messages.header(round(frame * 1e9 / self.rates.base_rate_hz)),
                        node=self.get_fully_qualified_name(), state=state, frame=frame,
                        n_frames=self.model.n_frames, duration=self.model.n_frames / self.rates.base_rate_hz,
                        message=message)
        self.send(self.pub_status, msg)

    def _watchdog(self) -> None:
        if not self.started or self.finished:
            return
        if self.waiting and time.monotonic() - self.last_progress > self.p["wall_timeout_s"]:
            missing = ", ".join(f"{topic} for frame {frame} (from {who})"
                                for (topic, frame), who in sorted(self.waiting.items()))
            self._fail(f"stalled: no {missing} within {self.p['wall_timeout_s']:g} s wall time")

    def _fail(self, message: str) -> None:
        self.get_logger().error(message)
        self.finished = True
        self.run_state, self.failure = "failed", message
        self._status(RunStatus.FAILED, message)

    def _advance(self) -> None:
        """Simulate the next frame and publish it: what the sensors wait for first, the records last."""
        out = self.model.step()
        stamp_ns = out.t_end_ns
        frames = {"base": out.frame, "m1": out.m1_frame}
        for topic, (per, _) in self.commands.items():
            if frames.get(per) is not None:
                self.waiting[(topic, frames[per])] = self.producers[topic]
        self.send(self.pub_res, self._modal(out.frame, stamp_ns, self.pupil_basis, out.residual))
        if out.m1_frame is not None:
            self.send(self.pub_m1e, self._modal(out.m1_frame, stamp_ns, self.segment_basis, out.m1_error))
        if out.ngs_frame is not None:
            self.send(self.pub_ngs, self._modal(out.ngs_frame, stamp_ns, NGS_BASIS, out.ngs_residual, first_mode=2))
        self.send(self.pub_dist, self._modal(out.frame, stamp_ns, self.pupil_basis, out.disturbance))
        self.send(self.pub_clock, Clock(clock=messages.stamp(stamp_ns)))
        self.last_progress = time.monotonic()
        self.progress.handled(out.frame, stamp_ns)

    @staticmethod
    def _modal(frame: int, stamp_ns: int, basis: str, coeffs: np.ndarray, first_mode: int = 0):
        return ModalCoefficients(header=messages.header(stamp_ns, "pupil"), frame=frame, basis=basis,
                                 first_mode=first_mode, coefficients=messages.float64s(coeffs))

    def _on_command(self, topic: str, msg) -> None:
        if self.finished:
            return
        key = (topic, msg.frame)
        if key not in self.waiting:
            self._fail(f"unexpected {topic} for frame {msg.frame}; waiting for {sorted(self.waiting)}")
            return
        self.commands[topic][1](msg.frame, msg.command)
        del self.waiting[key]
        if not self.waiting:
            if self.model.frame >= self.next_status_frame:
                self._status(RunStatus.RUNNING)
                self.next_status_frame += self.status_every
            if self.model.done:
                self._complete_run()
            else:
                self._advance()

    def _complete_run(self) -> None:
        # No wait for acknowledgements here: the node stays up until the launcher shuts it down, which it
        # does once the recorder has counted every expected message (and a stopping node waits for them:
        # GraphNode.flush).
        n = self.model.n_frames
        wall = time.monotonic() - self.t_start
        sim = n / self.rates.base_rate_hz
        self.get_logger().info(f"run complete: {n} frames, {sim:g} s simulated in {wall:.2f} s wall after start-up "
                               f"(real-time factor {sim / wall:.1f}x, {1e3 * wall / n:.2f} ms per lockstep frame)")
        self.finished = True
        self.run_state = "complete"
        self._status(RunStatus.COMPLETE, f"{n} frames, {sim:g} s simulated")

    def report_time_ns(self) -> int:
        """The end of the newest frame: the /clock this node published last (its own clock reads it back later)."""
        return self.progress.stamp_ns

    def diagnose(self):
        """The run's frames, its state and the commands awaited now (topic/frame)."""
        level = diagnostics.ERROR if self.run_state == "failed" else diagnostics.OK
        waiting = ", ".join(f"{topic}/{frame}" for topic, frame in sorted(self.waiting)) or "-"
        return level, self.failure, [("n_frames", self.model.n_frames), ("run_state", self.run_state),
                                     ("waiting_for", waiting)]

    def close(self) -> None:
        """Log how many frames were published (once; the SIGINT test checks the bag holds them all)."""
        if self._configured and not self._stop_logged:
            self._stop_logged = True
            self.get_logger().info(f"stopped: {self.model.frame} frames published")


def main(argv=None) -> int:
    sys.exit(run(TelescopeNode, argv))
