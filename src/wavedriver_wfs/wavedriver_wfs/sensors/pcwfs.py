"""DM-based pupil-chopping WFS (PCWFS; Gerard et al. 2022, 2023; Soto et al. 2023).

A DM in the WFS path "chops" a region at the pupil edge: it adds a phase ramp of peak-to-valley
``chop_amplitude`` rad over the region, which throws that region's light sideways in the focal
plane so it interferes with the rest of the PSF. The frame is split into two equal exposures with
the chop at +A and -A (each gets half the photons); the detector images both focal planes, so the
image vector is the two PSFs side by side. The asymmetric chop breaks the even-phase blindness of a
plain PSF, as in differential-OTF wavefront sensing.

Ridgelines (the edge of the chopped region), chop fraction f = 0.3 of D along +x:
- ``straight`` (continuous DM): the region beyond a straight line at x_max - f D; the ramp rises
  linearly from 0 on the ridgeline to A at the pupil's x_max, so the DM surface is continuous.
- ``hexagonal`` (segmented DM): the pupil inside a hexagon of circumscribed diameter f D whose outer
  vertex touches the pupil edge at x_max; the ramp goes linearly in x from 0 to A across the hexagon
  and the phase steps back to 0 outside it (a tilted DM segment).

Detector: Nyquist-sampled focal plane, 2 px per lambda/D, field of view +/- 16 lambda/D (the
light of a tilted segment, and the chopped light at ~A/(2 pi f) lambda/D, stays inside it), cut to
+/- (P/2 - 1) lambda/D for a pupil sampled with P < 34 px: a P-pixel pupil's spectrum repeats every
P lambda/D, so a wider field would count light twice.

Propagation: the Fraunhofer transform as two matrix products on the pupil's bounding box
(``sensor.fraunhofer_matrices``), the same DFT as hcipy's ``FraunhoferPropagator``; both chop
states of a whole batch go through it at once.
"""
from __future__ import annotations

import hcipy
import numpy as np

from wavedriver_sim.errors import require
from wavedriver_wfs.sensors.base import OpticalSensor, fraunhofer_matrices, support_box

FOCAL_SAMPLING = 2.0  # px per lambda/D
FOCAL_HALF_WIDTH = 16.0  # lambda/D
RIDGELINES = ("straight", "hexagonal")


def chop_phase(pupil, amplitude: float, fraction: float = 0.3, ridgeline: str = "straight") -> np.ndarray:
    """DM chop phase map (n_grid,) in rad, PV ``amplitude`` over the pupil; see the module docstring."""
    require(ridgeline in RIDGELINES, f"ridgeline must be one of {', '.join(RIDGELINES)}; got {ridgeline!r}")
    require(0.0 < fraction < 1.0, f"chop fraction must be in (0, 1) of D, got {fraction}")
    x, y = pupil.grid.x, pupil.grid.y
    inside = pupil.inside
    x_max = x[inside].max()
    width = fraction * pupil.diameter
    if ridgeline == "straight":
        ramp = np.clip((x - (x_max - width)) / width, 0.0, 1.0)
    else:
        centre = x_max - width / 2
        # flat-topped hexagon of circumradius width/2 centred at (centre, 0): vertices at +/- x
        u, v = np.abs(x - centre), np.abs(y)
        r = width / 2
        in_hex = (v <= np.sqrt(3) / 2 * r) & (np.sqrt(3) * u + v <= np.sqrt(3) * r)
        ramp = np.where(in_hex, (x - (centre - r)) / width, 0.0)
    ramp = np.where(inside, ramp, 0.0)
    return amplitude * ramp / ramp[inside].max()


class PupilChoppingWFS(OpticalSensor):
    """PCWFS with chop states +A and -A, half the photons each."""

    name = "pcwfs"
    default_pixels_per_pupil = 48

    def __init__(self, pupil, basis, chop_amplitude: float = 12.0, chop_fraction: float = 0.3,
                 ridgeline: str = "straight", **kwargs):
        require(0.0 < chop_amplitude <= 100.0, f"chop-amplitude must be in (0, 100] rad PV, got {chop_amplitude}")
        super().__init__(pupil, basis, **kwargs)
        self.chop_amplitude = float(chop_amplitude)
        self.ridgeline = ridgeline
        chop = chop_phase(pupil, chop_amplitude, chop_fraction, ridgeline)
        self._rows, self._cols = support_box(pupil.inside, pupil.grid.shape)
        box = chop.reshape(pupil.grid.shape)[self._rows, self._cols]
        self._chops = np.stack([np.exp(1j * box), np.exp(-1j * box)])  # (2, ny_box, nx_box)
        resolution = self.wavelength / pupil.diameter
        half_width = min(FOCAL_HALF_WIDTH, pupil.pixels_per_pupil / 2 - 1)
        self._focal_grid = hcipy.make_focal_grid(FOCAL_SAMPLING, half_width, spatial_resolution=resolution)
        x, y = pupil.grid.separated_coords
        self._ay, ax = fraunhofer_matrices(x[self._cols], y[self._rows], pupil.grid.delta,
                                           self._focal_grid, self.wavelength)
        self._ax_t = ax.T.copy()

    def _detect(self, field: hcipy.Field) -> np.ndarray:
        e = np.asarray(field).reshape((-1,) + tuple(self.pupil.grid.shape))[:, self._rows, self._cols]
        focal = self._ay @ ((e[:, None] * self._chops) @ self._ax_t)  # (n, 2 chops, n_v, n_u)
        return 0.5 * (focal.real ** 2 + focal.imag ** 2).reshape(e.shape[0], -1)

    def image_panels(self, image: np.ndarray) -> list[np.ndarray]:
        half = np.asarray(image).size // 2
        return [np.asarray(image)[:half].reshape(self._focal_grid.shape),
                np.asarray(image)[half:].reshape(self._focal_grid.shape)]
