"""M1 laser-metrology loop: senses the M1 segment error at the M1 rate, commands the segments.

Input telescope/m1_error (true segment error averaged over the metrology frame) plus white
metrology noise (``metrology_noise_pm`` rms per mode per frame, seeded); output m1/command,
m1/telemetry and m1/measurement (what the metrology measured, with the noiseless truth, so the
analysis measures its sigma_n as for the WFSs).  Controller per ``controller`` (see
:mod:`.loop_common`), at Ts = 1/m1_rate_hz
with the run's latency tau_s; the LQG uses the known metrology noise variance
(metrology_noise_pm)^2 per mode.
"""
from __future__ import annotations

import sys

import numpy as np

from wavedriver_control.nodes.loop_common import (
    IDENTIFY_FRAMES,
    ActuatorCommand,
    LoopController,
    TelemetryWindow,
    command_msg,
    controller_params,
    loop_timing,
    runtime_gains,
    stamp_ns_of,
)
from wavedriver_sim.graph import messages
from wavedriver_sim.graph.node import GraphNode, run
from wavedriver_sim.graph.params import Param
from wavedriver_sim.graph.scenario import n_segment_modes, telemetry_every

SEED_OFFSET = 101  # this node's random stream: seed + SEED_OFFSET
WfsMeasurement = messages.message("wavedriver_msgs/msg/WfsMeasurement")


class M1MetrologyLoop(GraphNode):
    NAME = "m1_metrology_loop"
    SUMMARY = "internal laser-metrology loop on M1 segment modes (default 10 Hz)"
    TABLE = (*controller_params("m1_metrology"), IDENTIFY_FRAMES,
             Param("metrology_noise_pm", 0.0, "metrology sensing noise per segment mode per frame, pm rms",
                   0.0, 1e6))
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
        self.telemetry = TelemetryWindow("m1_metrology", [self.controller], self.rate_hz,
                                         telemetry_every(self.rate_hz, p))
        self.pub_cmd = self.publisher("m1/command")
        self.pub_tel = self.publisher("m1/telemetry")
        self.pub_meas = self.publisher("m1/measurement")
        self.subscribe("telescope/m1_error", self._on_error)

    def on_runtime_parameters(self, values: dict) -> None:
        runtime_gains(values, {"": self.controller})

    def _on_error(self, msg) -> None:
        """``msg``: the telescope's m1_error (ModalCoefficients)."""
        truth = msg.coefficients
        measured = truth + self.noise_m * self.rng.standard_normal(truth.size) if self.noise_m else truth
        command = self.controller.observe(measured)
        stamp_ns = stamp_ns_of(msg)
        cmd = command_msg(stamp_ns, ActuatorCommand.M1_SEGMENTS, msg.frame, msg.basis, command)
        self.pub_cmd.publish(messages.encode(cmd))
        meas = WfsMeasurement(header=msg.header, sensor_id="m1_metrology", wfs_type="laser_metrology",
                              frame=msg.frame, basis=msg.basis, first_mode=msg.first_mode,
                              coefficients=messages.float64s(measured), noiseless_coefficients=messages.float64s(truth),
                              photons_per_frame=0.0,
                              exposure_time=1.0 / self.rate_hz, photon_noise=False)
        self.pub_meas.publish(messages.encode(meas))
        telemetry = self.telemetry.add(stamp_ns, msg.frame, measured, command)
        if telemetry is not None:
            self.pub_tel.publish(messages.encode(telemetry))


def main(argv=None) -> int:
    sys.exit(run(M1MetrologyLoop, argv))
