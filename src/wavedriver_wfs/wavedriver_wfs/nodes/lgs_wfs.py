"""LGS WFS node: one reconstructed frame per base frame of the residual seen through the LGS.

The LGS path sees the science residual plus the spacecraft's LGS-minus-NGS tip/tilt/focus.
Segment modes are sensed by the chosen sensor model on the pupil's segment basis, and the
Zernike tip/tilt/focus by the same sensor type on the tip/tilt/focus basis (the two groups are
treated as independent sensing channels, each with the full LGS photon count: a stated
simplification).  Photon noise at the LGS flux (fixed ``lgs_mv`` or the spacecraft's flux);
both the noisy and the noiseless reconstructions are published for sigma_n.  Its diagnostics add the photons
per frame and sigma_n so far (noisy minus noiseless reconstruction, rms over frames and modes) of the segment
and the tip/tilt/focus channels.
"""
from __future__ import annotations

import sys
from typing import Any

import numpy as np

from wavedriver_sim.errors import InputError
from wavedriver_sim.graph import diagnostics, messages
from wavedriver_sim.graph.node import STOP, GraphNode, run
from wavedriver_sim.graph.params import Param
from wavedriver_sim.graph.scenario import n_segment_modes
from wavedriver_sim.physics.photometry import photons_per_frame

TABLE = (
    Param("wfs", "zwfs", "sensor model", choices=("zwfs", "pcwfs", "mzwfs")),
    Param("pixels_per_pupil", 24, "detector pixels across the pupil", 8, 256),
    Param("lgs_mv", -5.0, "LGS apparent V magnitude (used unless use_spacecraft_flux)", -30.0, 30.0),
    Param("use_spacecraft_flux", False, "take the LGS brightness from the spacecraft model (/lgs/state)"),
    Param("throughput", 0.1, "system throughput to the detector", 1e-6, 1.0),
    Param("photon_noise", True, "apply Poisson noise to the detector images"),
    Param("publish_image", False, "also publish the segment sensor's detector image (counts) on lgs_wfs/image"),
)
SEED_OFFSET = 201
Image = messages.MessageType("sensor_msgs/msg/Image")
WfsMeasurement = messages.MessageType("wavedriver_msgs/msg/WfsMeasurement")


class LgsWfsNode(GraphNode):
    NAME = "lgs_wfs"
    SUMMARY = "LGS wavefront sensor frames (ZWFS, PCWFS or MZWFS) with photon noise at the LGS flux"
    TABLE = TABLE

    def configure(self) -> None:
        p = self.p
        self.n_seg = n_segment_modes(p)
        self.exposure_s = 1.0 / self.rates.base_rate_hz
        # the detector image's panels need the optical model: the segment sensor is then calibrated afresh
        with STOP.interruptible():  # a calibration takes seconds; the cache's entries are written atomically
            self.segments = self._sensor("segments", optics=p["publish_image"])
            self.ttf = self._sensor("ttf")
        if self.segments.n_modes != self.n_seg:
            raise InputError(f"{p['pupil']} sensor has {self.segments.n_modes} segment modes, "
                             f"the scenario expects {self.n_seg}")
        self.rng = np.random.default_rng(p["seed"] + SEED_OFFSET) if p["photon_noise"] else None
        self.fixed_photons = None if p["use_spacecraft_flux"] else photons_per_frame(
            p["lgs_mv"], exposure_s=self.exposure_s, throughput=p["throughput"])
        self.residuals: dict[int, Any] = {}  # frame -> telescope/residual (ModalCoefficients)
        self.states: dict[int, Any] = {}  # frame -> lgs/state (LgsState)
        self.noise_seg, self.noise_ttf = diagnostics.NoiseSoFar(), diagnostics.NoiseSoFar()
        self.photons = float("nan")
        self.pub = self.publisher("lgs_wfs/measurement")
        self.pub_image = self.publisher("lgs_wfs/image") if p["publish_image"] else None
        self.subscribe("telescope/residual", self._on_residual)
        self.subscribe("lgs/state", self._on_state)

    def _sensor(self, modes: str, optics: bool = False):
        """The calibrated frame sensor of ``modes``: from the calibration cache unless ``optics`` is needed."""
        from wavedriver_wfs.calibration.cache import calibrate, frame_sensor

        p = self.p
        what = f"{p['wfs']} on {p['pupil']} {modes} at {p['pixels_per_pupil']} px/pupil"
        if optics:
            self.get_logger().info(f"calibrating {what}")
            return calibrate(p["wfs"], p["pupil"], modes, p["pixels_per_pupil"])
        sensor, cached = frame_sensor(p["wfs"], p["pupil"], modes, p["pixels_per_pupil"])
        self.get_logger().info(f"{what}: {'from the calibration cache' if cached else 'calibrated and cached'}")
        return sensor

    def _on_residual(self, msg) -> None:
        self.residuals[msg.frame] = msg
        self._try(msg.frame)

    def _on_state(self, msg) -> None:
        self.states[msg.frame] = msg
        self._try(msg.frame)

    def _photons(self, state) -> float:
        if self.fixed_photons is None:
            return state.photon_flux * self.exposure_s
        return self.fixed_photons

    def _try(self, frame: int) -> None:
        if frame not in self.residuals or frame not in self.states:
            return
        res, state = self.residuals.pop(frame), self.states.pop(frame)
        truth = res.coefficients
        lgs_ttf = truth[self.n_seg:] + state.tip_tilt_focus
        photons = self._photons(state)
        seg_noisy, seg_clean, counts = self.segments.measure(truth[:self.n_seg], photons, self.rng,
                                                             return_counts=True)
        ttf_noisy, ttf_clean = self.ttf.measure(lgs_ttf, photons, self.rng)
        msg = WfsMeasurement(header=res.header, sensor_id=self.NAME, wfs_type=self.p["wfs"], frame=frame,
                             basis=res.basis, first_mode=0,
                             coefficients=messages.float64s(np.concatenate((seg_noisy, ttf_noisy))),
                             noiseless_coefficients=messages.float64s(np.concatenate((seg_clean, ttf_clean))),
                             photons_per_frame=float(photons), exposure_time=self.exposure_s,
                             photon_noise=self.rng is not None)
        self.send(self.pub, msg)
        if self.pub_image is not None:
            self.send(self.pub_image, self._image(counts, res.header))
        self.progress.handled(frame, res.header.stamp.sec * 1_000_000_000 + res.header.stamp.nanosec)
        if self.reporting:  # by reference: reduced at the next report
            self.noise_seg.add(seg_noisy, seg_clean)
            self.noise_ttf.add(ttf_noisy, ttf_clean)
        self.photons = float(photons)

    def diagnose(self):
        return diagnostics.OK, "", [("wfs", self.p["wfs"]), ("photons_per_frame", self.photons),
                                    ("photon_noise", self.rng is not None),
                                    ("sigma_n_segments_pm", 1e12 * self.noise_seg.rms),
                                    ("sigma_n_ttf_pm", 1e12 * self.noise_ttf.rms)]

    def _image(self, counts: np.ndarray, header):
        """Detector counts as a 32FC1 image (the sensor's panels side by side)."""
        panels = self.segments.sensor.image_panels(counts)
        frame = np.hstack([np.asarray(p, dtype=np.float32) for p in panels])
        return Image(header=header, height=frame.shape[0], width=frame.shape[1], encoding="32FC1", is_bigendian=0,
                     step=4 * frame.shape[1], data=frame.reshape(-1).view(np.uint8))


def main(argv=None) -> int:
    sys.exit(run(LgsWfsNode, argv))
