"""Scalar beam-propagation method (BPM): symmetric split-step Fourier with an absorbing boundary.

One step of length dz (Strang splitting, second order in dz):

    E <- D(dz/2) S(z_mid) D(dz/2) E,   D = exp(i (k_z - k_ref) dz) in the Fourier domain,
                                       S = exp(i k0 (n^2 - n_ref^2) / (2 n_ref) dz - sigma dz) in real space.

Diffraction is **wide-angle** by default: k_z = sqrt(k_ref^2 - kx^2 - ky^2), exact for the homogeneous reference
medium k_ref = k0 n_ref (``wide_angle=False`` gives the paraxial k_z = k_ref - (kx^2 + ky^2) / (2 k_ref)).  The
index contrast enters as a thin phase screen with the weak-guidance potential k0 (n^2 - n_ref^2) / (2 n_ref),
i.e. the Helmholtz operator sqrt(k_ref^2 + nabla_t^2 + k0^2 (n^2 - n_ref^2)) expanded to first order in the
contrast; the neglected terms are O(k0 (n^2 - n_ref^2)^2 / n^3) ~ 1e-4 rad/um here (checked against the exact
LP dispersion equation in the tests).  Only forward-travelling waves are modelled (no reflections).

The absorber is a quadratic ramp of damping sigma over the last ``absorber_width`` of each side of the window, so
light leaving the window is removed instead of wrapping around through the periodic FFT.  Both factors of a step
are symmetric matrices, so a full propagation U satisfies U^T = U run through the reversed structure: this exact
reciprocity is what transfer.py uses to get all mode-to-port couplings from one backward run per port.
Units: metres, rad/m.
"""
from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import scipy.fft

from wavedriver_sim.errors import require


@dataclass(frozen=True)
class BPMGrid:
    """Square n x n grid of pitch dx (m), centred on the axis (pixel centres at (i - (n-1)/2) dx)."""

    n: int
    dx: float

    def __post_init__(self) -> None:
        require(self.n >= 16, f"BPM grid size n must be >= 16, got {self.n}")
        require(self.dx > 0, f"BPM grid pitch dx must be > 0 m, got {self.dx}")

    @property
    def x(self) -> np.ndarray:
        return (np.arange(self.n) - (self.n - 1) / 2) * self.dx

    @property
    def half_width(self) -> float:
        return self.n * self.dx / 2

    @property
    def weight(self) -> float:
        """Area of one pixel (m^2)."""
        return self.dx**2

    def coords(self) -> tuple[np.ndarray, np.ndarray]:
        """(X, Y) arrays of shape (n, n), index order [iy, ix]."""
        return np.meshgrid(self.x, self.x, indexing="xy")


class IndexProfile(Protocol):
    """Refractive-index structure along z: n_ref and delta_n2(z) = n(x, y, z)^2 - n_ref^2 on the BPM grid."""

    n_ref: float

    def delta_n2(self, z: float) -> np.ndarray: ...


def disk_fraction(r: np.ndarray, radius: float | np.floating, dx: float | np.floating) -> np.ndarray:
    """Smooth (anti-aliased) inside-fraction of a disk of ``radius`` at distances r: linear ramp over one pixel."""
    return np.clip((radius - r) / dx + 0.5, 0.0, 1.0)


class SplitStepBPM:
    """Split-step Fourier BPM at one wavelength (m) on ``grid``; batched fields (..., n, n)."""

    def __init__(
        self,
        grid: BPMGrid,
        wavelength: float,
        n_ref: float,
        absorber_width: float,
        absorber_strength: float = 1e5,
        wide_angle: bool = True,
        dtype=np.complex64,
    ):
        require(wavelength > 0, f"wavelength must be > 0 m, got {wavelength}")
        require(n_ref >= 1.0, f"n_ref must be >= 1, got {n_ref}")
        require(
            0 <= absorber_width < grid.half_width / 2,
            f"absorber_width must be in [0, {grid.half_width / 2:.3g}) m, got {absorber_width}",
        )
        require(absorber_strength >= 0, f"absorber_strength must be >= 0 1/m, got {absorber_strength}")
        self.grid = grid
        self.wavelength = wavelength
        self.k0 = 2 * math.pi / wavelength
        self.n_ref = n_ref
        self.k_ref = self.k0 * n_ref
        self.wide_angle = wide_angle
        self.dtype = np.dtype(dtype)
        kx = 2 * math.pi * np.fft.fftfreq(grid.n, d=grid.dx)
        kt2 = kx[None, :] ** 2 + kx[:, None] ** 2
        if wide_angle:
            kz = np.sqrt((self.k_ref**2 - kt2).astype(complex))  # evanescent parts decay
            self._dkz = kz - self.k_ref
        else:
            self._dkz = (-kt2 / (2 * self.k_ref)).astype(complex)
        x = grid.x
        inner = grid.half_width - absorber_width
        ramp = np.clip((np.abs(x) - inner) / max(absorber_width, 1e-30), 0.0, 1.0) ** 2 if absorber_width > 0 else 0 * x
        self.sigma = absorber_strength * np.maximum(ramp[None, :], ramp[:, None])  # 1/m, [iy, ix]
        self.absorber_inner_half_width = inner

    def diffraction(self, dz: float) -> np.ndarray:
        """Fourier-domain diffraction factor for a step |dz| (m)."""
        return np.exp(1j * self._dkz * abs(dz)).astype(self.dtype)

    def screen(self, delta_n2: np.ndarray, dz: float) -> np.ndarray:
        """Real-space phase/absorption screen for a step |dz| (m) through n^2 - n_ref^2 = delta_n2."""
        return _Screen(self, dz)(delta_n2).copy()

    def propagate(
        self,
        field: np.ndarray,
        profile: IndexProfile,
        z_start: float,
        z_end: float,
        dz: float,
        monitor: Callable[[float, np.ndarray], None] | None = None,
        monitor_every: int = 1,
    ) -> np.ndarray:
        """Propagate ``field`` (..., n, n) from z_start to z_end (either order) in steps of at most |dz| (m).

        The structure is sampled at step mid-points; ``monitor(z, field)`` is called after every
        ``monitor_every``-th step with the field at the end of that step.
        """
        require(dz != 0 and np.isfinite(dz), f"BPM step dz must be non-zero, got {dz}")
        length = z_end - z_start
        n_steps = max(1, int(math.ceil(abs(length) / abs(dz) - 1e-9)))
        step = length / n_steps
        e = np.array(field, dtype=self.dtype, copy=True)
        half = self.diffraction(step / 2)
        full = self.diffraction(step)
        fft = lambda a: scipy.fft.fft2(a, workers=1, overwrite_x=True)  # noqa: E731
        ifft = lambda a: scipy.fft.ifft2(a, workers=1, overwrite_x=True)  # noqa: E731
        screen = _Screen(self, step)
        spec = fft(e) * half
        for i in range(n_steps):
            if i:
                spec *= full  # the two half steps between consecutive screens merged
            e = ifft(spec)
            e *= screen(profile.delta_n2(z_start + (i + 0.5) * step))
            spec = fft(e)
            if monitor is not None and ((i + 1) % monitor_every == 0 or i == n_steps - 1):
                monitor(z_start + (i + 1) * step, ifft(spec * half))
        return ifft(spec * half)


class _Screen:
    """Reusable screen builder for a fixed step: exp(-sigma |dz|) (cos + i sin)(k0 dz delta_n2 / (2 n_ref))."""

    def __init__(self, bpm: SplitStepBPM, dz: float):
        real = np.float32 if bpm.dtype == np.complex64 else np.float64
        self._coef = bpm.k0 / (2 * bpm.n_ref) * abs(dz)
        self._absorb = np.exp(-bpm.sigma * abs(dz)).astype(real)
        self._real = real
        self._buf = np.empty(bpm.sigma.shape, dtype=bpm.dtype)

    def __call__(self, delta_n2: np.ndarray) -> np.ndarray:
        phase = (self._coef * delta_n2).astype(self._real, copy=False)
        np.cos(phase, out=self._buf.real)
        np.sin(phase, out=self._buf.imag)
        self._buf *= self._absorb
        return self._buf


def power(field: np.ndarray, grid: BPMGrid) -> np.ndarray:
    """Power sum(|E|^2) dx^2 of each field in a batch (..., n, n)."""
    return np.sum(np.abs(field) ** 2, axis=(-2, -1)) * grid.weight


@dataclass(frozen=True)
class StraightFibreProfile:
    """Straight step-index fibre on the BPM grid: core radius (m), indices; n_ref = n_cladding."""

    grid: BPMGrid
    core_radius: float
    n_core: float
    n_cladding: float

    @property
    def n_ref(self) -> float:
        return self.n_cladding

    def delta_n2(self, z: float) -> np.ndarray:
        X, Y = self.grid.coords()
        return (self.n_core**2 - self.n_cladding**2) * disk_fraction(np.hypot(X, Y), self.core_radius, self.grid.dx)


class TaperedFibreProfile:
    """Step-index fibre whose core radius (m) changes linearly from r0 at z=0 to r1 at z=length."""

    def __init__(self, grid: BPMGrid, r0: float, r1: float, length: float, n_core: float, n_cladding: float):
        self.grid, self.r0, self.r1, self.length = grid, r0, r1, length
        self.n_core, self.n_cladding = n_core, n_cladding
        X, Y = grid.coords()
        self._r = np.hypot(X, Y)

    @property
    def n_ref(self) -> float:
        return self.n_cladding

    def delta_n2(self, z: float) -> np.ndarray:
        radius = self.r0 + (self.r1 - self.r0) * min(max(z / self.length, 0.0), 1.0)
        return (self.n_core**2 - self.n_cladding**2) * disk_fraction(self._r, radius, self.grid.dx)


class LanternProfile:
    """Tapered 4-core lantern (see geometry.py) on the BPM grid; n_ref = n_cladding.

    n^2 = n_jacket^2 outside the cladding disk of radius s(z) R_clad, n_cladding^2 inside it, n_core^2 inside the
    four core disks of radius s(z) r_core centred at s(z) c_k.  Disk edges are anti-aliased: the cladding with a
    one-pixel linear ramp, the (possibly sub-pixel) cores by 8 x 8 supersampling of that ramp, so the structure
    varies smoothly with z instead of jumping pixel by pixel.
    """

    supersample = 8

    def __init__(self, geometry, grid: BPMGrid):
        self.geometry = geometry
        self.grid = grid
        self.n_ref = geometry.n_cladding
        X, Y = grid.coords()
        self._r = np.hypot(X, Y).astype(np.float32)
        self._jacket = geometry.n_jacket**2 - geometry.n_cladding**2
        self._core = geometry.n_core**2 - geometry.n_cladding**2
        ss = self.supersample
        self._sub = (np.arange(ss) - (ss - 1) / 2) / ss * grid.dx  # sub-pixel offsets

    def delta_n2(self, z: float) -> np.ndarray:
        g, grid = self.geometry, self.grid
        s = g.scale(z)
        inside_cladding = disk_fraction(self._r, np.float32(s * g.cladding_diameter / 2), np.float32(grid.dx))
        out = np.float32(self._jacket) * (1.0 - inside_cladding)
        r_core = s * g.core_diameter / 2
        x = grid.x
        half = r_core + 2 * grid.dx
        dsub = grid.dx / self.supersample
        for cx, cy in s * g.core_offsets():
            ix = np.nonzero(np.abs(x - cx) <= half)[0]
            iy = np.nonzero(np.abs(x - cy) <= half)[0]
            if ix.size == 0 or iy.size == 0:
                continue
            sx = (x[ix, None] + self._sub[None, :]).ravel() - cx  # (nx * ss,)
            sy = (x[iy, None] + self._sub[None, :]).ravel() - cy
            frac = disk_fraction(np.hypot(sx[None, :], sy[:, None]), r_core, dsub)
            frac = frac.reshape(iy.size, self.supersample, ix.size, self.supersample).mean(axis=(1, 3))
            out[np.ix_(iy, ix)] += self._core * frac
        return out
