"""The common wavefront-sensor interface and the machinery the sensor models share.

Every WFS model (ZWFS, PCWFS, MZWFS; the photonic lantern in ``wavedriver_wfs.lantern``) follows
:class:`WavefrontSensor`, so the noise study and the closed-loop nodes treat them alike; the models
build on :class:`PupilModes` / :class:`OpticalSensor`, and :mod:`wavedriver_wfs.sensors.registry` names them.

Units: modal coefficients are metres rms of wavefront over the pupil. Images are in units of
"fraction of the photons entering the telescope pupil that land in each pixel": multiplying an
image by the photons per frame gives expected counts, and an image sums to the sensor's own
throughput (<= 1).
"""
from __future__ import annotations

import functools
from abc import ABC, abstractmethod
from typing import Protocol, runtime_checkable

import hcipy
import numpy as np

from wavedriver_sim.errors import require
from wavedriver_wfs.sensors.pupils import ModalBasis, Pupil, pupil_covariance
from wavedriver_wfs.sensors.reconstructor import LinearReconstructor, normalised_images, push_pull_interaction_matrix
from wavedriver_wfs.sensors.static_wfe import make_static_wfe

DEFAULT_WAVELENGTH = 500e-9  # m
DEFAULT_SVD_CUTOFF = 1e-3
DEFAULT_POKE = 2e-11  # m rms, push-pull calibration amplitude


class SensorReconstructor:
    """Normalise detector counts, subtract the reference image, apply the VMM.

    This class normalises by the expected photons per frame (ZWFS, PCWFS, MZWFS): the signal is
    ``images / photons - reference``. A sensor that normalises differently (the photonic lantern
    divides by the total port flux) subclasses it with another ``normalisation``, one of
    :func:`wavedriver_wfs.sensors.reconstructor.normalised_images` (which the frame sensor applies too).
    """

    normalisation = "photons"

    def __init__(self, reference: np.ndarray, interaction_matrix: np.ndarray, svd_cutoff: float):
        self.reference = np.asarray(reference, dtype=float)
        self.linear = LinearReconstructor(interaction_matrix, svd_cutoff)

    def normalise(self, images_in_photons: np.ndarray, photons: float) -> np.ndarray:
        """Images in counts -> images in the sensor's normalised units (``normalisation``)."""
        return normalised_images(self.normalisation, images_in_photons, photons, self.reference)

    def reconstruct(self, images_in_photons: np.ndarray, photons: float) -> np.ndarray:
        """Modal coefficients (n, n_modes) in m rms from images in counts (n, n_pixels)."""
        return self.linear.reconstruct(self.normalise(images_in_photons, photons) - self.reference)


def fraunhofer_matrices(pupil_x: np.ndarray, pupil_y: np.ndarray, pupil_delta, focal_grid,
                        wavelength: float) -> tuple[np.ndarray, np.ndarray]:
    """The Fraunhofer propagation (focal length 1) of a separable pupil grid as two matrices.

    For a pupil field E[y, x] on the pupil coordinates ``pupil_y`` x ``pupil_x`` (m) with pixel
    pitch ``pupil_delta`` = (dx, dy) (m), the focal field on the (uniform) ``focal_grid`` (rad) is
    ``ay @ E @ ax.T`` (n_v, n_u), equal to hcipy's ``FraunhoferPropagator`` up to its constant
    factor 1/i; scaled so that ``|ay @ E @ ax.T|**2`` is the fraction of photons per focal pixel
    for a field with sum |E|^2 dx dy = 1. Returns ``(ay (n_v, n_y), ax (n_u, n_x))``.
    """
    u, v = focal_grid.separated_coords
    du, dv = focal_grid.delta
    dx, dy = pupil_delta
    k = 2 * np.pi / wavelength
    ax = np.exp(-1j * k * np.outer(u, pupil_x)) * (dx * np.sqrt(du / wavelength))
    ay = np.exp(-1j * k * np.outer(v, pupil_y)) * (dy * np.sqrt(dv / wavelength))
    return ay, ax


def support_box(inside: np.ndarray, shape) -> tuple[slice, slice]:
    """(rows, cols) slices of the smallest box of a (ny, nx) grid holding every True of ``inside``."""
    mask = np.asarray(inside).reshape(shape)
    rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
    return slice(rows[0], rows[-1] + 1), slice(cols[0], cols[-1] + 1)


@runtime_checkable
class WavefrontSensor(Protocol):
    """What a WFS model provides to the noise study and the closed-loop graph.

    Attributes
    ----------
    name : str            sensor family, e.g. ``"zwfs"`` or ``"pl-dispersed"``
    n_modes : int         number of sensed modes
    mode_names : list[str]
    wavelength : float    central wavelength in m
    collecting_area : float  (optional) pupil area in m^2 used for the photon count; a sensor
                          without it is taken to have an unobscured 6 m circular pupil.
    mode_covariance : ndarray (optional) (n_modes, n_modes) pupil covariance of the modes,
                          <Z_i Z_j> - <Z_i><Z_j>, used for the ideal photon-noise floor; absent
                          means identity (zero-mean orthonormal modes).
    """

    name: str

    @property
    def wavelength(self) -> float: ...

    @property
    def n_modes(self) -> int: ...

    @property
    def mode_names(self) -> list[str]: ...

    def images(self, coeffs: np.ndarray) -> np.ndarray:
        """Noiseless images (n, n_pixels) for coefficient vectors (n, n_modes) in m rms.

        Units: fraction of the photons entering the pupil landing in each pixel.
        """

    @property
    def reference_image(self) -> np.ndarray:
        """Image (n_pixels,) of the static-WFE-only (calibration reference) state."""

    @property
    def reconstructor(self) -> SensorReconstructor:
        """Reconstructor from push-pull pokes of ``images - reference``, with ``reconstruct(counts, photons)``."""


class PupilModes:
    """What a sensor derives from its ``pupil``, its modal ``basis`` and those unit-rms modes sampled
    inside the pupil (``_modes_in``)."""

    pupil: Pupil
    basis: ModalBasis
    _modes_in: np.ndarray  # (n_modes, n_in)

    @property
    def n_modes(self) -> int:
        return self.basis.n_modes

    @property
    def mode_names(self) -> list[str]:
        return list(self.basis.names)

    @property
    def collecting_area(self) -> float:
        """Pupil collecting area, m^2."""
        return self.pupil.area

    @functools.cached_property
    def mode_covariance(self) -> np.ndarray:
        """Pupil-averaged covariance <Z_i Z_j> - <Z_i><Z_j> of the (unit-rms) modes."""
        return pupil_covariance(self._modes_in)

    def _coefficients(self, coeffs: np.ndarray) -> np.ndarray:
        """Coefficients as (n, n_modes) floats, m rms; InputError on a wrong mode count."""
        coeffs = np.atleast_2d(np.asarray(coeffs, dtype=float))
        require(coeffs.shape[1] == self.n_modes, f"coeffs need {self.n_modes} modes, got {coeffs.shape[1]}")
        return coeffs


class OpticalSensor(PupilModes, ABC):
    """Shared machinery for the hcipy sensors: pupil field, batching, reference and calibration.

    Subclasses implement :meth:`_detect`, mapping pupil fields (n, n_grid), normalised so that
    sum(|E|^2 * weights) = 1, to detector images (n, n_pixels) in fractions of those photons.
    """

    name = "optical"
    default_pixels_per_pupil: int  # each model's own sampling

    def __init__(self, pupil: Pupil, basis: ModalBasis, wavelength: float = DEFAULT_WAVELENGTH,
                 static_opd: np.ndarray | None = None, svd_cutoff: float = DEFAULT_SVD_CUTOFF,
                 poke_amplitude: float = DEFAULT_POKE, batch_size: int = 200):
        require(100e-9 <= wavelength <= 5e-6, f"wavelength must be in [100 nm, 5 um], got {wavelength} m")
        require(0.0 < svd_cutoff < 1.0, f"svd-cutoff must be in (0, 1), got {svd_cutoff}")
        self.pupil = pupil
        self.basis = basis
        self.wavelength = float(wavelength)
        self.svd_cutoff = float(svd_cutoff)
        self.poke_amplitude = float(poke_amplitude)
        self.batch_size = int(batch_size)
        self.static_opd = make_static_wfe(pupil) if static_opd is None else np.asarray(static_opd, float)
        inside = pupil.inside
        self._inside = inside
        self._modes_in = basis.modes[:, inside]  # (n_modes, n_in)
        self._amp_in = 1.0 / np.sqrt(pupil.area)  # field amplitude: sum |E|^2 w = 1
        self._static_phase_in = 2 * np.pi / self.wavelength * self.static_opd[inside]

    def pupil_field(self, coeffs: np.ndarray) -> hcipy.Field:
        """Pupil electric fields (n, n_grid) for coefficients (n, n_modes) in m rms, static WFE included."""
        coeffs = self._coefficients(coeffs)
        phase = self._static_phase_in + (2 * np.pi / self.wavelength) * (coeffs @ self._modes_in)
        field = np.zeros((coeffs.shape[0], self.pupil.grid.size), dtype=complex)
        field[:, self._inside] = self._amp_in * np.exp(1j * phase)
        return hcipy.Field(field, self.pupil.grid)

    @abstractmethod
    def _detect(self, field: hcipy.Field) -> np.ndarray:
        """Detector images (n, n_pixels) from normalised pupil fields (n, n_grid)."""

    def images(self, coeffs: np.ndarray) -> np.ndarray:
        """Noiseless images (n, n_pixels), fraction of the pupil photons per pixel."""
        coeffs = np.atleast_2d(np.asarray(coeffs, dtype=float))
        out = [self._detect(self.pupil_field(coeffs[i:i + self.batch_size]))
               for i in range(0, coeffs.shape[0], self.batch_size)]
        return np.concatenate(out, axis=0)

    @functools.cached_property
    def reference_image(self) -> np.ndarray:
        return self.images(np.zeros((1, self.n_modes)))[0]

    @functools.cached_property
    def reconstructor(self) -> SensorReconstructor:
        im = push_pull_interaction_matrix(self.images, self.n_modes, self.poke_amplitude)
        return SensorReconstructor(self.reference_image, im, self.svd_cutoff)

    @property
    def n_pixels(self) -> int:
        return self.reference_image.size

    @abstractmethod
    def image_panels(self, image: np.ndarray) -> list[np.ndarray]:
        """2-D views of a flat image (n_pixels,) for plotting, one per detector area."""


class BinnedDetectorSensor:
    """A pupil-imaging sensor read by a coarser detector: ``factor`` x ``factor`` fine pixels per detector pixel.

    Detector pixel edges sit on the pupil edge; the fine grid's margin on each side becomes one extra (thin) row
    and column of detector pixels.  Images sum fine images (fractions of pupil photons), so units are unchanged.
    """

    def __init__(self, fine, detector_pixels_per_pupil: int):
        p = fine.pupil
        require(p.pixels_per_pupil % detector_pixels_per_pupil == 0,
                f"the simulation sampling ({p.pixels_per_pupil} px/pupil) must be a multiple of the detector's "
                f"({detector_pixels_per_pupil} px/pupil)")
        self.fine = fine
        self.name = f"{fine.name}-{detector_pixels_per_pupil}px"
        n = p.grid.shape[0]
        margin = (n - p.pixels_per_pupil) // 2
        factor = p.pixels_per_pupil // detector_pixels_per_pupil
        edges = [0] + [margin + k * factor for k in range(detector_pixels_per_pupil + 1)] + [n]
        edges = sorted(set(edges))
        label = np.searchsorted(edges, np.arange(n), side="right") - 1  # coarse index of each fine row
        self.shape = (len(edges) - 1, len(edges) - 1)
        coarse = (label[:, None] * self.shape[1] + label[None, :]).ravel()  # [iy, ix] raster of hcipy grids
        self._bin = np.zeros((self.shape[0] * self.shape[1], n * n))
        self._bin[coarse, np.arange(n * n)] = 1.0
        self.n_modes, self.mode_names, self.wavelength = fine.n_modes, fine.mode_names, fine.wavelength
        self.collecting_area, self.mode_covariance = fine.collecting_area, fine.mode_covariance
        self.poke_amplitude = fine.poke_amplitude
        self.detector_pixels_per_pupil = detector_pixels_per_pupil

    def images(self, coeffs: np.ndarray) -> np.ndarray:
        return self.fine.images(coeffs) @ self._bin.T

    @functools.cached_property
    def reference_image(self) -> np.ndarray:
        return self.fine.reference_image @ self._bin.T

    @functools.cached_property
    def reconstructor(self) -> SensorReconstructor:
        im = push_pull_interaction_matrix(self.images, self.n_modes, self.poke_amplitude)
        return SensorReconstructor(self.reference_image, im, self.fine.svd_cutoff)

    def image_panels(self, image: np.ndarray) -> list[np.ndarray]:
        return [np.asarray(image).reshape(self.shape)]


def image_response(sensor: WavefrontSensor) -> np.ndarray:
    """Push-pull image response (n_pixels, n_modes) per m rms, in image units (fraction per pixel)."""
    amplitude = getattr(sensor, "poke_amplitude", DEFAULT_POKE)
    return push_pull_interaction_matrix(sensor.images, sensor.n_modes, amplitude)
