"""Injection of the telescope focus into the lantern's multimode end (hcipy Fraunhofer propagation).

A 6 m telescope focuses at f-number F (default 5.656) onto the MM end, centred on the lantern axis.  The
focal-plane field E_f = P E_pupil (hcipy FraunhoferPropagator, focal length F D) is projected onto the MM-end
guided LP modes M_j: c_j = <M_j, P E_pupil>.  Light outside the guided modes (radiation modes) is lost.
Because hcipy's FraunhoferPropagator.backward is the adjoint of forward (matrix Fourier transform), the
projection is computed once per mode as a pupil-plane "back-projected mode" B_j = P^H M_j, so
c_j = sum_p w_p conj(B_j) E_pupil and the port amplitudes are a = T c = Q E_pupil with Q = T conj(B) w.
Pupil fields are normalised to unit power, so |a|^2 are fractions of the photons entering the pupil.
Units: m.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import hcipy
import numpy as np

from wavedriver_sim.errors import require

from .geometry import PAPER_F_NUMBER
from .modes import sampled_modes
from .transfer import TransferMatrix


@dataclass(frozen=True)
class Injection:
    """Focusing onto the MM end: f-number (> 0) and telescope diameter (m)."""

    f_number: float = PAPER_F_NUMBER
    diameter: float = 6.0

    def __post_init__(self) -> None:
        require(np.isfinite(self.f_number) and self.f_number > 0, f"f_number must be > 0, got {self.f_number}")
        require(self.diameter > 0, f"telescope diameter must be > 0 m, got {self.diameter}")

    @property
    def focal_length(self) -> float:
        return self.f_number * self.diameter


def focal_grid(tm: TransferMatrix, injection: Injection, oversampling: float = 4.0, extent: float = 4.0):
    """Physical focal-plane grid covering +/- ``extent`` MM radii, pixel <= lambda F / ``oversampling``."""
    radius = tm.multimode_fibre.core_radius
    pixel = tm.wavelength * injection.f_number / oversampling
    n = int(math.ceil(2 * extent * radius / pixel))
    n += n % 2  # even: no pixel exactly on the axis
    return hcipy.make_pupil_grid(n, n * pixel)


def focal_modes(tm: TransferMatrix, grid) -> np.ndarray:
    """(n_modes, n_focal) MM-end mode fields on ``grid``, unit power sum(|M|^2 w) = 1."""
    return sampled_modes(tm.multimode_fibre, list(tm.modes), grid.x, grid.y, grid.weights)


def mode_projector(tm: TransferMatrix, pupil_grid, inside: np.ndarray, injection: Injection) -> np.ndarray:
    """(n_modes, n_inside) complex C with c = C @ E_inside: MM-mode amplitudes from pupil fields."""
    fgrid = focal_grid(tm, injection)
    prop = hcipy.FraunhoferPropagator(pupil_grid, fgrid, focal_length=injection.focal_length)
    modes = focal_modes(tm, fgrid)
    back = np.stack([
        np.asarray(prop.backward(hcipy.Wavefront(hcipy.Field(m.astype(complex), fgrid), tm.wavelength)).electric_field)
        for m in modes
    ])
    weights = np.broadcast_to(np.asarray(pupil_grid.weights, dtype=float), (pupil_grid.size,))
    return np.conj(back[:, inside]) * weights[inside][None, :]


def port_projector(tm: TransferMatrix, pupil_grid, inside: np.ndarray, injection: Injection) -> np.ndarray:
    """(4, n_inside) complex Q: port amplitudes = Q @ E_inside for unit-power pupil fields."""
    return tm.matrix @ mode_projector(tm, pupil_grid, inside, injection)


def flat_pupil_field(pupil_grid, inside: np.ndarray) -> np.ndarray:
    """Unit-power flat field on the illuminated pixels (n_inside,)."""
    weights = np.broadcast_to(np.asarray(pupil_grid.weights, dtype=float), (pupil_grid.size,))[inside]
    return np.full(inside.sum(), 1.0 / math.sqrt(weights.sum()), dtype=complex)


def flat_coupling(tm: TransferMatrix, pupil_grid, inside: np.ndarray, injection: Injection) -> dict:
    """Flat-wavefront fractions of pupil photons: into MM guided modes, and into the four ports (sum)."""
    e = flat_pupil_field(pupil_grid, inside)
    c = mode_projector(tm, pupil_grid, inside, injection) @ e
    ports = tm.matrix @ c
    return {"guided": float(np.sum(abs(c) ** 2)), "ports": float(np.sum(abs(ports) ** 2)),
            "port_fluxes": np.abs(ports) ** 2}


def f_number_scan(tms: list[TransferMatrix], pupil_grid, inside, f_numbers, diameter: float = 6.0) -> np.ndarray:
    """Flat-wavefront port throughput (n_f, n_wavelengths) for each f-number."""
    out = np.empty((len(f_numbers), len(tms)))
    for i, f in enumerate(f_numbers):
        inj = Injection(float(f), diameter)
        for j, tm in enumerate(tms):
            out[i, j] = flat_coupling(tm, pupil_grid, inside, inj)["ports"]
    return out
