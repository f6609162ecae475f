"""Telescope pupils (EAC1-like, EAC3-like, circular; all 6 m) and their modal bases.

Geometry (all pupils are sampled on an hcipy pupil grid with ``pixels_per_pupil`` pixels across
the diameter D and a small empty margin so that light a ZWFS scatters just outside the
geometric pupil still lands on detector pixels):

- ``eac1``: 37 gapless hexagonal segments (a centre segment + 3 rings) on a hexagonal lattice,
  no obscuration, no spiders. D = 6 m is the diameter of the circle circumscribing the
  segment vertices. Segments are the Voronoi cells of the lattice: a pixel belongs to the
  segment whose centre is nearest.
- ``eac3``: 34 gapless keystone segments in 3 annular rings of 6, 12 and 16 segments between a
  central obscuration of 24 % of D (diameter ratio) and D; ring radii are chosen so that all
  34 keystones have the same area. No spiders.
- ``circular``: an unobscured 6 m disc (no segments).

Modal bases are rms-normalised over the pupil: each mode Z has mean(Z**2) = 1 over the
illuminated pixels, so a coefficient of c metres gives c metres rms of wavefront error.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import hcipy
import numpy as np

from wavedriver_sim.errors import InputError, require

PUPIL_DIAMETER = 6.0  # m
PUPIL_NAMES = ("eac1", "eac3", "circular")
EAC3_OBSCURATION = 0.24  # central obscuration, fraction of D (diameter ratio)
EAC3_RING_COUNTS = (6, 12, 16)
MIN_PIXELS_PER_SEGMENT = 3  # a segment's narrowest dimension must span this many pixels
MARGIN_FRACTION = 0.0625  # empty margin on each side of the pupil, fraction of D
DEFAULT_PIXELS_PER_PUPIL = 48


@dataclass(frozen=True)
class Pupil:
    """A sampled pupil. ``segment_map[i]`` is the segment index of grid pixel i, or -1 if dark."""

    name: str
    diameter: float  # m
    pixels_per_pupil: int
    grid: hcipy.Grid
    aperture: np.ndarray  # (n_grid,) 1.0 inside the pupil, 0.0 outside
    segment_map: np.ndarray  # (n_grid,) int
    n_segments: int
    obscuration: float  # diameter ratio
    min_pixels_per_pupil: int

    @property
    def inside(self) -> np.ndarray:
        """Boolean mask of illuminated grid pixels."""
        return self.aperture > 0

    @property
    def area(self) -> float:
        """Collecting area in m^2 (sum of the illuminated pixel areas)."""
        return float(np.sum(self.aperture * self.grid.weights))


@dataclass(frozen=True)
class ModalBasis:
    """Modes sampled on a pupil grid: ``modes`` is (n_modes, n_grid), zero outside the pupil."""

    kind: str
    names: tuple[str, ...]
    modes: np.ndarray

    @property
    def n_modes(self) -> int:
        return self.modes.shape[0]


def _grid(pixels_per_pupil: int, diameter: float) -> hcipy.Grid:
    margin = int(np.ceil(MARGIN_FRACTION * pixels_per_pupil))
    n = pixels_per_pupil + 2 * margin
    return hcipy.make_pupil_grid(n, n * diameter / pixels_per_pupil)


def _hex_lattice(rings: int) -> np.ndarray:
    """Axial coordinates (q, r) of a hexagonal lattice out to ``rings`` rings, ring index last."""
    out = []
    for q in range(-rings, rings + 1):
        for r in range(-rings, rings + 1):
            ring = max(abs(q), abs(r), abs(q + r))
            if ring <= rings:
                out.append((q, r, ring))
    return np.array(sorted(out, key=lambda t: (t[2], np.arctan2(t[1], t[0]))), dtype=float)


def hex_segment_pitch(rings: int = 3, diameter: float = PUPIL_DIAMETER) -> float:
    """Centre-to-centre (= flat-to-flat) segment pitch in m so the vertices fit a ``diameter`` circle."""
    lat = _hex_lattice(rings)
    centres = lat[:, 0:1] * np.array([1.0, 0.0]) + lat[:, 1:2] * np.array([0.5, np.sqrt(3) / 2])
    angles = np.deg2rad(30 + 60 * np.arange(6))
    vertices = np.stack([np.cos(angles), np.sin(angles)], axis=1) / np.sqrt(3)  # pitch = 1
    radius = np.max(np.linalg.norm(centres[:, None, :] + vertices[None], axis=2))
    return diameter / (2 * radius)


def _eac1(pixels_per_pupil: int) -> Pupil:
    grid = _grid(pixels_per_pupil, PUPIL_DIAMETER)
    pitch = hex_segment_pitch(3)
    lat = _hex_lattice(4)  # ring 4 only to bound the outer cells
    centres = pitch * (lat[:, 0:1] * np.array([1.0, 0.0]) + lat[:, 1:2] * np.array([0.5, np.sqrt(3) / 2]))
    xy = np.stack([grid.x, grid.y], axis=1)
    nearest = np.argmin(np.linalg.norm(xy[:, None, :] - centres[None], axis=2), axis=1)
    inside = lat[nearest, 2] <= 3
    seg = np.where(inside, nearest, -1)
    min_px = int(np.ceil(MIN_PIXELS_PER_SEGMENT * PUPIL_DIAMETER / pitch))
    return Pupil("eac1", PUPIL_DIAMETER, pixels_per_pupil, grid, inside.astype(float), seg, 37, 0.0, min_px)


def keystone_ring_radii(obscuration: float = EAC3_OBSCURATION, counts=EAC3_RING_COUNTS) -> np.ndarray:
    """Ring boundary radii (fraction of the outer radius) giving equal-area keystones."""
    r0sq = obscuration**2
    per_segment = (1 - r0sq) / sum(counts)
    return np.sqrt(r0sq + per_segment * np.concatenate([[0], np.cumsum(counts)]))


def _eac3(pixels_per_pupil: int) -> Pupil:
    grid = _grid(pixels_per_pupil, PUPIL_DIAMETER)
    radius = PUPIL_DIAMETER / 2
    edges = keystone_ring_radii() * radius
    r = np.hypot(grid.x, grid.y)
    theta = np.mod(np.arctan2(grid.y, grid.x), 2 * np.pi)
    seg = np.full(grid.size, -1)
    first = 0
    features = []
    for ring, count in enumerate(EAC3_RING_COUNTS):
        in_ring = (r >= edges[ring]) & (r < edges[ring + 1])
        k = np.floor(theta / (2 * np.pi / count)).astype(int) % count
        seg[in_ring] = first + k[in_ring]
        first += count
        features += [edges[ring + 1] - edges[ring], 2 * np.pi * edges[ring] / count]
    min_px = int(np.ceil(MIN_PIXELS_PER_SEGMENT * PUPIL_DIAMETER / min(features)))
    inside = seg >= 0
    return Pupil("eac3", PUPIL_DIAMETER, pixels_per_pupil, grid, inside.astype(float), seg, 34,
                 EAC3_OBSCURATION, min_px)


def _circular(pixels_per_pupil: int) -> Pupil:
    grid = _grid(pixels_per_pupil, PUPIL_DIAMETER)
    inside = np.hypot(grid.x, grid.y) <= PUPIL_DIAMETER / 2
    seg = np.where(inside, 0, -1)
    return Pupil("circular", PUPIL_DIAMETER, pixels_per_pupil, grid, inside.astype(float), seg, 1, 0.0, 4)


_MAKERS = {"eac1": _eac1, "eac3": _eac3, "circular": _circular}


def make_pupil(name: str, pixels_per_pupil: int = DEFAULT_PIXELS_PER_PUPIL) -> Pupil:
    """Build a named pupil sampled with ``pixels_per_pupil`` pixels across D = 6 m."""
    if name not in _MAKERS:
        raise InputError(f"pupil must be one of {', '.join(PUPIL_NAMES)}; got {name!r}")
    require(isinstance(pixels_per_pupil, (int, np.integer)) and 4 <= pixels_per_pupil <= 1024,
            f"pixels-per-pupil must be an integer in [4, 1024], got {pixels_per_pupil}")
    pupil = _MAKERS[name](int(pixels_per_pupil))
    require(pixels_per_pupil >= pupil.min_pixels_per_pupil,
            f"pixels-per-pupil {pixels_per_pupil} is too small for the {pupil.n_segments} segments of "
            f"{name}: need >= {pupil.min_pixels_per_pupil} ({MIN_PIXELS_PER_SEGMENT} px across the "
            f"narrowest segment)")
    return pupil


def _rms_normalise(modes: np.ndarray, inside: np.ndarray) -> np.ndarray:
    rms = np.sqrt(np.mean(modes[:, inside] ** 2, axis=1))
    return modes / rms[:, None]


def segment_basis(pupil: Pupil) -> ModalBasis:
    """Piston, tip (x) and tilt (y) of every segment, segment by segment; rms-normalised over the pupil.

    Tip/tilt are centred on each segment's pixel centroid, so they are orthogonal to its piston.
    """
    require(pupil.n_segments > 1, f"pupil {pupil.name!r} has no segments; use zernike:N or ttf modes")
    modes, names = [], []
    x, y = pupil.grid.x, pupil.grid.y
    for k in range(pupil.n_segments):
        on = pupil.segment_map == k
        xc, yc = x[on].mean(), y[on].mean()
        for label, shape in (("piston", np.ones_like(x)), ("tip", x - xc), ("tilt", y - yc)):
            modes.append(np.where(on, shape, 0.0))
            names.append(f"seg{k:02d}_{label}")
    return ModalBasis("segments", tuple(names), _rms_normalise(np.array(modes), pupil.inside))


def zernike_basis(pupil: Pupil, n_modes: int, first_noll: int = 2) -> ModalBasis:
    """Noll-ordered Zernikes ``first_noll`` .. ``first_noll + n_modes - 1`` over D (piston excluded by default).

    Re-normalised to unit rms over the actual pupil pixels (on an obscured or hexagonal pupil
    the Zernikes are then not exactly orthogonal; they are not re-orthogonalised).
    """
    max_modes = max(1, int(pupil.inside.sum()) // 8)
    require(isinstance(n_modes, (int, np.integer)) and 1 <= n_modes <= min(max_modes, 500),
            f"number of Zernike modes must be in [1, {min(max_modes, 500)}] for {pupil.pixels_per_pupil} "
            f"pixels per pupil, got {n_modes}")
    with np.errstate(divide="ignore", invalid="ignore"):
        basis = hcipy.make_zernike_basis(int(n_modes), pupil.diameter, pupil.grid, starting_mode=first_noll)
    modes = np.array(basis.transformation_matrix).T
    # hcipy divides by r^2 at a pixel exactly on axis (odd sampling); there the m != 0 Zernikes are 0
    modes = np.where(np.isfinite(modes), modes, 0.0) * pupil.aperture[None]
    names = tuple(f"Z{j}" for j in range(first_noll, first_noll + n_modes))
    return ModalBasis(f"zernike:{n_modes}", names, _rms_normalise(modes, pupil.inside))


MODE_SPECS = "segments, zernike:N (Noll 2..N+1), ttf (Noll 2-4: tip, tilt, focus)"


def make_basis(pupil: Pupil, spec: str) -> ModalBasis:
    """Modal basis from a spec: ``segments``, ``zernike:N`` or ``ttf``; checks the modes are resolved."""
    if spec == "segments":
        basis = segment_basis(pupil)
    elif spec == "ttf":
        basis = ModalBasis("ttf", ("tip", "tilt", "focus"), zernike_basis(pupil, 3).modes)
    elif spec.startswith("zernike:"):
        try:
            n = int(spec.split(":", 1)[1])
        except ValueError:
            raise InputError(f"modes 'zernike:N' needs an integer N, got {spec!r}") from None
        basis = zernike_basis(pupil, n)
    else:
        raise InputError(f"modes must be one of {MODE_SPECS}; got {spec!r}")
    rank = np.linalg.matrix_rank(basis.modes[:, pupil.inside])
    require(rank == basis.n_modes,
            f"pixels-per-pupil {pupil.pixels_per_pupil} does not resolve the {basis.n_modes} {spec} modes "
            f"on {pupil.name} (rank {rank}); increase pixels-per-pupil")
    return basis


def pupil_covariance(modes_in: np.ndarray) -> np.ndarray:
    """Pupil-averaged covariance <Z_i Z_j> - <Z_i><Z_j> of modes sampled inside the pupil (n_modes, n_inside)."""
    mean = modes_in.mean(axis=1)
    return modes_in @ modes_in.T / modes_in.shape[1] - np.outer(mean, mean)


def segment_centres(pupil: Pupil) -> np.ndarray:
    """(n_segments, 2) x, y of each segment's centre in m, in segment-index order: the hexagons' lattice points
    (eac1), the keystones' area centroids (eac3); exact, not the pixels' centroids."""
    if pupil.name == "eac1":
        lat = _hex_lattice(3)  # the first 37 cells of the lattice _eac1 indexes, in the same order
        axes = np.array([[1.0, 0.0], [0.5, np.sqrt(3) / 2]])  # the lattice's unit vectors
        return hex_segment_pitch(3) * (lat[:, :2] @ axes)
    if pupil.name == "eac3":
        edges = keystone_ring_radii() * pupil.diameter / 2
        out = []
        for ring, count in enumerate(EAC3_RING_COUNTS):
            r1, r2, half = edges[ring], edges[ring + 1], np.pi / count
            radius = 2 / 3 * (r2**3 - r1**3) / (r2**2 - r1**2) * np.sin(half) / half  # annular sector centroid
            angles = (2 * np.arange(count) + 1) * half
            out += [(radius * np.cos(a), radius * np.sin(a)) for a in angles]
        return np.array(out)
    return np.zeros((pupil.n_segments, 2))


def pupil_and_bases(name: str, pixels_per_pupil: int = DEFAULT_PIXELS_PER_PUPIL) -> dict[str, Any]:
    """A pupil and its modal bases as plain arrays, for tools below this package (declared under the entry-point
    group ``wavedriver.pupils``: the AOT export of ``wavedriver_sim.bag.export`` reads it).

    Images are (rows = y, columns = x) on the pupil grid (``pixel_m`` square pixels, the grid centred on the
    optical axis).  Keys: name, diameter_m, pixels_per_pupil, pixel_m, mask (bool), segment_modes and
    segment_mode_names (piston, tip, tilt per segment, the graph's segment-mode order), ttf_modes and
    ttf_mode_names (Zernike Noll 2-4), segment_centres_m (n_segments, 2), segment_shape ('hexagon', 'keystone'
    or None), segment_size_m (diameter of the circle through a hexagon's vertices; None for other shapes),
    obscuration_m (diameter of the central obscuration, 0 for none).  Modes: unit rms over the pupil.
    """
    pupil = make_pupil(name, pixels_per_pupil)
    shape = pupil.grid.shape

    def images(modes: np.ndarray) -> np.ndarray:
        return np.asarray(modes).reshape(-1, *shape)

    segments = (segment_basis(pupil) if pupil.n_segments > 1
                else ModalBasis("segments", (), np.zeros((0, pupil.grid.size))))
    ttf = make_basis(pupil, "ttf")
    shapes = {"eac1": "hexagon", "eac3": "keystone"}
    return {
        "name": pupil.name, "diameter_m": pupil.diameter, "pixels_per_pupil": pupil.pixels_per_pupil,
        "pixel_m": float(pupil.grid.delta[0]), "mask": pupil.inside.reshape(shape),
        "segment_modes": images(segments.modes), "segment_mode_names": segments.names,
        "ttf_modes": images(ttf.modes), "ttf_mode_names": ("Z2 tip", "Z3 tilt", "Z4 focus"),
        "segment_centres_m": segment_centres(pupil) if pupil.n_segments > 1 else np.zeros((0, 2)),
        "segment_shape": shapes.get(pupil.name),
        "segment_size_m": 2 * hex_segment_pitch(3) / np.sqrt(3) if pupil.name == "eac1" else None,
        "obscuration_m": pupil.obscuration * pupil.diameter,
    }
