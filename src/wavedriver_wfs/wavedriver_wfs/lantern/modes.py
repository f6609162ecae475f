"""Scalar LP modes of a step-index fibre from the exact LP dispersion equation.

For azimuthal order l, u = a sqrt(k0^2 n1^2 - beta^2), w = a sqrt(beta^2 - k0^2 n2^2), u^2 + w^2 = V^2, the
scalar (weak-guidance) eigenvalue equation u J_{l-1}(u)/J_l(u) = -w K_{l-1}(w)/K_l(w) is solved in the pole-free
form g(u) = u J_{l+1}(u) K_l(w) - w K_{l+1}(w) J_l(u) = 0 (exponentially scaled K to avoid overflow).
Fields: J_l(u r/a)/J_l(u) inside, K_l(w r/a)/K_l(w) outside, times cos(l phi) or sin(l phi).
Lengths in metres; beta in rad/m.
"""
from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import brentq
from scipy.special import jv, kve

from wavedriver_sim.errors import require


@dataclass(frozen=True)
class LPMode:
    """One LP_lm mode (one orientation): parity +1 = cos(l phi), -1 = sin(l phi) (l = 0 has parity +1 only)."""

    l: int
    m: int
    parity: int
    u: float
    w: float

    @property
    def name(self) -> str:
        if self.l == 0:
            return f"LP0{self.m}"
        return f"LP{self.l}{self.m}{'a' if self.parity > 0 else 'b'}"

    @property
    def b(self) -> float:
        """Normalised propagation constant w^2 / V^2 in [0, 1]."""
        return self.w**2 / (self.u**2 + self.w**2)


def _dispersion(u: np.ndarray, l: int, v: float) -> np.ndarray:
    w = np.sqrt(np.maximum(v**2 - u**2, 1e-300))
    # kve(n, w) = K_n(w) exp(w): the common exp(w) cancels in g(u).
    return u * jv(l + 1, u) * kve(l, w) - w * kve(l + 1, w) * jv(l, u)


def solve_lp_order(v: float, l: int, n_samples: int = 4000) -> list[float]:
    """All u solutions (ascending, i.e. m = 1, 2, ...) of the LP dispersion equation for order l at V."""
    require(v > 0, f"V number must be > 0, got {v}")
    require(l >= 0, f"azimuthal order l must be >= 0, got {l}")
    eps = 1e-9 * v
    u = np.linspace(eps, v - eps, n_samples)
    g = _dispersion(u, l, v)
    roots = []
    for i in np.nonzero(np.sign(g[:-1]) * np.sign(g[1:]) < 0)[0]:
        roots.append(brentq(_dispersion, u[i], u[i + 1], args=(l, v), xtol=1e-14, rtol=1e-13))
    return roots


def guided_modes(v: float) -> list[LPMode]:
    """Every guided LP mode orientation at V, sorted by decreasing propagation constant."""
    return list(_guided_modes(float(v)))


@functools.lru_cache(maxsize=256)
def _guided_modes(v: float) -> tuple[LPMode, ...]:
    """:func:`guided_modes`, solved once per V (a sensor build and its BPM ask for the same fibres again)."""
    modes = []
    l = 0
    while True:
        roots = solve_lp_order(v, l)
        if not roots:
            break
        for m, u in enumerate(roots, start=1):
            w = math.sqrt(v**2 - u**2)
            for parity in ((1,) if l == 0 else (1, -1)):
                modes.append(LPMode(l, m, parity, u, w))
        l += 1
    modes.sort(key=lambda md: (md.u, md.l, -md.parity))
    return tuple(modes)


def count_lp_families(modes: list[LPMode]) -> int:
    """Number of distinct LP_lm families (orientation pairs counted once)."""
    return len({(md.l, md.m) for md in modes})


@dataclass(frozen=True)
class StepIndexFibre:
    """Straight step-index fibre: core radius (m), core and cladding indices."""

    core_radius: float
    n_core: float
    n_cladding: float

    def __post_init__(self) -> None:
        require(self.core_radius > 0, f"core_radius must be > 0 m, got {self.core_radius}")
        require(self.n_core > self.n_cladding > 0,
                f"need n_core > n_cladding > 0, got {self.n_core}, {self.n_cladding}")

    def v_number(self, wavelength: float) -> float:
        return 2 * math.pi / wavelength * self.core_radius * math.sqrt(self.n_core**2 - self.n_cladding**2)

    def modes(self, wavelength: float) -> list[LPMode]:
        """Guided LP modes at ``wavelength`` (m), decreasing beta."""
        return guided_modes(self.v_number(wavelength))

    def beta(self, mode: LPMode, wavelength: float) -> float:
        """Propagation constant (rad/m) of ``mode``."""
        k0 = 2 * math.pi / wavelength
        return math.sqrt((k0 * self.n_core) ** 2 - (mode.u / self.core_radius) ** 2)

    def field(self, mode: LPMode, x: np.ndarray, y: np.ndarray, centre=(0.0, 0.0)) -> np.ndarray:
        """Real, unnormalised mode field at points (x, y) (m), continuous at the core boundary."""
        return self.fields([mode], x, y, centre)[0]

    def fields(self, modes: list[LPMode], x: np.ndarray, y: np.ndarray, centre=(0.0, 0.0)) -> np.ndarray:
        """(n_modes, *x.shape) :meth:`field` of each of ``modes``; the two orientations of an LP_lm share
        one radial profile, computed at each distinct radius once (a grid centred on the fibre repeats
        every radius up to 8 times), and the modes of one azimuthal order and parity one angular factor."""
        dx = np.asarray(x) - centre[0]
        dy = np.asarray(y) - centre[1]
        r = np.hypot(dx, dy) / self.core_radius
        phi = np.arctan2(dy, dx)
        radii, at = np.unique(r, return_inverse=True)
        inside = radii < 1.0
        r_in, r_out = radii[inside], radii[~inside]
        radials: dict[tuple[int, float, float], np.ndarray] = {}
        angulars: dict[tuple[int, int], np.ndarray] = {}
        out = np.empty((len(modes),) + r.shape)
        for i, mode in enumerate(modes):
            key = (mode.l, mode.u, mode.w)
            if key not in radials:
                radial = np.empty_like(radii)
                radial[inside] = jv(mode.l, mode.u * r_in) / jv(mode.l, mode.u)
                radial[~inside] = kve(mode.l, mode.w * r_out) * np.exp(-mode.w * (r_out - 1.0)) / kve(mode.l, mode.w)
                radials[key] = radial[at].reshape(r.shape)
            turn = (mode.l, mode.parity)
            if turn not in angulars:
                angulars[turn] = np.cos(mode.l * phi) if mode.parity > 0 else np.sin(mode.l * phi)
            np.multiply(radials[key], angulars[turn], out=out[i])
        return out


def sampled_modes(fibre: StepIndexFibre, modes: list[LPMode], x, y, weights, centre=(0.0, 0.0)) -> np.ndarray:
    """(n_modes, *x.shape) real mode fields normalised to unit power sum(|M|^2 * weights) = 1 on the samples."""
    out = fibre.fields(modes, x, y, centre)
    norms = np.sqrt(np.sum(out**2 * weights, axis=tuple(range(1, out.ndim))))
    return out / norms.reshape((-1,) + (1,) * (out.ndim - 1))
