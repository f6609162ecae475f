"""High-bandwidth DM loop (WaveDriver): segment modes from the LGS WFS, tip/tilt/focus from the PL.

Each base frame it waits for the LGS WFS measurement of that frame and, when a PL frame ends
with it, the PL measurement too; then it updates the segment-mode controller (base rate) and,
at PL frames, the tip/tilt/focus controller (PL rate, held in between), and publishes the HBDM
command (full wavefront vector) and telemetry.  With ``ttf_from_pl`` false the tip/tilt/focus
come from the LGS WFS instead, which sees the spacecraft's motion there.

Controllers (see :mod:`.loop_common`): ``controller`` for the segment modes (Ts = 1/hbdm_rate_hz),
``ttf_controller`` for tip/tilt/focus (Ts = 1/pl_rate_hz from the PL, else the base frame), both
with the run's latency tau_s.  The LQG's measurement noise variance is estimated per mode as the
mean square of the WFS's noisy minus noiseless reconstructions over the identification window
(the WFS nodes publish both): the photon noise as it reaches the modes, after the reconstructor.
What this loop calls pseudo-open loop is its own open loop: the disturbance minus the M1
correction (the LGS sees the M1 loop's residual), which the M1 loop sets independently of this one
(with ``m1_compensation`` split the segment controller's output is the total correction, so its
pseudo-open loop is the disturbance itself).

The segment modes go through :class:`wavedriver_control.controllers.offload.HbdmSegmentStage`: with
``m1_compensation`` split the HBDM applies the controller's total correction minus the M1 command
in effect from the same instant (it waits for m1/command at each M1 frame end), so the M1 moves the
correction between the mirrors without touching the residual; the shared ``hbdm_stroke_pm`` clamps the
command (anti-windup; the telescope stops the mirror at the same range).  Every M1 frame it publishes
hbdm/offload, its mean segment position over the frame, which the M1 loop integrates in offload mode.

Diagnostics: both controllers (``controller``/``gain``/``leak`` of the segment modes, ``ttf_*`` of
tip/tilt/focus), each one's divergence flag (``segments_diverging`` on the LGS WFS segment measurement,
``ttf_diverging`` on the tip/tilt/focus input) and ``diverging`` (either), ``m1_compensation``, and the stroke
over the window: the segment command's rms (pm, per mode, over the frames) and peak |command|, with
``hbdm_stroke_pm`` > 0 the fraction of samples at that range.
"""
from __future__ import annotations

import sys
from typing import Any

import numpy as np

from wavedriver_control.controllers.offload import COMPENSATIONS, HbdmSegmentStage
from wavedriver_control.nodes.loop_common import (
    IDENTIFY_FRAMES,
    ActuatorCommand,
    DivergenceWatch,
    LoopController,
    TelemetryWindow,
    command_msg,
    controller_params,
    controller_values,
    loop_timing,
    runtime_gains,
)
from wavedriver_sim.graph import diagnostics, messages
from wavedriver_sim.graph.node import GraphNode, run
from wavedriver_sim.graph.params import Param
from wavedriver_sim.graph.scenario import n_segment_modes, telemetry_every
from wavedriver_sim.physics.telescope_model import N_TTF, basis_names

ModalCoefficients = messages.MessageType("wavedriver_msgs/msg/ModalCoefficients")


class HbdmLoop(GraphNode):
    NAME = "hbdm_loop"
    SUMMARY = "high-bandwidth DM loop driven by the LGS WFS (segments) and the PL NGS WFS (tip/tilt/focus)"
    TABLE = (*controller_params("hbdm_segments", what="segment-mode "), IDENTIFY_FRAMES,
             *controller_params("hbdm_ttf", "ttf_", "tip/tilt/focus (per PL frame when ttf_from_pl) "),
             Param("ttf_from_pl", True, "take tip/tilt/focus from the PL NGS sensor (true) or the LGS WFS (false)"),
             Param("m1_compensation", "none", "segment modes: none (the controller drives the HBDM) or split (the "
                   "controller's output is the total correction; the HBDM applies it minus the M1 command in effect, "
                   "so the M1 only moves the correction from the HBDM to M1)", choices=COMPENSATIONS))
    RUNTIME = ("gain", "leak", "ttf_gain", "ttf_leak")

    def configure(self) -> None:
        p = self.p
        self.n_seg = n_segment_modes(p)
        self.rate_hz = self.rates.base_rate_hz
        self.ttf_from_pl = p["ttf_from_pl"]
        self.basis = basis_names(p["pupil"])[0]
        tau, log = p["tau_s"], self.get_logger()
        self.seg = LoopController(p["controller"], self.n_seg, loop_timing(1.0 / self.rate_hz, tau),
                                  gain=p["gain"], leak=p["leak"], identify_frames=p["identify_frames"],
                                  nn_weights=p["nn_weights"], logger=log, name=f"{self.NAME} segments")
        ttf_rate = p["pl_rate_hz"] if self.ttf_from_pl else self.rate_hz
        self.ttf = LoopController(p["ttf_controller"], N_TTF, loop_timing(1.0 / ttf_rate, tau),
                                  gain=p["ttf_gain"], leak=p["ttf_leak"], identify_frames=p["identify_frames"],
                                  nn_weights=p["ttf_nn_weights"], logger=log, name=f"{self.NAME} tip/tilt/focus")
        self.stage = HbdmSegmentStage(self.seg, self.rates.m1_ratio, compensation=p["m1_compensation"],
                                      stroke_m=p["hbdm_stroke_pm"] * 1e-12)
        self.segment_basis = basis_names(p["pupil"])[1]
        self.ttf_command = np.zeros(N_TTF)
        self.lgs: dict[int, Any] = {}  # frame -> lgs_wfs/measurement (WfsMeasurement)
        self.pl: dict[int, Any] = {}  # PL frame -> pl_wfs/measurement
        self.m1: dict[int, np.ndarray] = {}  # M1 frame -> m1/command (used with split)
        self.next_frame = 0
        self.watch_seg, self.watch_ttf = DivergenceWatch(), DivergenceWatch()
        self.strokes = diagnostics.Pending()  # the segment commands since the last report
        self.last_strokes = np.zeros((0, self.n_seg))  # the segment commands of the last report window with frames
        self.telemetry = TelemetryWindow("hbdm", [self.seg, self.ttf], self.rate_hz,
                                         telemetry_every(self.rate_hz, p))
        self.pub_cmd = self.publisher("hbdm/command")
        self.pub_tel = self.publisher("hbdm/telemetry")
        self.pub_offload = self.publisher("hbdm/offload")
        self.subscribe("lgs_wfs/measurement", self._on_lgs)
        self.subscribe("pl_wfs/measurement", self._on_pl)  # ignored unless ttf_from_pl
        self.subscribe("m1/command", self._on_m1)  # ignored unless m1_compensation is split

    def on_runtime_parameters(self, values: dict) -> None:
        runtime_gains(values, {"": self.seg, "ttf_": self.ttf})

    def _on_lgs(self, msg) -> None:
        self.lgs[msg.frame] = msg
        self._try_step()

    def _on_pl(self, msg) -> None:
        if self.ttf_from_pl:
            self.pl[msg.frame] = msg
            self._try_step()

    def _on_m1(self, msg) -> None:
        if self.stage.compensation == "split":
            self.m1[msg.frame] = np.array(msg.command)
            self._try_step()

    def _try_step(self) -> None:
        """Run every frame whose inputs are all in (frames strictly in order)."""
        while self.next_frame in self.lgs:
            k = self.next_frame
            pl_frame = (k + 1) // self.rates.pl_ratio - 1 if (k + 1) % self.rates.pl_ratio == 0 else None
            if self.ttf_from_pl and pl_frame is not None and pl_frame not in self.pl:
                return
            m1_frame = self.stage.needs_m1(k)
            if m1_frame is not None and m1_frame not in self.m1:
                return
            lgs_msg = self.lgs.pop(k)
            lgs, clean = lgs_msg.coefficients, lgs_msg.noiseless_coefficients
            clean = clean if clean.size == lgs.size else None
            seg_command, offload = self.stage.step(k, lgs[:self.n_seg], None if clean is None else clean[:self.n_seg],
                                                   self.m1.pop(m1_frame) if m1_frame is not None else None)
            if not self.ttf_from_pl:
                self.ttf_command = self.ttf.observe(lgs[self.n_seg:], None if clean is None else clean[self.n_seg:])
                if self.reporting:
                    self.watch_ttf.add(lgs[self.n_seg:])
            elif pl_frame is not None:
                pl = self.pl.pop(pl_frame)
                self.ttf_command = self.ttf.observe(pl.coefficients, pl.noiseless_coefficients)
                if self.reporting:
                    self.watch_ttf.add(pl.coefficients)
            command = np.concatenate((seg_command, self.ttf_command))
            stamp_ns = round((k + 1) * 1e9 / self.rate_hz)
            self.send(self.pub_cmd, command_msg(stamp_ns, ActuatorCommand.HBDM, k, self.basis, command))
            for m1_frame_done, mean in offload:
                self.send(self.pub_offload, ModalCoefficients(
                    header=messages.header(stamp_ns, "pupil"), frame=m1_frame_done, basis=self.segment_basis,
                    first_mode=0, coefficients=messages.float64s(mean)))
            telemetry = self.telemetry.add(stamp_ns, k, lgs, command)
            if telemetry is not None:
                self.send(self.pub_tel, telemetry)
            self.progress.handled(k, stamp_ns)
            if self.reporting:  # kept until the next report
                self.watch_seg.add(lgs[:self.n_seg])
                self.strokes.add(seg_command)
            self.next_frame += 1

    def diagnose(self):
        seg = controller_values(self.seg, self.watch_seg)
        ttf = controller_values(self.ttf, self.watch_ttf, "ttf_")
        seg[3] = ("segments_diverging", seg[3][1])
        diverging = self.watch_seg.diverging or self.watch_ttf.diverging
        stacked = self.strokes.take()
        if stacked:  # a report with no frames since the last one (the run over) repeats the last window's figures
            self.last_strokes = stacked[0]
        x = self.last_strokes
        values = [*seg, *ttf, ("diverging", diverging), ("m1_compensation", self.stage.compensation),
                  ("stroke_rms_pm", 1e12 * float(np.sqrt(np.mean(x**2))) if x.size else float("nan")),
                  ("stroke_peak_pm", 1e12 * float(np.max(np.abs(x))) if x.size else float("nan"))]
        if self.stage.stroke_m > 0:
            values.append(("at_range_fraction", float(np.mean(np.abs(x) >= self.stage.stroke_m * (1 - 1e-9)))
                           if x.size else float("nan")))
        if diverging:
            which = " and ".join(w for w, d in (("segments", self.watch_seg.diverging),
                                                ("tip/tilt/focus", self.watch_ttf.diverging)) if d)
            return diagnostics.ERROR, f"diverging ({which}): the measured residual is more than " \
                f"{self.watch_seg.factor:g} x its lowest window", values
        return diagnostics.OK, "", values


def main(argv=None) -> int:
    sys.exit(run(HbdmLoop, argv))
