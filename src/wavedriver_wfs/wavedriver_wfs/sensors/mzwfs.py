"""Mach-Zehnder WFS (MZWFS) as the paper describes it.

A 50:50 shallow-angle beam splitter in the focal plane makes two copies of the focal field (each
1/sqrt(2) in amplitude) with a differential tilt, so that in the downstream pupil plane the two
pupil images sit side by side, their centres ``separation`` = 1.1 D apart. A lens re-images that
plane onto the detector, where the two pupils interfere and form fringes across the PSF.

Implementation: the downstream pupil plane is built directly (the focal-plane tilt is a pure
translation of the pupil image; the shift is rounded to whole pupil pixels, the rounded value is
``separation_actual``) and Fraunhofer-propagated to a focal plane sampled at
2 x (1 + separation) px per lambda/D (Nyquist for the two-pupil intensity), +/- 12 lambda/D
(cut to +/- (P/2 - 1) lambda/D for P < 26 px per pupil, where the sampled pupil's spectrum repeats).
The two-pupil plane is never stored: its Fraunhofer transform is the DFT of the pupil's bounding
box with the x matrix summed over both copies' positions (``sensor.fraunhofer_matrices``), the
same sum as hcipy's ``FraunhoferPropagator`` on the wide grid.

Physics note: both copies carry the same field, so the image is the PSF times a fringe pattern,
|F(u)|^2 (1 + cos(2 pi s u / lambda)). Like any plain PSF of a centro-symmetric pupil it responds
to first order only to the part of the phase that is odd under inversion; even modes are seen only
through their cross term with the static WFE, so they are weakly sensed and non-linear.
"""
from __future__ import annotations

import hcipy
import numpy as np

from wavedriver_sim.errors import require
from wavedriver_wfs.sensors.base import OpticalSensor, fraunhofer_matrices, support_box

FOCAL_HALF_WIDTH = 12.0  # lambda/D


class MachZehnderWFS(OpticalSensor):
    """Two interfering pupil copies 1.1 D apart, imaged in a focal plane."""

    name = "mzwfs"
    default_pixels_per_pupil = 48

    def __init__(self, pupil, basis, separation: float = 1.1, **kwargs):
        require(1.0 <= separation <= 4.0, f"MZWFS pupil separation must be in [1, 4] D, got {separation}")
        super().__init__(pupil, basis, **kwargs)
        ny, nx = pupil.grid.shape
        self._shift = int(round(separation * pupil.pixels_per_pupil))
        self.separation_actual = self._shift / pupil.pixels_per_pupil
        pitch = pupil.grid.delta[0]
        wide = hcipy.make_uniform_grid([nx + self._shift, ny], [(nx + self._shift) * pitch, ny * pitch])
        q = np.ceil(2 * (1 + self.separation_actual) * 10) / 10
        resolution = self.wavelength / pupil.diameter
        half_width = min(FOCAL_HALF_WIDTH, pupil.pixels_per_pupil / 2 - 1)
        self._focal_grid = hcipy.make_focal_grid(q, half_width, spatial_resolution=resolution)
        self._rows, self._cols = support_box(pupil.inside, pupil.grid.shape)
        x_wide, y_wide = wide.separated_coords
        cols = np.arange(nx)[self._cols]
        self._ay, ax_first = fraunhofer_matrices(x_wide[cols], y_wide[self._rows], wide.delta,
                                                 self._focal_grid, self.wavelength)
        _, ax_second = fraunhofer_matrices(x_wide[cols + self._shift], y_wide[self._rows], wide.delta,
                                           self._focal_grid, self.wavelength)
        self._ax_t = ((ax_first + ax_second) / np.sqrt(2)).T.copy()  # both copies, 1/sqrt(2) each

    def _detect(self, field: hcipy.Field) -> np.ndarray:
        e = np.asarray(field).reshape((-1,) + tuple(self.pupil.grid.shape))[:, self._rows, self._cols]
        focal = self._ay @ (e @ self._ax_t)  # (n, n_v, n_u)
        return (focal.real ** 2 + focal.imag ** 2).reshape(e.shape[0], -1)

    def image_panels(self, image: np.ndarray) -> list[np.ndarray]:
        return [np.asarray(image).reshape(self._focal_grid.shape)]
