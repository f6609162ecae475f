"""Zernike wavefront sensor (ZWFS): a focal-plane phase dot, the pupil re-imaged on the detector.

With a pupil field E, the dot of diameter ``dot_diameter`` lambda/D and phase step theta
multiplies the focal-plane field by 1 + (exp(i theta) - 1) M(u), M the dot's indicator, so the
re-imaged pupil field is E_out = E - (1 - exp(i theta)) b, with b = F^-1[M F[E]] the low-pass
"reference wave" (Fraunhofer transforms as precomputed DFT matrices, ``sensor.fraunhofer_matrices``:
forward from the pupil's bounding box to the dot's focal grid, back to the whole pupil grid; the
same energy-conserving transforms as hcipy's ``FraunhoferPropagator``).
Detector pixels are the pupil-grid pixels (``pixels_per_pupil`` across D plus the grid margin),
so light scattered just outside the geometric pupil is kept. Monochromatic: this is the paper's
"perfectly achromatic" ZWFS (V-band photon flux, no PSF or mask chromaticity).

Default dot: 2 lambda/D diameter, pi/2 step (Chambouleyron et al. 2021); the classic ZWFS is
``dot_diameter=1.06``.
"""
from __future__ import annotations

import hcipy
import numpy as np

from wavedriver_sim.errors import require
from wavedriver_wfs.sensors.base import OpticalSensor, fraunhofer_matrices, support_box

DOT_SAMPLING = 8.0  # focal-plane samples per lambda/D across the dot
DOT_SUPERSAMPLING = 8  # sub-samples per focal pixel for the dot edge (grey mask)


class ZernikeWFS(OpticalSensor):
    """ZWFS on a pupil; see the module docstring for the optics."""

    name = "zwfs"
    default_pixels_per_pupil = 48

    def __init__(self, pupil, basis, dot_diameter: float = 2.0, phase_step: float = np.pi / 2, **kwargs):
        require(0.1 <= dot_diameter <= 10.0, f"dot-diameter must be in [0.1, 10] lambda/D, got {dot_diameter}")
        require(0.0 < phase_step < 2 * np.pi, f"ZWFS phase step must be in (0, 2 pi) rad, got {phase_step}")
        super().__init__(pupil, basis, **kwargs)
        self.dot_diameter = float(dot_diameter)
        self.phase_step = float(phase_step)
        resolution = self.wavelength / pupil.diameter  # rad per lambda/D at focal length 1
        self._focal_grid = hcipy.make_focal_grid(DOT_SAMPLING, dot_diameter / 2 + 1.0 / DOT_SAMPLING,
                                                 spatial_resolution=resolution)
        dot = hcipy.evaluate_supersampled(hcipy.make_circular_aperture(dot_diameter * resolution),
                                          self._focal_grid, DOT_SUPERSAMPLING)
        self._dot = np.asarray(dot).reshape(self._focal_grid.shape)
        self._rows, self._cols = support_box(pupil.inside, pupil.grid.shape)
        x, y = pupil.grid.separated_coords
        ay, ax = fraunhofer_matrices(x, y, pupil.grid.delta, self._focal_grid, self.wavelength)
        self._ay_in, self._ax_in_t = ay[:, self._rows], ax[:, self._cols].T.copy()
        # back transform to every pupil-grid pixel: the adjoint DFT, divided by the pupil pixel area
        dx, dy = pupil.grid.delta
        self._ay_back, self._ax_back = ay.conj().T / dy, ax.conj() / dx

    def _detect(self, field: hcipy.Field) -> np.ndarray:
        e: np.ndarray = np.asarray(field).reshape((-1,) + tuple(self.pupil.grid.shape))  # (n, ny, nx)
        focal = self._ay_in @ (e[:, self._rows, self._cols] @ self._ax_in_t)  # (n, n_v, n_u)
        b = self._ay_back @ ((self._dot * focal) @ self._ax_back)  # (n, ny, nx)
        out = e - (1 - np.exp(1j * self.phase_step)) * b
        return (out.real ** 2 + out.imag ** 2).reshape(e.shape[0], -1) * self.pupil.grid.weights

    def image_panels(self, image: np.ndarray) -> list[np.ndarray]:
        return [np.asarray(image).reshape(self.pupil.grid.shape)]
