"""M1 loop: commands the segments at the M1 rate from its laser metrology or from the HBDM's offload.

Input telescope/m1_error (true segment error averaged over the metrology frame) plus white
metrology noise (``metrology_noise_pm`` rms per mode per frame, seeded); output m1/command,
m1/telemetry and m1/measurement (what the metrology measured, with the noiseless truth, so the
analysis measures its sigma_n as for the WFSs).  ``mode`` (:class:`wavedriver_control.controllers.offload.M1Stage`)
chooses what the controller integrates: ``metrology`` the metrology (M1 on its own error, blind to the
HBDM), ``offload`` the HBDM's mean segment position over the M1 frame (hbdm/offload: woofer-tweeter, the
M1 takes over what the HBDM holds; needs the HBDM and the integrator), ``off`` nothing (zero command).
The metrology is measured and published in every mode; an M1 frame's command goes out once its
m1_error (the frame's clock) and, in offload mode, its hbdm/offload are in.  Controller per
``controller`` (see :mod:`.loop_common`), at Ts = 1/m1_rate_hz with the run's latency tau_s; the LQG uses
the known metrology noise variance (metrology_noise_pm)^2 per mode.  Its diagnostics add the controller, gain,
leak, mode, the divergence flag (on the controller's input) and the command's rms over the window.
"""
from __future__ import annotations

import sys

import numpy as np

from wavedriver_control.controllers.offload import M1_MODES, M1Stage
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
    stamp_ns_of,
)
from wavedriver_sim.errors import require
from wavedriver_sim.graph import diagnostics, messages
from wavedriver_sim.graph.node import GraphNode, run
from wavedriver_sim.graph.params import Param
from wavedriver_sim.graph.scenario import n_segment_modes, telemetry_every

SEED_OFFSET = 101  # this node's random stream: seed + SEED_OFFSET
WfsMeasurement = messages.MessageType("wavedriver_msgs/msg/WfsMeasurement")


class M1MetrologyLoop(GraphNode):
    NAME = "m1_metrology_loop"
    SUMMARY = "internal laser-metrology loop on M1 segment modes (default 10 Hz)"
    TABLE = (*controller_params("m1_metrology"), IDENTIFY_FRAMES,
             Param("metrology_noise_pm", 0.0, "metrology sensing noise per segment mode per frame, pm rms",
                   0.0, 1e6),
             Param("mode", "metrology", "what the controller integrates: metrology (the M1 error its laser metrology "
                   "measures), offload (the HBDM's mean segment position over the M1 frame, hbdm/offload: "
                   "woofer-tweeter; integrator only, needs the HBDM) or off (zero command)", choices=M1_MODES))
    RUNTIME = ("gain", "leak")

    def configure(self) -> None:
        p = self.p
        self.n_modes = n_segment_modes(p)
        self.noise_m = p["metrology_noise_pm"] * 1e-12
        self.rng = np.random.default_rng(p["seed"] + SEED_OFFSET)
        self.rate_hz = p["m1_rate_hz"]
        self.controller = LoopController(
            p["controller"], self.n_modes, loop_timing(1.0 / self.rate_hz, p["tau_s"]), gain=p["gain"],
            leak=p["leak"], identify_frames=p["identify_frames"], noise_var=self.noise_m**2,
            nn_weights=p["nn_weights"], logger=self.get_logger(), name=self.NAME)
        mode = p["mode"]
        require(mode != "offload" or self.rates.hbdm, f"{self.NAME}.mode offload integrates the HBDM's position: "
                "it needs the HBDM loop (hbdm_rate_hz > 0)")
        require(mode != "offload" or p["controller"] == "integrator",
                f"{self.NAME}.mode offload runs the integrator (controller {p['controller']!r} models the metrology)")
        self.stage = M1Stage(mode, self.controller)
        self.watch = DivergenceWatch()
        self.commands = diagnostics.Pending()  # the commands since the last report
        self.telemetry = TelemetryWindow("m1_metrology", [self.controller], self.rate_hz,
                                         telemetry_every(self.rate_hz, p))
        self.pub_cmd = self.publisher("m1/command")
        self.pub_tel = self.publisher("m1/telemetry")
        self.pub_meas = self.publisher("m1/measurement")
        self.errors: dict[int, object] = {}  # M1 frame -> telescope/m1_error (ModalCoefficients)
        self.offloads: dict[int, np.ndarray] = {}  # M1 frame -> hbdm/offload coefficients
        self.subscribe("telescope/m1_error", self._on_error)
        if self.rates.hbdm:  # the HBDM publishes its offload whatever the mode; it waits for this reader
            self.subscribe("hbdm/offload", self._on_offload)

    def on_runtime_parameters(self, values: dict) -> None:
        runtime_gains(values, {"": self.controller})

    def _on_error(self, msg) -> None:
        """``msg``: the telescope's m1_error (ModalCoefficients)."""
        self.errors[msg.frame] = msg
        self._try_step(msg.frame)

    def _on_offload(self, msg) -> None:
        """``msg``: the HBDM's mean segment position over an M1 frame (ModalCoefficients)."""
        if self.stage.mode == "offload":
            self.offloads[msg.frame] = np.array(msg.coefficients)
            self._try_step(msg.frame)

    def _try_step(self, frame: int) -> None:
        if frame not in self.errors or (self.stage.mode == "offload" and frame not in self.offloads):
            return
        msg = self.errors.pop(frame)
        truth = msg.coefficients
        measured = truth + self.noise_m * self.rng.standard_normal(truth.size) if self.noise_m else truth
        command, control_input = self.stage.step(measured, self.offloads.pop(frame, None))
        stamp_ns = stamp_ns_of(msg)
        cmd = command_msg(stamp_ns, ActuatorCommand.M1_SEGMENTS, msg.frame, msg.basis, command)
        self.send(self.pub_cmd, cmd)
        meas = WfsMeasurement(header=msg.header, sensor_id="m1_metrology", wfs_type="laser_metrology",
                              frame=msg.frame, basis=msg.basis, first_mode=msg.first_mode,
                              coefficients=messages.float64s(measured), noiseless_coefficients=messages.float64s(truth),
                              photons_per_frame=0.0,
                              exposure_time=1.0 / self.rate_hz, photon_noise=False)
        self.send(self.pub_meas, meas)
        telemetry = self.telemetry.add(stamp_ns, msg.frame, control_input, command)
        if telemetry is not None:
            self.send(self.pub_tel, telemetry)
        self.progress.handled(msg.frame, stamp_ns)
        if self.reporting:  # kept until the next report
            self.watch.add(control_input)
            self.commands.add(command)

    def diagnose(self):
        values = controller_values(self.controller, self.watch)
        stacked = self.commands.take()
        rms = float(np.sqrt(np.mean(stacked[0] ** 2))) if stacked else float("nan")
        values += [("mode", self.stage.mode), ("command_rms_pm", 1e12 * rms)]
        if self.watch.diverging:
            return diagnostics.ERROR, f"diverging: measured {1e12 * self.watch.last:.3g} pm rms, more than " \
                f"{self.watch.factor:g} x its lowest window ({1e12 * self.watch.best:.3g} pm)", values
        return diagnostics.OK, "", values


def main(argv=None) -> int:
    sys.exit(run(M1MetrologyLoop, argv))
