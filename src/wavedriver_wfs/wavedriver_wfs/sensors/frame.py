"""One WFS frame at a time for the closed-loop graph: the ``linear`` path of a sensor model.

The sensor's push-pull image response R (n_pixels, n_modes) is computed once; a frame with
residual coefficients a (m rms) has the noiseless image ``I = I_ref + R a`` (fraction of the
pupil photons per pixel), photon noise is Poisson on ``N I`` for N photons per frame, and the
sensor's own reconstructor turns counts back into coefficients.  This is the same physics as
the ``linear`` path of :mod:`wavedriver_wfs.studies.noise`, one frame at a time.

Speed (this runs once per frame on the lockstep's critical path): pixels expecting at least
``GAUSSIAN_MIN_COUNTS`` photons draw from the normal distribution with the Poisson mean and
variance (its skewness 1/sqrt(lambda) is then below 1 %, far below anything a PSD resolves);
fainter pixels draw exact Poisson deviates.  The two large matrices (the image response and the
reconstructor's command matrix) are applied in single precision: together they then fit the
CPU's cache, which halves the frame time, and the products keep a relative precision of about
1e-6 (the reference image is subtracted in double precision before the command matrix acts on
the small signal), far below photon noise.  For a sensor normalised by the expected photons (every
sensor but the lantern) the reconstruction is linear in the image, so a frame whose expected image
has no negative pixel (the clamp at zero inactive: always, for pm residuals) is reconstructed as
``clean = offset + a G`` (G = R^T C, n_modes x n_modes, and offset = (I_ref - s_ref) C, in double
precision) and ``noisy = clean + (noise / N) C``: the command matrix then acts on the photon noise
alone, one vector instead of two images.  The photon draws are the same calls in the same order, so
a seed gives the same noise either way.
"""
from __future__ import annotations

import numpy as np

from wavedriver_sim.errors import require
from wavedriver_wfs.sensors.reconstructor import NORMALISATIONS, normalised_images

GAUSSIAN_MIN_COUNTS = 1e4
FRAME_ARRAYS = ("reference", "response", "command_matrix_t", "signal_reference")


class FrameSensor:
    """Noisy and noiseless reconstructions of single frames through a linearised sensor.

    Holds arrays only (no optics), so it can be stored and loaded without hcipy
    (:mod:`wavedriver_wfs.calibration.cache`): ``reference`` (n_pixels,) the reference image and
    ``response`` (n_pixels, n_modes) the image per m rms, both in fractions of the pupil photons;
    ``command_matrix_t`` (n_signals, n_modes) and ``signal_reference`` (n_signals,) the
    reconstructor's, which normalises counts by ``normalisation`` (reconstructor.normalised_images).
    ``sensor``: the optical model it was calibrated from (None when loaded).
    """

    def __init__(self, reference, response, command_matrix_t, signal_reference, normalisation: str, sensor=None):
        self.sensor = sensor
        self.reference = np.asarray(reference, dtype=float)
        self.response = np.ascontiguousarray(response, dtype=np.float32)
        self.command_matrix_t = np.ascontiguousarray(command_matrix_t, dtype=np.float32)
        self.signal_reference = np.asarray(signal_reference, dtype=float)
        self.normalisation = str(normalisation)
        n_pixels, n_modes = self.response.shape
        require(self.reference.shape == (n_pixels,) and self.command_matrix_t.shape[1] == n_modes
                and self.signal_reference.shape == self.command_matrix_t.shape[:1],
                f"inconsistent frame-sensor arrays: reference {self.reference.shape}, response {self.response.shape}, "
                f"command matrix (transposed) {self.command_matrix_t.shape}, signal reference "
                f"{self.signal_reference.shape}")
        require(self.normalisation in NORMALISATIONS,
                f"normalisation must be one of {', '.join(NORMALISATIONS)}; got {self.normalisation!r}")
        self._modal: tuple[np.ndarray, np.ndarray] | None = None  # (offset, G) of the linear path, built on use

    @classmethod
    def from_sensor(cls, sensor) -> FrameSensor:
        """Calibrate a :class:`~wavedriver_wfs.sensors.base.WavefrontSensor` (push-pull image response)."""
        from wavedriver_wfs.sensors.base import image_response

        rec = sensor.reconstructor
        return cls(sensor.reference_image, image_response(sensor), rec.linear.command_matrix.T, rec.reference,
                   rec.normalisation, sensor=sensor)

    def arrays(self) -> dict[str, np.ndarray]:
        """The arrays that define the frame sensor (FRAME_ARRAYS), for storing."""
        return {name: getattr(self, name) for name in FRAME_ARRAYS}

    @property
    def n_modes(self) -> int:
        return self.response.shape[1]

    def measure(self, coeffs: np.ndarray, photons: float, rng: np.random.Generator | None,
                return_counts: bool = False):
        """(noisy, noiseless) reconstructions (n_modes,) in m rms of a frame with ``coeffs`` (m rms).

        ``photons``: photons per frame entering the pupil; ``rng`` None means no photon noise
        (noisy == noiseless).  With ``return_counts`` the detector counts (n_pixels,) come third.
        """
        coeffs = np.asarray(coeffs, dtype=float)
        require(coeffs.shape == (self.n_modes,), "frame has {} modes, sensor expects {}", coeffs.size, self.n_modes)
        require(photons > 0, "photons per frame must be > 0, got {}", photons)
        fraction = self.reference + self.response @ coeffs.astype(np.float32)  # expected image / photons
        if self.normalisation == "photons" and fraction.min() >= 0.0:
            return self._measure_linear(coeffs, fraction, photons, rng, return_counts)
        images = np.empty((2, self.reference.size))  # the expected counts, then the detected ones
        expected = images[0]
        np.maximum(fraction, 0.0, out=expected)
        expected *= photons
        if rng is None:
            noiseless = noisy = self._reconstruct(images[:1], photons)[0]
            counts = expected
        else:  # both images through the reconstructor in one matrix product
            counts = photon_counts(expected, rng, out=images[1])
            noiseless, noisy = self._reconstruct(images, photons)
        return (noisy, noiseless, counts) if return_counts else (noisy, noiseless)

    def _measure_linear(self, coeffs: np.ndarray, fraction: np.ndarray, photons: float,
                        rng: np.random.Generator | None, return_counts: bool):
        """measure() of a sensor normalised by the photons, for an expected image with no negative pixel."""
        if self._modal is None:
            command = self.command_matrix_t.astype(float)
            self._modal = ((self.reference - self.signal_reference) @ command,
                           self.response.T.astype(float) @ command)
        offset, gain = self._modal
        noiseless = offset + coeffs @ gain
        expected = fraction * photons
        if rng is None:
            return (noiseless, noiseless, expected) if return_counts else (noiseless, noiseless)
        noise = photon_noise(expected, rng)
        noisy = noiseless + ((noise / photons).astype(np.float32) @ self.command_matrix_t).astype(float)
        return (noisy, noiseless, expected + noise) if return_counts else (noisy, noiseless)

    def _reconstruct(self, images: np.ndarray, photons: float) -> np.ndarray:
        """The sensor reconstructor's result (n, n_modes), m rms, its VMM in single precision."""
        signals = normalised_images(self.normalisation, images, photons, self.signal_reference) - self.signal_reference
        return (signals.astype(np.float32) @ self.command_matrix_t).astype(float)


def photon_counts(expected: np.ndarray, rng: np.random.Generator, out: np.ndarray | None = None) -> np.ndarray:
    """Photon-noise draw of ``expected`` counts (1-D): Poisson, normal approximation above GAUSSIAN_MIN_COUNTS.

    ``out``: a float64 array of the same size to draw into (returned).
    """
    counts, faint, detected = _draw(expected, rng, out)
    counts += expected
    counts[faint] = detected
    return counts


def photon_noise(expected: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Detected minus ``expected`` counts of the draw photon_counts makes (the same calls: the same noise)."""
    noise, faint, detected = _draw(expected, rng, None)
    noise[faint] = detected - expected[faint]
    return noise


def _draw(expected: np.ndarray, rng: np.random.Generator, out: np.ndarray | None):
    """(sqrt(expected) x normal deviates, the faint pixels' indices, their Poisson counts)."""
    deviates = rng.standard_normal(expected.size, out=out)
    deviates *= np.sqrt(expected)
    faint = np.flatnonzero(expected < GAUSSIAN_MIN_COUNTS)
    return deviates, faint, (rng.poisson(expected[faint]) if faint.size else ())
