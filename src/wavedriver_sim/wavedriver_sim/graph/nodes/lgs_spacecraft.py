"""LGS spacecraft node: WaveDriver's relative motion and its LGS-minus-NGS tip/tilt/focus and flux.

One state per base frame.  The motion does not depend on the loop, so the node publishes states
ahead of the telescope, which keeps the spacecraft off the lockstep's critical path: it paces
itself on the telescope's M1 frames (/telescope/m1_error, raw: only the stamp is read) and, when
M1 frame j ends with base frame k, publishes up to frame k + m1_ratio + ``lookahead_frames``;
the LGS WFS therefore always holds the state before the residual.  The first states go out on
activation.  Deterministic for a seed; never more states than frames.  Its diagnostics (lag negative: ahead of
the telescope) add the newest state's range, LGS magnitude and photon flux.
"""
from __future__ import annotations

import sys

import numpy as np

from wavedriver_sim.graph import diagnostics, messages
from wavedriver_sim.graph.messages import cdr_leading_stamp_ns
from wavedriver_sim.graph.node import GraphNode, run
from wavedriver_sim.graph.params import Param
from wavedriver_sim.graph.scenario import n_frames
from wavedriver_sim.physics.photometry import photons_per_frame
from wavedriver_sim.physics.spacecraft import FormationConfig, LGSFormation

_D = FormationConfig()
TABLE = (
    Param("range_m", 0.0, "nominal range, m; 0 = quarter-wave sizing D^2/(2 lambda)", 0.0, 1e12),
    Param("accel_max_m_s2", _D.accel_max_m_s2, "bound of the disturbance acceleration per axis, m/s^2", 0.0, 1.0),
    Param("burn_period_s", _D.burn_period_s, "station-keeping burn period, s", 1.0, 1e7),
    Param("box_half_width_m", _D.box_half_width_m, "lateral control-box half width, m", 1e-6, 1e6),
    Param("laser_power_w", _D.laser_power_w, "laser power, W", 1e-9, 1e4),
    Param("laser_divergence_full_rad", _D.laser_divergence_full_rad, "laser 1/e^2 full divergence, rad",
          1e-9, 1.0),
    Param("pointing_jitter_rad", _D.pointing_jitter_rad, "laser pointing jitter per axis (1 sigma), rad",
          0.0, 1.0),
    Param("throughput", 0.1, "system throughput to the LGS WFS detector", 1e-6, 1.0),
    Param("lookahead_frames", 10, "states published ahead of the telescope's next M1 frame", 1, 400),
)
SEED_OFFSET = 401
LgsState = messages.MessageType("wavedriver_msgs/msg/LgsState")
Vector3 = messages.MessageType("geometry_msgs/msg/Vector3")


def _vec(v):
    return Vector3(x=float(v[0]), y=float(v[1]), z=float(v[2]))


class LgsSpacecraftNode(GraphNode):
    NAME = "lgs_spacecraft"
    SUMMARY = "WaveDriver LGS spacecraft relative motion, LGS tip/tilt/focus and flux"
    TABLE = TABLE

    def configure(self) -> None:
        p = self.p
        self.dt = 1.0 / self.rates.base_rate_hz
        self.throughput = p["throughput"]
        cfg = FormationConfig(range_m=p["range_m"] or None, accel_max_m_s2=p["accel_max_m_s2"],
                              burn_period_s=p["burn_period_s"], box_half_width_m=p["box_half_width_m"],
                              laser_power_w=p["laser_power_w"],
                              laser_divergence_full_rad=p["laser_divergence_full_rad"],
                              pointing_jitter_rad=p["pointing_jitter_rad"])
        self.model = LGSFormation(cfg, np.random.default_rng(p["seed"] + SEED_OFFSET))
        r = self.rates
        self.n_frames = n_frames(p)
        self.base_rate_hz = r.base_rate_hz
        self.lookahead = r.m1_ratio + p["lookahead_frames"]  # bounded: see scenario.MAX_M1_RATIO
        self.next_frame = 0
        self.last_state = None
        self.pub = self.publisher("lgs/state")
        self.subscribe("telescope/m1_error", self._on_m1_frame, raw=True)

    def activate(self) -> None:
        self._publish_until(self.lookahead - 1)

    def _on_m1_frame(self, m1_error_cdr: bytes) -> None:
        frame = round(cdr_leading_stamp_ns(m1_error_cdr) * self.base_rate_hz / 1e9) - 1  # stamp: the frame's end
        self._publish_until(frame + self.lookahead)

    def _publish_until(self, last: int) -> None:
        while self.next_frame <= min(last, self.n_frames - 1):
            k, s = self.next_frame, self.model.step(self.dt)
            msg = LgsState(header=messages.header(round((k + 1) * 1e9 / self.base_rate_hz), "pupil"), frame=k,
                           position=_vec(s.offset_m), velocity=_vec(s.velocity_m_s),
                           range=s.range_m, photon_flux=float(photons_per_frame(s.lgs_magnitude, exposure_s=1.0,
                                                                                throughput=self.throughput)),
                           apparent_magnitude=float(s.lgs_magnitude),
                           tip_tilt_focus=messages.float64s(s.zernike_m))
            self.send(self.pub, msg)
            self.progress.handled(k, round((k + 1) * 1e9 / self.base_rate_hz))
            self.last_state = msg
            self.next_frame += 1

    def diagnose(self):
        s = self.last_state
        if s is None:
            return diagnostics.OK, "", []
        return diagnostics.OK, "", [("range_m", s.range), ("lgs_mv", s.apparent_magnitude),
                                    ("photon_flux_per_s", s.photon_flux)]


def main(argv=None) -> int:
    sys.exit(run(LgsSpacecraftNode, argv))
