"""Photonic-lantern NGS WFS node: tip/tilt/focus of the science residual at the PL frame rate.

Each PL frame the telescope publishes the residual's Zernike tip/tilt/focus averaged over that
exposure (telescope/ngs_residual); the node reconstructs the frame through the sensor model's
linear path with photon noise at the NGS magnitude.  ``wfs: zwfs`` swaps in the achromatic ZWFS comparison sensor.
The lantern's preset, injection f-number and flux convention are start-up (read-only) parameters.  Its
diagnostics add the photons per frame and sigma_n so far (noisy minus noiseless, rms over frames and modes).
"""
from __future__ import annotations

import sys

import numpy as np

from wavedriver_sim.graph import diagnostics, messages
from wavedriver_sim.graph.node import STOP, GraphNode, run
from wavedriver_sim.graph.params import Param
from wavedriver_sim.physics.photometry import photons_per_frame
from wavedriver_wfs.lantern import FLUX_MODES, PAPER_F_NUMBER, PRESETS
from wavedriver_wfs.lantern.presets import PAPER_LITERAL

TABLE = (
    Param("wfs", "pl-dispersed", "NGS sensor model", choices=("pl-dispersed", "pl-achromatic", "zwfs")),
    Param("ngs_mv", 5.0, "NGS (science star) V magnitude", -30.0, 30.0),
    Param("throughput", 0.1, "system throughput to the sensor", 1e-6, 1.0),
    Param("zwfs_pixels_per_pupil", 3, "pixels across the pupil when wfs is zwfs", 3, 256),
    Param("lantern", PAPER_LITERAL, "lantern geometry preset (wfs pl-*)", choices=PRESETS),
    Param("f_number", PAPER_F_NUMBER, "injection f-number onto the lantern's multimode end (wfs pl-*)", 1.0, 100.0),
    Param("flux", "detected", "lantern flux convention: detected (after port loss) or incident (paper)",
          choices=FLUX_MODES),
    Param("photon_noise", True, "apply Poisson noise"),
)
SEED_OFFSET = 301
WfsMeasurement = messages.MessageType("wavedriver_msgs/msg/WfsMeasurement")


class PlWfsNode(GraphNode):
    NAME = "pl_wfs"
    SUMMARY = "photonic-lantern NGS wavefront sensor on tip/tilt/focus at its own (slow) rate"
    TABLE = TABLE

    def configure(self) -> None:
        from wavedriver_wfs.calibration.cache import frame_sensor

        p = self.p
        self.exposure_s = 1.0 / p["pl_rate_hz"]
        pixels = p["zwfs_pixels_per_pupil"] if p["wfs"] == "zwfs" else None
        pupil = "circular" if p["wfs"] == "zwfs" else p["pupil"]
        lantern = p["wfs"].startswith("pl-")
        self.get_logger().info(f"preparing {p['wfs']} NGS sensor" + (
            f" ({p['lantern']} lantern, f/{p['f_number']:g}, {p['flux']} flux)" if lantern else "") + (
            " (first use: lantern transfer matrices per wavelength, then cached)" if lantern else ""))
        extra = ({"progress": True, "geometry": p["lantern"], "f_number": p["f_number"], "flux": p["flux"]}
                 if lantern else {})
        with STOP.interruptible():  # a first lantern build takes minutes; its caches are written atomically
            self.sensor, cached = frame_sensor(p["wfs"], pupil, "ttf", pixels, **extra)
        source = "from the calibration cache" if cached else "calibrated and cached"
        self.get_logger().info(f"{p['wfs']} NGS sensor {source}")
        self.photons = photons_per_frame(p["ngs_mv"], exposure_s=self.exposure_s, throughput=p["throughput"])
        self.rng = np.random.default_rng(p["seed"] + SEED_OFFSET) if p["photon_noise"] else None
        self.noise = diagnostics.NoiseSoFar()
        self.pub = self.publisher("pl_wfs/measurement")
        self.subscribe("telescope/ngs_residual", self._on_residual)

    def _on_residual(self, msg) -> None:
        """``msg``: the telescope's ngs_residual (ModalCoefficients)."""
        noisy, clean = self.sensor.measure(msg.coefficients, self.photons, self.rng)
        out = WfsMeasurement(header=msg.header, sensor_id=self.NAME, wfs_type=self.p["wfs"], frame=msg.frame,
                             basis=msg.basis, first_mode=msg.first_mode, coefficients=messages.float64s(noisy),
                             noiseless_coefficients=messages.float64s(clean), photons_per_frame=float(self.photons),
                             exposure_time=self.exposure_s, photon_noise=self.rng is not None)
        self.send(self.pub, out)
        self.progress.handled(msg.frame, msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec)
        if self.reporting:
            self.noise.add(noisy, clean)

    def diagnose(self):
        return diagnostics.OK, "", [("wfs", self.p["wfs"]), ("photons_per_frame", float(self.photons)),
                                    ("photon_noise", self.rng is not None), ("sigma_n_pm", 1e12 * self.noise.rms)]


def main(argv=None) -> int:
    sys.exit(run(PlWfsNode, argv))
