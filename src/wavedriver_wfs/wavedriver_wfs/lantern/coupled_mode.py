"""Coupled local-mode propagation through a self-similar taper: the lantern's converged transfer matrices.

Method (scalar, weakly guiding, one-way, as the BPM; the coupled-mode picture of cbeam, our own formulation):

* **Scaled frame.**  A linear lantern taper shrinks every transverse dimension by the same factor s(z), so in
  scaled coordinates xi = x / s(z) (SM-end metres) the index profile n(xi) is z-invariant.  With
  psi(x, z) = phi(x / s, z) / s the one-way equation d psi/dz = i sqrt(nabla_x^2 + k0^2 n^2) psi becomes

      d phi/dz = i H(s) phi + (s'/s) G phi,   H(s) = sqrt(nabla_xi^2 / s^2 + k0^2 n^2(xi)),   G = xi.grad + 1,

  where G, the generator of the (unitary) dilation, is anti-self-adjoint.  Nothing in the discretised
  structure moves with z (no pixels jumping, unlike a BPM on a fixed physical grid), and the taper enters only
  through the scalar s(z).
* **Local modes.**  On a fixed graded finite-difference grid of the half plane y > 0 (the lantern is mirror
  symmetric in y -> -y: even and odd fields never couple and are solved apart), the local eigenmodes at scale s
  solve the symmetric eigenproblem (-K + s^2 k0^2 N) phi_j = s^2 beta_j^2 phi_j (K: 5-point stiffness, N: the
  cell-averaged n^2); the ``n_modes`` of highest beta per parity are found with ARPACK (shift-invert) at
  ``n_stations`` + 1 stations spaced uniformly in ln s.
* **Coupled-mode integration without mode tracking.**  Between two stations the field is expanded in the
  orthonormalised union of both stations' local modes (a fixed basis over the interval), in which H(s) and G are
  small dense matrices: H(s)^2 = -K_W / s^2 + k0^2 N_W varies smoothly with s even through (anti)crossings of
  the local modes, and the equation is integrated with the 4th-order Magnus scheme in steps of ``substep``.
  In the local-mode basis this is exactly the coupled-mode equation da/dz = (i B - C) a with the coupling C from
  the overlaps of neighbouring stations' modes; the phases of the modes accumulate as the integral of beta(z) dz
  (exact for a straight guide).  At each station the field is projected onto the next interval's basis: what
  leaves the kept modes is lost (the truncation, measured as ``truncation_loss``).

The numerics that matter (``CoupledModeNumerics``): grid pitch in the cladding and around the cores, window
radius, modes kept, stations, Magnus step.  Lengths in metres (transverse ones in the scaled frame, i.e. at the
SM end), propagation constants in rad/m.
"""
from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass

import numpy as np
import scipy.linalg
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from wavedriver_sim.errors import require

EVEN, ODD = 1, -1
METHOD = "coupled-mode"


@dataclass(frozen=True)
class CoupledModeNumerics:
    """Numerical parameters of the coupled local-mode method (m; transverse lengths in the scaled frame).

    pitch: grid pitch over the cladding; core_pitch: pitch in bands around the small disks (the SM cores),
    core_margin: half-width of those bands beyond the core radius; window: radius of the computational disk
    over the cladding radius (Dirichlet outside; outside the cladding the pitch grows by ``growth`` metres per
    metre, up to ``max_pitch``, and from the core bands to ``pitch`` by twice that); n_modes: local modes kept
    per mirror parity; n_stations: mode-solver intervals along the taper (uniform in ln s); substep: Magnus
    step along z (m); supersample: sub-cells per cell side for the cell-averaged n^2.
    """

    pitch: float = 1.0e-6
    core_pitch: float = 0.25e-6
    core_margin: float = 3.0e-6
    window: float = 3.0
    growth: float = 0.15
    max_pitch: float = 6.0e-6
    n_modes: int = 40
    n_stations: int = 8
    substep: float = 10e-6
    supersample: int = 8
    method: str = METHOD

    def __post_init__(self) -> None:
        for name in ("pitch", "core_pitch", "core_margin", "substep", "max_pitch"):
            value = getattr(self, name)
            require(np.isfinite(value) and value > 0, f"{name} must be > 0 m, got {value}")
        require(self.core_pitch <= self.pitch <= self.max_pitch,
                f"need core_pitch <= pitch <= max_pitch, got {self.core_pitch}, {self.pitch}, {self.max_pitch}")
        require(self.window > 1.0, f"window must exceed 1 (cladding radii), got {self.window}")
        require(self.growth > 0, f"growth must be > 0, got {self.growth}")
        require(self.n_modes >= 4, f"n_modes must be >= 4, got {self.n_modes}")
        require(self.n_stations >= 1, f"n_stations must be >= 1, got {self.n_stations}")
        require(self.supersample >= 1, f"supersample must be >= 1, got {self.supersample}")
        require(self.method == METHOD, f"method must be {METHOD!r}, got {self.method!r}")

    def refined(self) -> CoupledModeNumerics:
        """Every resolution refined: pitches / sqrt 2 (twice the grid points), 1.4x the modes, 1.5x the
        stations, half the Magnus step (about 5x the cost)."""
        r = math.sqrt(0.5)
        return dataclasses.replace(self, pitch=self.pitch * r, core_pitch=self.core_pitch * r,
                                   max_pitch=self.max_pitch * r, n_modes=int(round(1.4 * self.n_modes)),
                                   n_stations=int(math.ceil(1.5 * self.n_stations)), substep=self.substep / 2)


# --- structure ------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Disk:
    """A disk of refractive index ``index``: centre (m), radius (m)."""

    x: float
    y: float
    radius: float
    index: float


@dataclass(frozen=True)
class CrossSection:
    """Scaled-frame cross-section: ``background`` index, then ``disks`` painted in order (later ones on top).

    Must be mirror symmetric in y -> -y (every disk off the x axis has its mirror image).
    """

    background: float
    disks: tuple[Disk, ...]

    def __post_init__(self) -> None:
        require(len(self.disks) >= 1, "a cross-section needs at least one disk")
        for d in self.disks:
            require(d.y == 0 or any(abs(e.x - d.x) < 1e-12 and abs(e.y + d.y) < 1e-12 and e.radius == d.radius
                                    and e.index == d.index for e in self.disks),
                    f"cross-section must be mirror symmetric in y: disk at ({d.x}, {d.y}) has no mirror image")

    @property
    def outer_radius(self) -> float:
        """Radius (m) of the smallest centred disk holding every disk."""
        return max(math.hypot(d.x, d.y) + d.radius for d in self.disks)

    @property
    def n_max(self) -> float:
        return max([self.background] + [d.index for d in self.disks])

    def small_disks(self) -> list[Disk]:
        """The disks much smaller than the structure (cores): the grid is refined around them."""
        big = max(d.radius for d in self.disks)
        return [d for d in self.disks if d.radius < 0.2 * big]

    def n2(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """n^2 at points (x, y) (m)."""
        out = np.full(np.broadcast(x, y).shape, self.background**2)
        for d in self.disks:
            out[(x - d.x) ** 2 + (y - d.y) ** 2 < d.radius**2] = d.index**2
        return out


def lantern_cross_section(geometry) -> CrossSection:
    """The lantern at its SM end (s = 1): jacket, cladding disk, the four cores (geometry.py)."""
    disks = [Disk(0.0, 0.0, geometry.cladding_diameter / 2, geometry.n_cladding)]
    disks += [Disk(float(cx), float(cy), geometry.core_diameter / 2, geometry.n_core)
              for cx, cy in geometry.core_offsets()]
    return CrossSection(geometry.n_jacket, tuple(disks))


# --- grid and operators ---------------------------------------------------------------------------------------
def _nodes(start: float, stop: float, pitch) -> np.ndarray:
    """Nodes from ``start`` towards ``stop`` (either direction) with local spacing pitch(x) (m)."""
    sign = 1.0 if stop >= start else -1.0
    out = [start]
    x = start
    while sign * (stop - x) > 0:
        h = pitch(x)
        h = pitch(x + sign * h / 2)  # midpoint pitch: a smooth grading
        x = x + sign * h
        out.append(x)
    return np.array(out)


@dataclass(frozen=True)
class ScaledGrid:
    """Graded tensor grid of the half plane y > 0 (m, scaled frame): x nodes, y nodes (first at y0 > 0),
    the nodes kept (inside the window disk), dual-cell widths and the cell-averaged n^2."""

    x: np.ndarray
    y: np.ndarray
    keep: np.ndarray      # (ny * nx,) bool, C order [iy, ix]
    wx: np.ndarray
    wy: np.ndarray
    n2: np.ndarray        # (n_kept,)

    @property
    def size(self) -> int:
        return int(self.keep.sum())

    @property
    def weights(self) -> np.ndarray:
        """(n_kept,) dual-cell areas (m^2) of the half plane."""
        return np.outer(self.wy, self.wx).ravel()[self.keep]

    def points(self) -> tuple[np.ndarray, np.ndarray]:
        """(x, y) of the kept nodes (m)."""
        X, Y = np.meshgrid(self.x, self.y, indexing="xy")
        return X.ravel()[self.keep], Y.ravel()[self.keep]


def _pitch_function(centres: list[tuple[float, float]], radius: float, numerics: CoupledModeNumerics):
    """Local pitch along one axis: core_pitch within core_margin of a core band, pitch over the cladding,
    growing (``growth`` per metre) outside it; linear ramps between."""
    n = numerics

    def pitch(x: float) -> float:
        h = n.pitch
        for c, r in centres:
            d = max(abs(x - c) - r - n.core_margin, 0.0)
            h = min(h, n.core_pitch + 2 * n.growth * d)
        outside = abs(x) - radius
        if outside > 0:
            h = max(h, min(n.max_pitch, n.pitch + outside * n.growth))
        return h

    return pitch


def make_grid(section: CrossSection, numerics: CoupledModeNumerics) -> ScaledGrid:
    """The graded half-plane grid of ``section`` and its cell-averaged n^2."""
    radius = section.outer_radius
    half = numerics.window * radius
    small = section.small_disks()
    px = _pitch_function([(d.x, d.radius) for d in small], radius, numerics)
    py = _pitch_function([(abs(d.y), d.radius) for d in small], radius, numerics)
    x = np.concatenate([_nodes(0.0, -half, px)[::-1], _nodes(0.0, half, px)[1:]])
    y0 = py(0.0) / 2
    y = _nodes(y0, half, py)
    wx = _dual_widths(x, mirror=False)
    wy = _dual_widths(y, mirror=True)
    X, Y = np.meshgrid(x, y, indexing="xy")
    keep = (np.hypot(X, Y) < half).ravel()
    # cell-averaged n^2 on ss x ss sub-points of each node's dual cell
    ss = numerics.supersample
    frac = (np.arange(ss) + 0.5) / ss
    ex = _dual_edges(x, mirror=False)
    ey = _dual_edges(y, mirror=True)
    sx = ex[:-1, None] + np.diff(ex)[:, None] * frac[None, :]  # (nx, ss)
    sy = ey[:-1, None] + np.diff(ey)[:, None] * frac[None, :]
    xs, ys = X.ravel()[keep], Y.ravel()[keep]
    ix = np.searchsorted(x, xs)
    iy = np.searchsorted(y, ys)
    n2 = np.zeros(xs.size)
    for a in range(ss):
        for b in range(ss):
            n2 += section.n2(sx[ix, a], sy[iy, b])
    return ScaledGrid(x, y, keep, wx, wy, n2 / ss**2)


def _dual_edges(nodes: np.ndarray, mirror: bool) -> np.ndarray:
    mid = (nodes[1:] + nodes[:-1]) / 2
    first = 0.0 if mirror else nodes[0] - (nodes[1] - nodes[0]) / 2
    last = nodes[-1] + (nodes[-1] - nodes[-2]) / 2
    return np.concatenate([[first], mid, [last]])


def _dual_widths(nodes: np.ndarray, mirror: bool) -> np.ndarray:
    return np.diff(_dual_edges(nodes, mirror))


def _stiffness_1d(nodes: np.ndarray, mirror_parity: int | None) -> sp.csr_matrix:
    """1D stiffness of -d2/dx2 (Dirichlet at the ends; at the first node a mirror plane at 0 if given)."""
    h = np.diff(nodes)
    n = nodes.size
    diag = np.zeros(n)
    diag[:-1] += 1 / h
    diag[1:] += 1 / h
    diag[-1] += 1 / h[-1]  # Dirichlet ghost one spacing beyond the last node
    if mirror_parity is None:
        diag[0] += 1 / h[0]
    elif mirror_parity == ODD:
        diag[0] += 1 / nodes[0]  # ghost -y0 carries -phi0: (phi0 - (-phi0)) / (2 y0)
    return sp.diags([diag, -1 / h, -1 / h], [0, 1, -1], format="csr")


def _dilation_1d(nodes: np.ndarray) -> sp.csr_matrix:
    """Antisymmetric bilinear form of f (x g' + g / 2) (central differences; the mirror ghost cancels)."""
    c = (nodes[1:] + nodes[:-1]) / 4
    return sp.diags([c, -c], [1, -1], format="csr")


@dataclass
class ParityOperators:
    """Symmetrised operators on the kept nodes for one mirror parity: K (stiffness, -Laplacian, 1/m^2),
    G (dilation xi.grad + 1, antisymmetric), n2 (diagonal); vectors are sqrt(2 w) * field on the half plane, so
    their Euclidean product is the full-plane overlap."""

    parity: int
    K: sp.csr_matrix
    G: sp.csr_matrix
    n2: np.ndarray
    sqrt_w: np.ndarray  # sqrt(2 * dual-cell area): field samples -> vectors


def parity_operators(grid: ScaledGrid, parity: int) -> ParityOperators:
    kx, ky = _stiffness_1d(grid.x, None), _stiffness_1d(grid.y, parity)
    mx, my = sp.diags(grid.wx), sp.diags(grid.wy)
    sx, sy = _dilation_1d(grid.x), _dilation_1d(grid.y)
    keep = np.nonzero(grid.keep)[0]
    w = grid.weights
    scale = sp.diags(1 / np.sqrt(w))
    K = (sp.kron(my, kx) + sp.kron(ky, mx)).tocsr()[keep][:, keep]
    S = (sp.kron(my, sx) + sp.kron(sy, mx)).tocsr()[keep][:, keep]
    return ParityOperators(parity, (scale @ K @ scale).tocsr(), (scale @ S @ scale).tocsr(), grid.n2,
                           np.sqrt(2 * w))


def local_modes(ops: ParityOperators, k0: float, s: float, n_modes: int, n_max: float,
                previous: tuple[float, np.ndarray] | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The ``n_modes`` local modes of highest beta at scale s: (beta (rad/m, descending), vectors (n, n_modes)).

    ARPACK in shift-invert mode: the eigenvalues nearest the shift sigma are found, so sigma must lie at or just
    above the top of the spectrum.  Without ``previous`` it is (s k0 n_max)^2, above every eigenvalue; with
    ``previous`` = (s', beta') of a neighbouring station, sigma is placed a quarter of the kept modes' spread above
    their top eigenvalue (scaled to s), which separates the wanted eigenvalues better (fewer iterations, same
    modes): the nearest ``n_modes`` are the top ones as long as the top moved by less than that spread.
    """
    A = (-ops.K + sp.diags((s * k0) ** 2 * ops.n2)).tocsc()
    n_modes = min(n_modes, A.shape[0] - 2)
    sigma = (s * k0 * n_max) ** 2
    if previous is not None:
        lam = (s * previous[1]) ** 2  # beta' kept: lambda = s^2 beta^2
        sigma = min(sigma, lam[0] + 0.25 * (lam[0] - lam[-1]))
    lam, vec = spla.eigsh(A, k=n_modes, sigma=sigma, which="LM")
    order = np.argsort(lam)[::-1]
    lam, vec = lam[order], vec[:, order]
    return np.sqrt(np.maximum(lam, 0.0)) / s, vec


# --- propagation ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Taper:
    """Linear self-similar taper: scale s0 at z = 0 to s1 at z = length (m)."""

    s0: float
    s1: float
    length: float

    def scale(self, z):
        return self.s0 + (self.s1 - self.s0) * np.asarray(z) / self.length

    @property
    def ds_dz(self) -> float:
        return (self.s1 - self.s0) / self.length

    def stations(self, n: int) -> np.ndarray:
        """n + 1 station positions z (m), uniform in ln s (uniform in z for a straight guide)."""
        if abs(self.s1 - self.s0) < 1e-15 * self.s0:
            return np.linspace(0.0, self.length, n + 1)
        s = self.s0 * (self.s1 / self.s0) ** (np.arange(n + 1) / n)
        z = (s - self.s0) / self.ds_dz
        z[0], z[-1] = 0.0, self.length
        return z


@dataclass
class Propagation:
    """Result for one parity: basis at z = 0 and z = L (n_points, m0 / m1 columns) and the map U (m1, m0)
    between their coordinates, with the local propagation constants at the two ends and diagnostics."""

    parity: int
    basis_in: np.ndarray
    basis_out: np.ndarray
    U: np.ndarray
    beta_in: np.ndarray
    beta_out: np.ndarray
    truncation_loss: float  # largest power fraction of a local mode (upper half of the kept ones) dropped at a station
    stations: np.ndarray
    timings: dict


def _orth(a: np.ndarray, b: np.ndarray, tol: float = 1e-9) -> np.ndarray:
    """Orthonormal basis of span(a, b) (columns)."""
    u, sv, _ = np.linalg.svd(np.hstack([a, b]), full_matrices=False)
    return u[:, sv > tol * sv[0]]


def _sqrt_hermitian(m: np.ndarray) -> np.ndarray:
    """Principal square root of the real symmetric ``m`` (evanescent directions: +i sqrt(-mu), decaying)."""
    mu, q = np.linalg.eigh((m + m.T) / 2)
    return (q * np.sqrt(mu.astype(complex))) @ q.T


def _magnus_interval(Kw, Nw, Gw, k0, k_ref, taper: Taper, za, zb, substep, paraxial: bool = False) -> np.ndarray:
    """Propagator over [za, zb] in a fixed basis: 4th-order Magnus with Gauss-Legendre points."""
    n = Kw.shape[0]
    P = np.eye(n, dtype=complex)
    steps = max(1, int(math.ceil((zb - za) / substep - 1e-9)))
    dz = (zb - za) / steps
    c = math.sqrt(3) / 6
    ident = np.eye(n)

    def generator(z):
        s = float(taper.scale(z))
        h2 = -Kw / s**2 + k0**2 * Nw
        h = (h2 - k_ref**2 * ident) / (2 * k_ref) if paraxial else _sqrt_hermitian(h2) - k_ref * ident
        return 1j * h + (taper.ds_dz / s) * Gw

    for i in range(steps):
        a = za + i * dz
        g1, g2 = generator(a + (0.5 - c) * dz), generator(a + (0.5 + c) * dz)
        omega = dz / 2 * (g1 + g2) + (math.sqrt(3) / 12) * dz**2 * (g2 @ g1 - g1 @ g2)
        P = scipy.linalg.expm(omega) @ P
    return P


def propagate(section: CrossSection, taper: Taper, wavelength: float, numerics: CoupledModeNumerics,
              n_ref: float, grid: ScaledGrid | None = None, paraxial: bool = False) -> dict[int, Propagation]:
    """Coupled local-mode propagation of both mirror parities through ``taper`` at ``wavelength`` (m).

    ``n_ref``: reference index of the phase (a common phase k0 n_ref z is removed, the same for both parities).
    ``paraxial``: the paraxial operator (H^2 - k_ref^2) / (2 k_ref) + k_ref instead of the exact one-way
    sqrt(H^2) (a model check: how much the one-way approximation moves the result).
    """
    require(wavelength > 0, f"wavelength must be > 0 m, got {wavelength}")
    grid = make_grid(section, numerics) if grid is None else grid
    k0 = 2 * math.pi / wavelength
    k_ref = k0 * n_ref
    zs = taper.stations(numerics.n_stations)
    out = {}
    for parity in (EVEN, ODD):
        t0 = time.perf_counter()
        ops = parity_operators(grid, parity)
        t_modes = 0.0
        modes: list[tuple[np.ndarray, np.ndarray]] = []
        for z in zs:
            t1 = time.perf_counter()
            previous = (float(taper.scale(zs[len(modes) - 1])), modes[-1][0]) if modes else None
            modes.append(local_modes(ops, k0, float(taper.scale(z)), numerics.n_modes, section.n_max, previous))
            t_modes += time.perf_counter() - t1
        loss = 0.0
        basis_in = basis_prev = modes[0][1]  # a single station: nothing to propagate
        U = np.eye(basis_in.shape[1], dtype=complex)
        for k in range(len(zs) - 1):
            W = _orth(modes[k][1], modes[k + 1][1])
            if k == 0:
                basis_in = W
                U = np.eye(W.shape[1], dtype=complex)
            else:
                # what of the previous station's upper half of modes the new basis cannot hold
                upper = modes[k - 1][1][:, : max(1, modes[k - 1][1].shape[1] // 2)]
                loss = max(loss, float(1 - np.min(np.sum((W.T @ upper) ** 2, axis=0))))
                U = (W.T @ basis_prev) @ U
            KW, GW = ops.K @ W, ops.G @ W
            P = _magnus_interval(W.T @ KW, W.T @ (ops.n2[:, None] * W), W.T @ GW, k0, k_ref, taper,
                                 zs[k], zs[k + 1], numerics.substep, paraxial)
            U = P @ U
            basis_prev = W
        out[parity] = Propagation(parity, basis_in, basis_prev, U, modes[0][0], modes[-1][0], loss, zs,
                                  {"modes_s": t_modes, "total_s": time.perf_counter() - t0,
                                   "grid_points": grid.size})
    return out


def field_vectors(grid: ScaledGrid, fields, parity: int) -> np.ndarray:
    """(n_kept, n_fields) vectors of the ``parity`` part of full-plane fields ``fields(x, y) -> (n_fields, ...)``
    (m^-1), evaluated at the kept nodes and their mirror images."""
    x, y = grid.points()
    up, down = np.asarray(fields(x, y)), np.asarray(fields(x, -y))
    part = (up + parity * down) / 2
    return (part * np.sqrt(2 * grid.weights)[None, :]).T


# --- the lantern ----------------------------------------------------------------------------------------------
@dataclass
class LanternTransfer:
    """Coupled-mode lantern result at one wavelength: port amplitudes per unit-power MM-end mode (4, n_modes),
    the MM-end modes, the port power reaching the MM end within the kept modes, and diagnostics."""

    matrix: np.ndarray
    modes: tuple
    port_power_at_mm_end: np.ndarray
    info: dict


def lantern_transfer(geometry, wavelength: float, numerics: CoupledModeNumerics = CoupledModeNumerics(),
                     progress=None, paraxial: bool = False) -> LanternTransfer:
    """Transfer matrix of ``geometry`` (geometry.py) at ``wavelength`` (m) by coupled local modes.

    T[k, j] = <P_k, U M_j>: M_j the analytic LP modes of the MM end (cladding radius / t in the jacket, unit
    power on the grid), U the propagation from z = 0 (s = 1/t) to z = L (s = 1), P_k the LP01 mode of core k at
    the SM end (the ports).  ``progress``: a callable taking a message, or None; ``paraxial``: see
    :func:`propagate`.
    """
    from .modes import StepIndexFibre  # noqa: PLC0415 (light import cycle guard)

    t0, c0 = time.perf_counter(), time.process_time()
    section = lantern_cross_section(geometry)
    grid = make_grid(section, numerics)
    s0 = 1.0 / geometry.taper_factor
    taper = Taper(s0, 1.0, geometry.taper_length)
    res = propagate(section, taper, wavelength, numerics, geometry.n_cladding, grid, paraxial)
    fibre = StepIndexFibre(geometry.multimode_radius, geometry.n_cladding, geometry.n_jacket)
    modes = tuple(fibre.modes(wavelength))
    core = StepIndexFibre(geometry.core_diameter / 2, geometry.n_core, geometry.n_cladding)
    lp01 = core.modes(wavelength)[0]
    centres = geometry.core_offsets()
    matrix = np.zeros((4, len(modes)), dtype=complex)
    back_power = np.zeros(4)
    ports_norm = np.zeros(4)
    parts = {}
    for parity, r in res.items():
        cols = [j for j, m in enumerate(modes) if (m.parity > 0) == (parity == EVEN)]
        mm = field_vectors(grid, lambda x, y: fibre.fields([modes[j] for j in cols], s0 * x, s0 * y), parity)
        mm /= np.linalg.norm(mm, axis=0, keepdims=True)
        ports = field_vectors(grid, lambda x, y: np.stack([core.fields([lp01], x, y, centre=c)[0] for c in centres]),
                              parity)
        parts[parity] = (cols, mm, ports)
        ports_norm += np.sum(ports**2, axis=0)
    for parity, r in res.items():
        held = np.sum((r.basis_in.T @ parts[parity][1]) ** 2, axis=0)
        require(held.size == 0 or np.min(held) > 0.9,
                f"n_modes = {numerics.n_modes} local modes per parity cannot hold the {held.size} guided MM-end modes "
                f"of parity {parity:+d} at {wavelength * 1e9:.2f} nm (one keeps {np.min(held):.2f} of its power): "
                f"raise n_modes")
    for parity, r in res.items():
        cols, mm, ports = parts[parity]
        ports = ports / np.sqrt(ports_norm)[None, :]  # unit full-plane power over both parities
        rows = (ports.T @ r.basis_out) @ r.U  # (4, basis_in): port fields propagated back, in the z = 0 basis
        matrix[:, cols] = rows @ (r.basis_in.T @ mm)
        back_power += np.sum(np.abs(rows) ** 2, axis=1)
    info = {"method": METHOD, "grid_points_per_parity": grid.size, "wall_time_s": time.perf_counter() - t0,
            "cpu_time_s": time.process_time() - c0,
            "mode_solve_s": sum(r.timings["modes_s"] for r in res.values()),
            "truncation_loss": max(r.truncation_loss for r in res.values()),
            "mm_modes_in_basis": {p: float(np.min(np.sum((r.basis_in.T @ parts[p][1]) ** 2, axis=0)))
                                  for p, r in res.items()},
            # power of each guided MM-end mode still in the kept modes at the SM end (1: nothing truncated)
            "mm_mode_power_kept_min": min(float(np.min(np.sum(np.abs(r.U @ (r.basis_in.T @ parts[p][1])) ** 2,
                                                              axis=0))) for p, r in res.items())}
    if progress is not None:
        progress(f"  lantern coupled-mode {wavelength * 1e9:.2f} nm: {info['wall_time_s']:.1f} s, CPU "
                 f"{info['cpu_time_s']:.1f} s ({info['mode_solve_s']:.1f} s mode solves, {grid.size} points per "
                 f"parity), {len(modes)} MM-end "
                 f"modes, port power guided at MM end {np.sum(abs(matrix) ** 2, axis=1).round(4)}")
    return LanternTransfer(matrix, modes, back_power, info)
