"""Lantern transfer matrix: multimode-end guided LP modes -> single-mode port amplitudes, per wavelength.

T[k, j] is the complex amplitude in port k (the LP01 mode of core k at the SM end) when MM-end mode j (unit power)
is launched at z = 0; M_j are the real analytic LP modes of the MM end (cladding radius / t in the jacket; the
vestigial cores are ignored in the mode shapes).  Two methods, chosen by the type of ``numerics``:

* ``coupled-mode`` (:class:`CoupledModeNumerics`, the default): coupled local-mode propagation along the
  self-similar taper (coupled_mode.py), converged to < 1 % in the port powers at a fraction of a BPM's cost.
* ``bpm`` (:class:`BPMNumerics`): one BPM run per port, exploiting the exact reciprocity of the split-step scheme
  (bpm.py): T[k, j] = sum_x (U_rev P_k)(x) M_j(x) dA, where U_rev propagates the real port mode P_k backwards from
  z = L to z = 0.  All four ports run as one batch.  At its default grid (0.5 um pixels, 2 um steps) the relative
  phase the lantern's modes gather over the 10 mm taper is not converged (issue 31).

Results are cached on disk (``.npz``) under ``cache_dir`` keyed by a SHA-256 of every geometry and numerical
parameter, the wavelength and a model version, so studies never re-run the BPM needlessly.  Default cache dir:
$WAVEDRIVER_CACHE, else ~/.cache/wavedriver.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from wavedriver_sim.errors import require
from wavedriver_wfs.cache_dir import default_cache_dir, save_npz_atomic

from .bpm import BPMGrid, LanternProfile, SplitStepBPM, power
from .coupled_mode import CoupledModeNumerics, lantern_transfer
from .geometry import LanternGeometry, check_wavelength
from .modes import LPMode, StepIndexFibre, sampled_modes

#: Bump when the physics or numerics of the transfer computation change (invalidates caches).
#: 3: the coupled-mode method (and the method name in every key).
MODEL_VERSION = 3


@dataclass(frozen=True)
class BPMNumerics:
    """Numerical parameters of the lantern BPM (m).  Defaults: window 144 um, 0.5 um pixels, 2 um steps.

    The window must hold the SM-end cladding (radius 62.7 um) plus the absorber.
    """

    grid_size: int = 288
    pixel: float = 0.5e-6
    step: float = 2e-6
    absorber_width: float = 5e-6
    absorber_strength: float = 1e5
    wide_angle: bool = True

    def __post_init__(self) -> None:
        require(self.grid_size >= 32, f"grid_size must be >= 32, got {self.grid_size}")
        require(self.pixel > 0, f"pixel must be > 0 m, got {self.pixel}")
        require(self.step > 0, f"step must be > 0 m, got {self.step}")
        require(self.absorber_width > 0, f"absorber_width must be > 0 m, got {self.absorber_width}")

    @property
    def method(self) -> str:
        return "bpm"

    @property
    def grid(self) -> BPMGrid:
        return BPMGrid(self.grid_size, self.pixel)

    def check_window(self, geometry: LanternGeometry) -> None:
        inner = self.grid.half_width - self.absorber_width
        require(
            inner > geometry.cladding_diameter / 2 + 2 * self.pixel,
            f"BPM window too small: grid_size * pixel / 2 - absorber_width = {inner * 1e6:.1f} um must exceed the "
            f"SM-end cladding radius {geometry.cladding_diameter / 2 * 1e6:.1f} um",
        )


#: Either method's numerics: the type selects the method.
LanternNumerics = BPMNumerics | CoupledModeNumerics
METHODS = ("coupled-mode", "bpm")
#: The converged default (coupled_mode.py).
DEFAULT_NUMERICS = CoupledModeNumerics()
#: Coarse BPM numerics for tests and quick looks (1 um pixels, 10 um steps: ~2 s per wavelength).
BPM_COARSE_NUMERICS = BPMNumerics(grid_size=160, pixel=1e-6, step=10e-6, absorber_width=8e-6)
#: Coarse coupled-mode numerics for quick looks (2 um / 0.5 um pitch, 30 modes per parity, 4 stations: ~10 s per
#: wavelength, |dT|/|T| ~ 1.5 % from the default at 545 nm).
CM_COARSE_NUMERICS = CoupledModeNumerics(pitch=2e-6, core_pitch=0.5e-6, max_pitch=8e-6, n_modes=30, n_stations=4,
                                         substep=20e-6)
#: ``--coarse``: the default method's coarse numerics.
COARSE_NUMERICS = CM_COARSE_NUMERICS


def default_numerics(method: str = "coupled-mode", coarse: bool = False) -> LanternNumerics:
    """The default (or coarse) numerics of ``method`` (``coupled-mode`` or ``bpm``)."""
    require(method in METHODS, f"lantern method must be one of {', '.join(METHODS)}; got {method!r}")
    if method == "bpm":
        return BPM_COARSE_NUMERICS if coarse else BPMNumerics()
    return CM_COARSE_NUMERICS if coarse else DEFAULT_NUMERICS


@dataclass(frozen=True)
class TransferMatrix:
    """Port amplitudes per unit-power MM-end mode at one wavelength (m): matrix (4, n_modes)."""

    wavelength: float
    matrix: np.ndarray
    modes: tuple[LPMode, ...]
    multimode_fibre: StepIndexFibre
    port_power_at_mm_end: np.ndarray  # (4,) power of each backward port field reaching z = 0 (BPM losses)

    @property
    def mode_names(self) -> list[str]:
        return [m.name for m in self.modes]


def cache_key(geometry: LanternGeometry, numerics: LanternNumerics, wavelength: float) -> str:
    payload = {
        "model_version": MODEL_VERSION,
        "method": numerics.method,
        "geometry": geometry.as_dict(),
        "numerics": dataclasses.asdict(numerics),
        "wavelength": float(wavelength),
    }
    return hashlib.sha256(json.dumps(payload, sort_keys=True).encode()).hexdigest()[:24]


def multimode_fibre(geometry: LanternGeometry) -> StepIndexFibre:
    """The MM end as a step-index fibre: cladding (radius / t) in the jacket."""
    return StepIndexFibre(geometry.multimode_radius, geometry.n_cladding, geometry.n_jacket)


def port_fields(geometry: LanternGeometry, grid: BPMGrid, wavelength: float) -> np.ndarray:
    """(4, n, n) unit-power LP01 fields of the four SM-end cores (the ports) on the BPM grid."""
    core = StepIndexFibre(geometry.core_diameter / 2, geometry.n_core, geometry.n_cladding)
    lp01 = core.modes(wavelength)[0]
    X, Y = grid.coords()
    return np.stack([sampled_modes(core, [lp01], X, Y, grid.weight, centre=c)[0] for c in geometry.core_offsets()])


def compute_transfer_matrix(
    geometry: LanternGeometry, wavelength: float, numerics: LanternNumerics = DEFAULT_NUMERICS, progress: bool = False
) -> TransferMatrix:
    """The transfer matrix at ``wavelength`` (m) by the method of ``numerics`` (coupled-mode or BPM)."""
    check_wavelength(wavelength)
    if isinstance(numerics, CoupledModeNumerics):
        res = lantern_transfer(geometry, wavelength, numerics,
                               progress=(lambda msg: print(msg, file=sys.stderr)) if progress else None)
        return TransferMatrix(wavelength, res.matrix, res.modes, multimode_fibre(geometry),
                              res.port_power_at_mm_end)
    require(isinstance(numerics, BPMNumerics), f"numerics must be BPMNumerics or CoupledModeNumerics, got {numerics!r}")
    return compute_bpm_transfer_matrix(geometry, wavelength, numerics, progress)


def compute_bpm_transfer_matrix(
    geometry: LanternGeometry, wavelength: float, numerics: BPMNumerics = BPMNumerics(), progress: bool = False
) -> TransferMatrix:
    """Run the reciprocal BPM (4 ports as one batch) and project onto the MM-end guided modes."""
    check_wavelength(wavelength)
    numerics.check_window(geometry)
    grid = numerics.grid
    t0 = time.perf_counter()
    bpm = SplitStepBPM(
        grid, wavelength, geometry.n_cladding, numerics.absorber_width, numerics.absorber_strength, numerics.wide_angle
    )
    profile = LanternProfile(geometry, grid)
    back = bpm.propagate(port_fields(geometry, grid, wavelength), profile, geometry.taper_length, 0.0, numerics.step)
    fibre = multimode_fibre(geometry)
    modes = tuple(fibre.modes(wavelength))
    X, Y = grid.coords()
    mm = sampled_modes(fibre, list(modes), X, Y, grid.weight)
    matrix = np.einsum("kyx,jyx->kj", back.astype(complex), mm) * grid.weight
    if progress:
        print(
            f"  lantern BPM {wavelength * 1e9:.2f} nm: {time.perf_counter() - t0:.1f} s, "
            f"{len(modes)} MM-end modes, port power guided at MM end {np.sum(abs(matrix) ** 2, axis=1).round(4)}",
            file=sys.stderr,
        )
    return TransferMatrix(wavelength, matrix, modes, fibre, power(back, grid))


def _save(path: Path, tm: TransferMatrix, key_payload: dict) -> None:
    table = np.array([[m.l, m.m, m.parity, m.u, m.w] for m in tm.modes], dtype=float)
    save_npz_atomic(path, matrix=tm.matrix, modes=table, port_power=tm.port_power_at_mm_end,
                    meta=json.dumps(key_payload, sort_keys=True))


def _load(path: Path, geometry: LanternGeometry, wavelength: float) -> TransferMatrix:
    with np.load(path) as data:
        modes = tuple(LPMode(int(l), int(m), int(p), float(u), float(w)) for l, m, p, u, w in data["modes"])
        return TransferMatrix(wavelength, data["matrix"], modes, multimode_fibre(geometry), data["port_power"])


def transfer_matrix(
    geometry: LanternGeometry,
    wavelength: float,
    numerics: LanternNumerics = DEFAULT_NUMERICS,
    cache_dir: str | Path | None = None,
    progress: bool = False,
) -> TransferMatrix:
    """Cached transfer matrix: load from ``cache_dir`` if present, else compute and store it."""
    cache = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    key = cache_key(geometry, numerics, wavelength)
    path = cache / "lantern" / f"transfer-{key}.npz"
    if path.exists():
        return _load(path, geometry, wavelength)
    wall, cpu = time.perf_counter(), time.process_time()
    tm = compute_transfer_matrix(geometry, wavelength, numerics, progress=progress)
    _save(path, tm, {"geometry": geometry.as_dict(), "numerics": dataclasses.asdict(numerics),
                     "method": numerics.method, "wavelength": wavelength, "model_version": MODEL_VERSION,
                     "wall_time_s": time.perf_counter() - wall, "cpu_time_s": time.process_time() - cpu})
    return tm


def cached_meta(geometry: LanternGeometry, wavelength: float, numerics: LanternNumerics,
                cache_dir: str | Path | None = None) -> dict | None:
    """The metadata stored with a cached transfer matrix (numerics, method, compute wall/CPU time in s), or None."""
    cache = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    path = cache / "lantern" / f"transfer-{cache_key(geometry, numerics, wavelength)}.npz"
    if not path.exists():
        return None
    with np.load(path) as data:
        return json.loads(str(data["meta"]))
