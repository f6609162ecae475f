"""Photonic-lantern NGS WFS following the common sensor interface (wavedriver_wfs.sensor_base).

Outputs ("images") are the LP01 port fluxes of the four ports, one block of 4 per wavelength: the achromatic
lantern uses the central wavelength only, the dispersed lantern 5 wavelengths 502.5-587.5 nm concatenated, each
wavelength receiving 1/5 of the photons entering the pupil.  Units: fraction of the photons entering the pupil,
so the image sums to the lantern's port throughput (< 1: light not in the port modes is lost).
The reconstructor divides each image by its own total port flux, subtracts the flat-wavefront signal and applies
the VMM of push-pull pokes (singular-value cutoff 1/30, paper).  Modes: tip, tilt, focus (Noll 2-4), rms-normalised
over the pupil, m rms.
"""
from __future__ import annotations

import functools

import numpy as np

from wavedriver_sim.errors import require
from wavedriver_wfs.pupils import make_basis, make_pupil
from wavedriver_wfs.reconstructor import push_pull_interaction_matrix
from wavedriver_wfs.sensor_base import DEFAULT_POKE, PupilModes, SensorReconstructor

from .geometry import LanternGeometry, check_wavelength
from .injection import Injection, flat_pupil_field, port_projector
from .transfer import BPMNumerics, transfer_matrix

PL_SVD_CUTOFF = 1.0 / 30.0
DEFAULT_PIXELS_PER_PUPIL = 48


class PortFluxReconstructor(SensorReconstructor):
    """Normalise each image by its total port flux (paper), then subtract the normalised flat image."""

    def normalise(self, images_in_photons: np.ndarray, photons: float) -> np.ndarray:
        img = np.asarray(images_in_photons, dtype=float)
        total = img.sum(axis=-1, keepdims=True)
        # an all-dark frame carries no information: compare it to the flat signal (zero differential)
        flat = self.reference
        return np.where(total > 0, img / np.where(total > 0, total, 1.0), flat)


class PhotonicLanternSensor(PupilModes):
    """4-port photonic lantern behind a 6 m telescope at one or several wavelengths (m)."""

    def __init__(self, name: str, wavelengths, geometry: LanternGeometry = LanternGeometry(),
                 numerics: BPMNumerics = BPMNumerics(), f_number: float = 5.656, pupil: str = "circular",
                 modes: str = "ttf", pixels_per_pupil: int = DEFAULT_PIXELS_PER_PUPIL,
                 svd_cutoff: float = PL_SVD_CUTOFF, poke_amplitude: float = DEFAULT_POKE,
                 cache_dir=None, progress: bool = False, batch_size: int = 500):
        require(modes == "ttf",
                f"the 4-port photonic lantern senses tip/tilt/focus only: modes must be 'ttf', got {modes!r}")
        require(0.0 < svd_cutoff < 1.0, f"svd_cutoff must be in (0, 1), got {svd_cutoff}")
        require(poke_amplitude > 0, f"poke_amplitude must be > 0 m rms, got {poke_amplitude}")
        self.name = name
        self.wavelengths = tuple(check_wavelength(float(w)) for w in np.atleast_1d(wavelengths))
        require(len(self.wavelengths) >= 1, "at least one wavelength is needed")
        self.geometry = geometry
        self.numerics = numerics
        self.injection = Injection(f_number)
        self.pupil = make_pupil(pupil, pixels_per_pupil)
        self.basis = make_basis(self.pupil, modes)
        self.svd_cutoff = float(svd_cutoff)
        self.poke_amplitude = float(poke_amplitude)
        self.batch_size = int(batch_size)
        inside = self.pupil.inside
        self._inside = inside
        self._modes_in = self.basis.modes[:, inside]
        self._field0 = flat_pupil_field(self.pupil.grid, inside)  # unit-power flat field
        self.transfer = [transfer_matrix(geometry, wl, numerics, cache_dir, progress) for wl in self.wavelengths]
        # fold the 1/n_wavelengths flux split into the projectors (amplitude sqrt)
        split = 1.0 / np.sqrt(len(self.wavelengths))
        self._projectors = [split * port_projector(tm, self.pupil.grid, inside, self.injection) for tm in self.transfer]

    # --- interface ---------------------------------------------------------------------------------------------
    @property
    def wavelength(self) -> float:
        """Central wavelength (m)."""
        return float(np.mean(self.wavelengths))

    @property
    def n_ports(self) -> int:
        return self.geometry.n_ports

    @property
    def n_pixels(self) -> int:
        return self.n_ports * len(self.wavelengths)

    def images(self, coeffs: np.ndarray) -> np.ndarray:
        """Noiseless port fluxes (n, 4 * n_wavelengths), fraction of pupil photons, for coeffs (n, 3) m rms."""
        coeffs = self._coefficients(coeffs)
        out = np.empty((coeffs.shape[0], self.n_pixels))
        for i in range(0, coeffs.shape[0], self.batch_size):
            opd = coeffs[i:i + self.batch_size] @ self._modes_in  # (b, n_inside) m
            for j, (wl, q) in enumerate(zip(self.wavelengths, self._projectors)):
                field = self._field0 * np.exp(1j * (2 * np.pi / wl) * opd)
                out[i:i + len(opd), 4 * j:4 * j + 4] = np.abs(field @ q.T) ** 2
        return out

    @functools.cached_property
    def reference_image(self) -> np.ndarray:
        return self.images(np.zeros((1, self.n_modes)))[0]

    def normalised_signal(self, coeffs: np.ndarray) -> np.ndarray:
        """images / total port flux - flat normalised image, for push-pull calibration."""
        img = self.images(coeffs)
        ref = self.reference_image
        return img / img.sum(axis=1, keepdims=True) - ref / ref.sum()

    @functools.cached_property
    def reconstructor(self) -> PortFluxReconstructor:
        im = push_pull_interaction_matrix(self.normalised_signal, self.n_modes, self.poke_amplitude)
        ref = self.reference_image
        return PortFluxReconstructor(ref / ref.sum(), im, self.svd_cutoff)

    def photon_noise_per_frame(self, photons: float) -> np.ndarray:
        """Linearised per-mode photon-noise std (m rms) of one frame at a flat wavefront for ``photons`` per frame.

        Poisson port counts divided by their measured sum have covariance (diag(p) - p p^T) / N (p: normalised
        flat image, N: expected total port counts); the VMM maps it to modal covariance C Sigma C^T.
        """
        require(photons > 0, f"photons per frame must be > 0, got {photons}")
        ref = self.reference_image
        p = ref / ref.sum()
        cov = (np.diag(p) - np.outer(p, p)) / (photons * ref.sum())
        c = self.reconstructor.linear.command_matrix
        return np.sqrt(np.diag(c @ cov @ c.T))

    @property
    def throughput(self) -> float:
        """Flat-wavefront fraction of pupil photons reaching the ports (all wavelengths)."""
        return float(self.reference_image.sum())

    def image_panels(self, image: np.ndarray) -> list[np.ndarray]:
        """One (n_wavelengths, 4) panel of port fluxes (rows: wavelengths, columns: centre, outer 0/120/240 deg)."""
        return [np.asarray(image).reshape(len(self.wavelengths), self.n_ports)]
