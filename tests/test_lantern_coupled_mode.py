"""Coupled local-mode lantern method (lantern/coupled_mode.py): straight guides keep their modes with
exp(i beta z) phases, adiabatic tapers conserve power, agreement with a well-resolved BPM on a short taper,
convergence of a lantern between two resolutions, and the transfer-matrix selection/caching (coarse settings)."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from wavedriver_sim.errors import InputError
from wavedriver_wfs.lantern import transfer as transfer_mod
from wavedriver_wfs.lantern.bpm import BPMGrid, SplitStepBPM, TaperedFibreProfile
from wavedriver_wfs.lantern.coupled_mode import (
    EVEN,
    ODD,
    CoupledModeNumerics,
    CrossSection,
    Disk,
    Taper,
    field_vectors,
    lantern_transfer,
    local_modes,
    make_grid,
    parity_operators,
    propagate,
)
from wavedriver_wfs.lantern.geometry import LanternGeometry
from wavedriver_wfs.lantern.modes import StepIndexFibre, sampled_modes
from wavedriver_wfs.lantern.transfer import (
    BPMNumerics,
    cache_key,
    compute_transfer_matrix,
    default_numerics,
    transfer_matrix,
)

pytestmark = pytest.mark.unit

WL = 545e-9
K0 = 2 * math.pi / WL
FIBRE = StepIndexFibre(4e-6, 1.4584, 1.4530)  # V = 5.78 at 545 nm: 10 guided mode orientations
SECTION = CrossSection(FIBRE.n_cladding, (Disk(0.0, 0.0, FIBRE.core_radius, FIBRE.n_core),))
FIBRE_NUMERICS = CoupledModeNumerics(pitch=0.2e-6, core_pitch=0.2e-6, window=3.0, max_pitch=1e-6, n_modes=8,
                                     n_stations=2, substep=20e-6)


def _modes(fibre: StepIndexFibre, parity: int):
    return [m for m in fibre.modes(WL) if (m.parity > 0) == (parity == EVEN)]


def _vectors(grid, fibre: StepIndexFibre, modes, parity: int, scale: float = 1.0) -> np.ndarray:
    """Unit-norm vectors of analytic modes of ``fibre`` (physical) on the scaled grid at scale s."""
    v = field_vectors(grid, lambda x, y: fibre.fields(modes, scale * x, scale * y), parity)
    return v / np.linalg.norm(v, axis=0, keepdims=True)


def _amplitudes(res, v_in: np.ndarray, v_out: np.ndarray) -> np.ndarray:
    """(n_out, n_in) complex amplitudes <v_out, U v_in> through a propagation result of one parity."""
    return v_out.T @ (res.basis_out @ (res.U @ (res.basis_in.T @ v_in)))


def test_local_modes_match_the_lp_dispersion_equation():
    grid = make_grid(SECTION, FIBRE_NUMERICS)
    k_clad = K0 * FIBRE.n_cladding
    for parity in (EVEN, ODD):
        modes = _modes(FIBRE, parity)
        beta, _ = local_modes(parity_operators(grid, parity), K0, 1.0, len(modes), SECTION.n_max)
        exact = np.array([FIBRE.beta(m, WL) for m in modes])
        # beta - k0 n_clad (what distinguishes the modes) at a 0.2 um pitch: < 0.1 % for LP01/LP11, < 6 % for
        # LP12 (2 % above its cut-off)
        assert np.allclose((beta - k_clad) / (exact - k_clad), 1.0, atol=0.06), (parity, beta - exact)
        assert np.allclose((beta - k_clad)[:2] / (exact - k_clad)[:2], 1.0, atol=1e-3)


def test_straight_fibre_keeps_its_modes_with_exp_i_beta_z_phases():
    grid = make_grid(SECTION, FIBRE_NUMERICS)
    length = 1e-3
    res = propagate(SECTION, Taper(1.0, 1.0, length), WL, FIBRE_NUMERICS, FIBRE.n_cladding, grid)
    for parity in (EVEN, ODD):
        r = res[parity]
        # the local modes themselves: a diagonal map with phases exp(i (beta - k_ref) L)
        beta, modes = local_modes(parity_operators(grid, parity), K0, 1.0, 4, SECTION.n_max)
        local = _amplitudes(r, modes, modes)
        expected = np.exp(1j * (beta - K0 * FIBRE.n_cladding) * length)
        assert np.allclose(np.diag(local), expected, atol=1e-8)
        assert np.max(np.abs(local - np.diag(np.diag(local)))) < 1e-8
        # the analytic LP modes: they stay in their mode (discretisation mismatch < 1 %)
        v = _vectors(grid, FIBRE, _modes(FIBRE, parity)[:3], parity)
        kept = np.abs(np.diag(_amplitudes(r, v, v))) ** 2
        assert np.all(kept > 0.99), kept


def test_adiabatic_taper_conserves_power_and_keeps_the_mode():
    small = StepIndexFibre(2.5e-6, FIBRE.n_core, FIBRE.n_cladding)
    taper = Taper(1.0, small.core_radius / FIBRE.core_radius, 3e-3)  # 4 um -> 2.5 um core over 3 mm
    numerics = dataclasses.replace(FIBRE_NUMERICS, n_stations=4)
    grid = make_grid(SECTION, numerics)
    res = propagate(SECTION, taper, WL, numerics, FIBRE.n_cladding, grid)
    for parity, names in ((EVEN, ("LP01",)), (ODD, ("LP11b",))):
        r = res[parity]
        v_in = _vectors(grid, FIBRE, [m for m in FIBRE.modes(WL) if m.name in names], parity)
        v_out = _vectors(grid, small, [m for m in small.modes(WL) if m.name in names], parity, taper.s1)
        a = r.U @ (r.basis_in.T @ v_in)
        assert np.sum(np.abs(a) ** 2) == pytest.approx(np.sum((r.basis_in.T @ v_in) ** 2), abs=1e-6)  # unitary
        assert np.all(np.abs(_amplitudes(r, v_in, v_out)) ** 2 > 0.995)


def test_agrees_with_a_well_resolved_bpm_on_a_short_taper():
    """A 50 um taper from 4 um to 3 um core radius is not adiabatic: LP01 spills into LP02 (4 % of the power).
    The coupled modes give the BPM's amplitudes and relative phase (the BPM at 0.25 um / 0.5 um steps is
    converged to 0.01 rad in that phase: 0.125 um pixels move it by 0.007 rad)."""
    small = StepIndexFibre(3e-6, FIBRE.n_core, FIBRE.n_cladding)
    length = 50e-6
    grid = BPMGrid(128, 0.25e-6)
    bpm = SplitStepBPM(grid, WL, FIBRE.n_cladding, 5e-6, dtype=np.complex128)
    X, Y = grid.coords()
    prof = TaperedFibreProfile(grid, FIBRE.core_radius, small.core_radius, length, FIBRE.n_core, FIBRE.n_cladding)
    out_modes = [m for m in small.modes(WL) if m.name in ("LP01", "LP02")]
    launch = sampled_modes(FIBRE, FIBRE.modes(WL)[:1], X, Y, grid.weight)
    out = bpm.propagate(launch, prof, 0.0, length, 0.5e-6)
    ref = np.einsum("yx,jyx->j", out[0], sampled_modes(small, out_modes, X, Y, grid.weight)) * grid.weight

    numerics = dataclasses.replace(FIBRE_NUMERICS, n_modes=12, n_stations=4, substep=5e-6)
    cm_grid = make_grid(SECTION, numerics)
    taper = Taper(1.0, small.core_radius / FIBRE.core_radius, length)
    r = propagate(SECTION, taper, WL, numerics, FIBRE.n_cladding, cm_grid)[EVEN]
    v_in = _vectors(cm_grid, FIBRE, FIBRE.modes(WL)[:1], EVEN)
    v_out = _vectors(cm_grid, small, out_modes, EVEN, taper.s1)
    ours = _amplitudes(r, v_in, v_out)[:, 0]
    assert 0.02 < abs(ref[1]) ** 2 < 0.5  # a real test: LP02 carries a part of the power
    assert np.abs(ours) ** 2 == pytest.approx(np.abs(ref) ** 2, abs=0.002)
    assert np.angle(ours[1] / ours[0]) == pytest.approx(np.angle(ref[1] / ref[0]), abs=0.03)


COARSE = CoupledModeNumerics(pitch=1.5e-6, core_pitch=0.5e-6, window=2.0, n_modes=12, n_stations=3, substep=40e-6)


#: A small 4-port lantern (36 um cladding, 5.1 um MM end, 3 mm taper): the same physics on a grid that is fast.
MINI = LanternGeometry(core_spacing=9e-6, cladding_diameter=36e-6, taper_length=3e-3, taper_factor=7.0)


def test_small_lantern_converges_between_two_resolutions():
    """Port powers at two resolutions (pitch, modes, stations, Magnus step all refined) agree to 0.02; the
    lantern's symmetries hold."""
    coarse = CoupledModeNumerics(pitch=1.0e-6, core_pitch=0.35e-6, window=2.0, n_modes=16, n_stations=4,
                                 substep=20e-6)
    finer = CoupledModeNumerics(pitch=0.7e-6, core_pitch=0.25e-6, window=2.0, n_modes=20, n_stations=6,
                                substep=10e-6)
    a, b = (lantern_transfer(MINI, WL, n) for n in (coarse, finer))
    pa, pb = np.abs(a.matrix) ** 2, np.abs(b.matrix) ** 2
    assert [m.name for m in b.modes] == ["LP01", "LP11a", "LP11b"]
    assert np.max(np.abs(pa - pb)) < 0.02
    assert np.all(b.port_power_at_mm_end > 0.99)  # what reaches the MM end stays in the kept modes
    # mirror symmetry: the 120 and 240 degree ports see the same powers, the centre and 0-degree ports no odd
    # modes; C3v: the centre port (fully symmetric) does not couple to LP11
    odd = np.array([m.parity < 0 for m in b.modes])
    assert np.allclose(pb[2], pb[3], atol=1e-6) and np.sum(pb[:2, odd]) < 1e-10 and pb[0, 1] < 1e-4


def test_transfer_matrix_selects_the_method_by_numerics_and_caches(tmp_path, monkeypatch):
    g = MINI
    first = transfer_matrix(g, WL, COARSE, cache_dir=tmp_path)
    assert first.matrix.shape == (4, len(first.modes))
    monkeypatch.setattr(transfer_mod, "compute_transfer_matrix", lambda *a, **k: pytest.fail("re-computed"))
    again = transfer_matrix(g, WL, COARSE, cache_dir=tmp_path)
    assert np.array_equal(first.matrix, again.matrix)
    bpm = BPMNumerics(grid_size=160, pixel=1e-6, step=10e-6, absorber_width=8e-6)
    keys = {cache_key(g, COARSE, WL), cache_key(g, dataclasses.replace(COARSE, n_modes=17), WL), cache_key(g, bpm, WL)}
    assert len(keys) == 3 and transfer_mod.MODEL_VERSION >= 3
    assert isinstance(default_numerics(), CoupledModeNumerics) and isinstance(default_numerics("bpm"), BPMNumerics)
    with pytest.raises(InputError, match="method"):
        default_numerics("fdtd")
    with pytest.raises(InputError, match="numerics"):
        compute_transfer_matrix(LanternGeometry(), WL, numerics="fine")  # type: ignore[arg-type]


@pytest.mark.parametrize("kwargs, word", [
    ({"pitch": 0.0}, "pitch"), ({"core_pitch": 2e-6}, "core_pitch"), ({"window": 1.0}, "window"),
    ({"n_modes": 2}, "n_modes"), ({"n_stations": 0}, "n_stations"), ({"method": "bpm"}, "method"),
])
def test_bad_numerics_are_rejected(kwargs, word):
    with pytest.raises(InputError, match=word):
        CoupledModeNumerics(**kwargs)


def test_refined_numerics_double_every_resolution():
    n = CoupledModeNumerics()
    f = n.refined()
    assert f.pitch == pytest.approx(n.pitch / math.sqrt(2))
    assert f.core_pitch == pytest.approx(n.core_pitch / math.sqrt(2))
    assert f.substep == n.substep / 2 and f.n_stations > n.n_stations and f.n_modes > n.n_modes
