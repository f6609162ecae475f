"""One WFS frame at a time for the closed-loop graph: the ``linear`` path of a sensor model.

The sensor's push-pull image response R (n_pixels, n_modes) is computed once; a frame with
residual coefficients a (m rms) has the noiseless image ``I = I_ref + R a`` (fraction of the
pupil photons per pixel), photon noise is Poisson on ``N I`` for N photons per frame, and the
sensor's own reconstructor turns counts back into coefficients.  This is the same physics as
the ``linear`` path of :mod:`wavedriver_wfs.noise_study`, one frame at a time.

Speed (this runs once per frame on the lockstep's critical path): pixels expecting at least
``GAUSSIAN_MIN_COUNTS`` photons draw from the normal distribution with the Poisson mean and
variance (its skewness 1/sqrt(lambda) is then below 1 %, far below anything a PSD resolves);
fainter pixels draw exact Poisson deviates.  The two large matrices (the image response and the
reconstructor's command matrix) are applied in single precision: together they then fit the
CPU's cache, which halves the frame time, and the products keep a relative precision of about
1e-6 (the reference image is subtracted in double precision before the command matrix acts on
the small signal), far below photon noise.
"""
from __future__ import annotations

import numpy as np

from wavedriver_sim.errors import require
from wavedriver_wfs.sensor_base import WavefrontSensor, image_response

GAUSSIAN_MIN_COUNTS = 1e4


class FrameSensor:
    """Noisy and noiseless reconstructions of single frames through a linearised sensor."""

    def __init__(self, sensor: WavefrontSensor):
        self.sensor = sensor
        self.reference = np.asarray(sensor.reference_image, dtype=float)
        self.reconstructor = sensor.reconstructor
        self._response32 = np.ascontiguousarray(image_response(sensor), dtype=np.float32)
        self._command_t32 = np.ascontiguousarray(self.reconstructor.linear.command_matrix.T, dtype=np.float32)

    @property
    def n_modes(self) -> int:
        return self.sensor.n_modes

    def measure(self, coeffs: np.ndarray, photons: float, rng: np.random.Generator | None,
                return_counts: bool = False):
        """(noisy, noiseless) reconstructions (n_modes,) in m rms of a frame with ``coeffs`` (m rms).

        ``photons``: photons per frame entering the pupil; ``rng`` None means no photon noise
        (noisy == noiseless).  With ``return_counts`` the detector counts (n_pixels,) come third.
        """
        coeffs = np.asarray(coeffs, dtype=float)
        require(coeffs.shape == (self.n_modes,), f"frame has {coeffs.size} modes, sensor expects {self.n_modes}")
        require(photons > 0, f"photons per frame must be > 0, got {photons}")
        images = np.empty((2, self.reference.size))  # the expected counts, then the detected ones
        expected = images[0]
        np.add(self.reference, self._response32 @ coeffs.astype(np.float32), out=expected)
        np.maximum(expected, 0.0, out=expected)
        expected *= photons
        if rng is None:
            noiseless = noisy = self._reconstruct(images[:1], photons)[0]
            counts = expected
        else:  # both images through the reconstructor in one matrix product
            counts = photon_counts(expected, rng, out=images[1])
            noiseless, noisy = self._reconstruct(images, photons)
        return (noisy, noiseless, counts) if return_counts else (noisy, noiseless)

    def _reconstruct(self, images: np.ndarray, photons: float) -> np.ndarray:
        """The sensor reconstructor's result (n, n_modes), m rms, its VMM in single precision."""
        signals = self.reconstructor.normalise(images, photons) - self.reconstructor.reference
        return (signals.astype(np.float32) @ self._command_t32).astype(float)


def photon_counts(expected: np.ndarray, rng: np.random.Generator, out: np.ndarray | None = None) -> np.ndarray:
    """Photon-noise draw of ``expected`` counts (1-D): Poisson, normal approximation above GAUSSIAN_MIN_COUNTS.

    ``out``: a float64 array of the same size to draw into (returned).
    """
    counts = rng.standard_normal(expected.size, out=out)
    counts *= np.sqrt(expected)
    counts += expected
    faint = np.flatnonzero(expected < GAUSSIAN_MIN_COUNTS)
    if faint.size:
        counts[faint] = rng.poisson(expected[faint])
    return counts
