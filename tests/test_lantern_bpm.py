"""Photonic-lantern physics: geometry checks, LP-mode solver, our split-step BPM, reciprocal transfer matrix."""
from __future__ import annotations

import argparse
import dataclasses
import math

import hcipy
import numpy as np
import pytest

from wavedriver_sim.errors import InputError
from wavedriver_wfs.lantern import transfer as transfer_mod
from wavedriver_wfs.lantern.bpm import (
    BPMGrid,
    LanternProfile,
    SplitStepBPM,
    StraightFibreProfile,
    TaperedFibreProfile,
    power,
)
from wavedriver_wfs.lantern.geometry import (
    LP11_CUTOFF_V,
    PAPER_WAVELENGTHS,
    LanternGeometry,
    check_wavelength,
    single_mode_table,
)
from wavedriver_wfs.lantern.injection import Injection
from wavedriver_wfs.lantern.modes import StepIndexFibre, count_lp_families, guided_modes, sampled_modes
from wavedriver_wfs.lantern.options import add_lantern_arguments, lantern_options
from wavedriver_wfs.lantern.presets import (
    FEW_MODE_MULTIMODE_DIAMETER,
    PRESETS,
    geometry_record,
    lantern_geometry,
)
from wavedriver_wfs.lantern.transfer import (
    BPMNumerics,
    cache_key,
    compute_transfer_matrix,
    multimode_fibre,
    port_fields,
    transfer_matrix,
)

pytestmark = pytest.mark.unit

WL = 545e-9
FIBRE = StepIndexFibre(4e-6, 1.4584, 1.4530)  # V = 5.78 at 545 nm: 10 guided mode orientations


# --- geometry ------------------------------------------------------------------------------------------------
def test_paper_geometry_and_port_v_numbers():
    g = LanternGeometry()
    na = math.sqrt(1.4631**2 - 1.4584**2)
    assert g.port_na == pytest.approx(na) and na == pytest.approx(0.117, abs=5e-4)  # table NA
    rows = single_mode_table(g, PAPER_WAVELENGTHS)
    for row in rows:
        assert row["V"] == pytest.approx(2 * math.pi / (row["wavelength_nm"] * 1e-9) * 1.77e-6 * na)
    # the paper's ports are single-mode at and above the central wavelength only
    assert [r["single_mode"] for r in rows] == [False, False, True, True, True]
    assert g.multimode_radius == pytest.approx(125.4e-6 / 2 / 7.14)
    assert g.scale(0.0) == pytest.approx(1 / 7.14) and g.scale(g.taper_length) == pytest.approx(1.0)
    offsets = g.core_offsets()
    assert np.allclose(np.hypot(*offsets[1:].T), 27.4e-6) and np.allclose(offsets[0], 0)


@pytest.mark.parametrize("kwargs, word", [
    ({"taper_factor": 1.0}, "taper_factor"),
    ({"taper_factor": 0.5}, "taper_factor"),
    ({"core_diameter": 4.5e-6}, "single-mode"),
    ({"n_jacket": 1.47}, "n_jacket"),
    ({"core_spacing": 70e-6}, "cladding"),
    ({"design_wavelength": 1.55e-6}, "design_wavelength"),
])
def test_bad_geometry_is_rejected(kwargs, word):
    with pytest.raises(InputError, match=word):
        LanternGeometry(**kwargs)


def test_bad_wavelength_and_f_number():
    with pytest.raises(InputError, match="wavelength"):
        check_wavelength(1.0e-6)
    for f in (0.0, -3.0):
        with pytest.raises(InputError, match="f_number"):
            Injection(f)


# --- LP modes -------------------------------------------------------------------------------------------------
def test_lp11_cutoff_and_gloge_lp01():
    assert len(guided_modes(LP11_CUTOFF_V - 1e-3)) == 1
    assert [m.name for m in guided_modes(LP11_CUTOFF_V + 1e-2)] == ["LP01", "LP11a", "LP11b"]
    # Gloge's approximation b = (1.1428 - 0.996 / V)^2, good to ~0.2 % for 1.5 < V < 2.5
    for v in (1.6, 2.0, 2.4):
        assert guided_modes(v)[0].b == pytest.approx((1.1428 - 0.996 / v) ** 2, rel=5e-3)


@pytest.mark.parametrize("v", [3.0, 5.78, 12.69])
def test_mode_count_and_shapes_match_hcipy(v):
    grid = hcipy.make_pupil_grid(96, 4.0)  # units of the core radius
    basis = hcipy.make_lp_modes(grid, v, 1.0)
    ours = guided_modes(v)
    assert len(ours) == len(basis)
    fibre = StepIndexFibre(1.0, 1.5, 1.4)  # shapes depend only on u, w
    mine = sampled_modes(fibre, ours[:3], grid.x, grid.y, grid.weights)
    theirs = np.array(basis.transformation_matrix).T[:3]
    for a, b in zip(mine, theirs[:1]):  # LP01 is unique: overlap must be 1
        assert abs(np.sum(a * b * grid.weights)) == pytest.approx(1.0, abs=1e-6)
    # LP11 pair spans the same plane
    proj = mine[1:3] @ (theirs[1:3] * grid.weights).T
    assert abs(np.linalg.det(proj)) == pytest.approx(1.0, abs=1e-6)


def test_multimode_end_guides_many_modes():
    g = LanternGeometry()
    modes = guided_modes(g.multimode_v_number(WL))
    assert g.multimode_v_number(WL) == pytest.approx(12.69, abs=0.01)
    assert len(modes) == 42 and count_lp_families(modes) == 23  # far more than the 4 ports


# --- BPM ------------------------------------------------------------------------------------------------------
def _straight(n=128, dx=0.5e-6, absorber=8e-6, wide=True):
    grid = BPMGrid(n, dx)
    bpm = SplitStepBPM(grid, WL, FIBRE.n_cladding, absorber, wide_angle=wide, dtype=np.complex128)
    return grid, bpm, StraightFibreProfile(grid, FIBRE.core_radius, FIBRE.n_core, FIBRE.n_cladding)


def test_power_conserved_in_straight_guide():
    grid, bpm, prof = _straight(absorber=0.0)
    X, Y = grid.coords()
    rng = np.random.default_rng(1)
    launch = np.exp(-((X - 1e-6) ** 2 + Y**2) / (3e-6) ** 2) * np.exp(1j * rng.uniform(0, 0.3, X.shape))
    out = bpm.propagate(launch, prof, 0.0, 300e-6, 2e-6)
    assert power(out, grid) == pytest.approx(power(launch, grid), rel=1e-10)  # unitary without absorber
    # with the absorber a guided mode keeps its power
    grid, bpm, prof = _straight()
    lp01 = sampled_modes(FIBRE, FIBRE.modes(WL)[:1], X, Y, grid.weight)[0]
    assert power(bpm.propagate(lp01, prof, 0.0, 1e-3, 2e-6), grid) == pytest.approx(1.0, abs=1e-4)


def test_absorber_removes_light_leaving_the_window():
    grid = BPMGrid(128, 0.5e-6)
    bpm = SplitStepBPM(grid, WL, 1.4530, 8e-6, dtype=np.complex128)
    X, Y = grid.coords()
    tilt = 0.1  # rad: crosses the 32 um half window in ~300 um
    beam = np.exp(-(X**2 + Y**2) / (4e-6) ** 2) * np.exp(1j * bpm.k_ref * tilt * X)
    flat = StraightFibreProfile(grid, 1e-9, 1.4530 + 1e-9, 1.4530)
    out = bpm.propagate(beam, flat, 0.0, 1e-3, 2e-6)
    assert power(out, grid) < 1e-3 * power(beam, grid)  # nothing wraps around


@pytest.mark.parametrize("wide", [True, False])
def test_propagation_constants_match_dispersion_equation(wide):
    grid, bpm, prof = _straight(wide=wide)
    X, Y = grid.coords()
    modes = [m for m in FIBRE.modes(WL) if m.parity > 0][:4]  # LP01, LP11a, LP21a, LP02
    launch = sampled_modes(FIBRE, modes, X, Y, grid.weight)
    zs, overlaps = [], []
    bpm.propagate(launch, prof, 0.0, 0.6e-3, 2e-6,
                  monitor=lambda z, f: (zs.append(z), overlaps.append(np.sum(f * launch, axis=(1, 2)))),
                  monitor_every=5)
    phase = np.unwrap(np.angle(np.array(overlaps)), axis=0)
    k_clad = bpm.k0 * FIBRE.n_cladding
    for j, mode in enumerate(modes):
        beta_bpm = np.polyfit(zs, phase[:, j], 1)[0] + bpm.k_ref
        beta_exact = FIBRE.beta(mode, WL)
        # relative error of beta - k0 n_clad (the part that distinguishes the modes): < 2 % at 0.5 um pixels
        assert (beta_bpm - k_clad) / (beta_exact - k_clad) == pytest.approx(1.0, abs=0.02), mode.name


def test_slow_taper_is_adiabatic_abrupt_taper_is_not():
    grid = BPMGrid(96, 0.5e-6)
    X, Y = grid.coords()
    bpm = SplitStepBPM(grid, WL, FIBRE.n_cladding, 6e-6, dtype=np.complex128)
    big, small = FIBRE, StepIndexFibre(2.5e-6, FIBRE.n_core, FIBRE.n_cladding)
    pick = lambda f: [m for m in f.modes(WL) if m.name in ("LP01", "LP11a")]  # noqa: E731
    m_in = sampled_modes(big, pick(big), X, Y, grid.weight)
    m_out = sampled_modes(small, pick(small), X, Y, grid.weight)
    for length, expect_adiabatic in ((3e-3, True), (4e-6, False)):
        prof = TaperedFibreProfile(grid, big.core_radius, small.core_radius, length, FIBRE.n_core, FIBRE.n_cladding)
        out = bpm.propagate(m_in, prof, 0.0, length + 20e-6, 2e-6)
        kept = np.abs(np.sum(out * m_out, axis=(1, 2)) * grid.weight) ** 2
        if expect_adiabatic:
            assert np.all(kept > 0.995), kept
        else:  # an abrupt step butt-couples: power = |<mode_in|mode_out>|^2 < 1
            butt = np.abs(np.sum(m_in * m_out, axis=(1, 2)) * grid.weight) ** 2
            assert np.allclose(kept, butt, atol=0.02) and np.all(kept < 0.99), (kept, butt)


# --- lantern transfer matrix ----------------------------------------------------------------------------------
SHORT = LanternGeometry(taper_length=1.5e-3)
COARSE = BPMNumerics(grid_size=160, pixel=1e-6, step=10e-6, absorber_width=8e-6)


def test_reciprocity_backward_runs_equal_forward_propagation():
    grid = COARSE.grid
    X, Y = grid.coords()
    bpm = SplitStepBPM(grid, WL, SHORT.n_cladding, COARSE.absorber_width, dtype=np.complex128)
    prof = LanternProfile(SHORT, grid)
    ports = port_fields(SHORT, grid, WL)
    fibre = multimode_fibre(SHORT)
    modes = fibre.modes(WL)[:3]
    mm = sampled_modes(fibre, modes, X, Y, grid.weight)
    back = bpm.propagate(ports, prof, SHORT.taper_length, 0.0, COARSE.step)
    t_back = np.einsum("kyx,jyx->kj", back, mm) * grid.weight
    fwd = bpm.propagate(mm, prof, 0.0, SHORT.taper_length, COARSE.step)
    t_fwd = np.einsum("kyx,jyx->kj", ports, fwd) * grid.weight
    assert np.max(np.abs(t_back - t_fwd)) < 1e-10


def test_lantern_transfer_symmetry_and_guidance():
    tm = compute_transfer_matrix(LanternGeometry(), WL, COARSE)
    assert tm.matrix.shape == (4, 42)
    guided = np.sum(np.abs(tm.matrix) ** 2, axis=1)
    assert np.all(guided <= tm.port_power_at_mm_end + 1e-6) and np.all(tm.port_power_at_mm_end <= 1 + 1e-6)
    assert np.all(guided > 0.95)  # the 10 mm taper is adiabatic: ports map onto guided MM-end modes
    short = np.sum(np.abs(compute_transfer_matrix(SHORT, WL, COARSE).matrix) ** 2, axis=1)
    assert np.all(short < guided - 0.05)  # a 1.5 mm taper is not: light is lost to radiation modes
    odd = np.array([m.parity < 0 for m in tm.modes])
    # mirror symmetry y -> -y of lantern and grid: the centre port and the 0-degree port see no sin-parity modes
    assert np.sum(np.abs(tm.matrix[:2, odd]) ** 2) < 1e-8
    # the 120 and 240 degree ports are mirror images: equal powers mode by mode
    assert np.allclose(np.abs(tm.matrix[2]) ** 2, np.abs(tm.matrix[3]) ** 2, atol=2e-5)  # complex64 BPM


def test_transfer_cache_hit_and_key(tmp_path, monkeypatch):
    first = transfer_matrix(SHORT, WL, COARSE, cache_dir=tmp_path)
    files = list((tmp_path / "lantern").glob("transfer-*.npz"))
    assert len(files) == 1

    def boom(*a, **k):
        raise AssertionError("BPM re-run despite a warm cache")

    monkeypatch.setattr(transfer_mod, "compute_transfer_matrix", boom)
    again = transfer_matrix(SHORT, WL, COARSE, cache_dir=tmp_path)
    assert np.array_equal(first.matrix, again.matrix) and again.mode_names == first.mode_names
    keys = {cache_key(SHORT, COARSE, WL), cache_key(SHORT, COARSE, 546e-9),
            cache_key(LanternGeometry(taper_length=1.6e-3), COARSE, WL),
            cache_key(SHORT, BPMNumerics(grid_size=160, pixel=1e-6, step=5e-6, absorber_width=8e-6), WL)}
    assert len(keys) == 4


# --- presets -------------------------------------------------------------------------------------------------
def _mode_counts(geometry: LanternGeometry) -> list[int]:
    return [len(guided_modes(geometry.multimode_v_number(wl))) for wl in PAPER_WAVELENGTHS]


def test_presets_guide_the_stated_mode_counts():
    literal, few = lantern_geometry("paper-literal"), lantern_geometry("few-mode")
    assert literal == LanternGeometry()  # the table read literally
    assert 2 * literal.multimode_radius == pytest.approx(125.4e-6 / 7.14)
    counts = _mode_counts(literal)
    assert all(36 <= n <= 51 for n in counts) and counts == sorted(counts, reverse=True)  # fewer modes to the red
    # few-mode: 5.1 um MM end, the taper factor derived from it; SM end, indices and length unchanged
    assert 2 * few.multimode_radius == pytest.approx(FEW_MODE_MULTIMODE_DIAMETER)
    assert few.taper_factor == pytest.approx(few.cladding_diameter / FEW_MODE_MULTIMODE_DIAMETER)
    assert dataclasses.replace(few, taper_factor=literal.taper_factor) == literal
    assert 3.6 < few.multimode_v_number(WL) < 3.8
    counts = _mode_counts(few)
    # between the LP11 (2.405) and LP21/LP02 (3.832) cutoffs at the centre: LP01 + LP11a/b; more to the blue
    assert counts[2] == 3 and min(counts) >= 3 and max(counts) <= 6 and 3.5 <= np.mean(counts) <= 4.5
    assert geometry_record("few-mode", few)["overridden"] is False


def test_geometry_overrides_apply():
    g = lantern_geometry("few-mode", multimode_diameter=6e-6)
    assert 2 * g.multimode_radius == pytest.approx(6e-6)
    assert lantern_geometry("paper-literal", taper_factor=10.0).taper_factor == 10.0
    na = lantern_geometry("paper-literal", multimode_na=0.1)
    assert na.multimode_na == pytest.approx(0.1) and na.n_cladding == LanternGeometry().n_cladding
    assert lantern_geometry("few-mode", n_cladding=1.459, taper_length=5e-3).taper_length == 5e-3
    assert geometry_record("few-mode", g)["overridden"] is True


@pytest.mark.parametrize("preset, overrides, flag", [
    ("bogus", {}, "--lantern"),
    ("few-mode", {"multimode_diameter": -5e-6}, "--mm-diameter-um"),
    ("few-mode", {"multimode_diameter": 200e-6}, "--mm-diameter-um"),
    ("few-mode", {"multimode_diameter": 5e-6, "taper_factor": 20.0}, "--taper-factor"),
    ("paper-literal", {"taper_factor": 0.5}, "--taper-factor"),
    ("paper-literal", {"n_core": 1.45}, "--n-core"),
    ("paper-literal", {"multimode_na": 2.0}, "--mm-na"),
    ("paper-literal", {"n_jacket": float("nan")}, "--n-jacket"),
    ("paper-literal", {"bogus": 1.0}, "bogus"),
])
def test_bad_preset_or_override_names_the_flag(preset, overrides, flag):
    with pytest.raises(InputError, match=flag):
        lantern_geometry(preset, **overrides)


def test_lantern_flags_parse_and_check():
    parser = argparse.ArgumentParser()
    add_lantern_arguments(parser)
    options = lantern_options(parser.parse_args(["--lantern", "few-mode", "--mm-diameter-um", "6", "--f-number",
                                                 "7", "--flux", "incident"]))
    assert options.preset == "few-mode" and options.overrides == {"multimode_diameter": pytest.approx(6e-6)}
    kwargs = options.sensor_kwargs()
    assert kwargs["geometry"] == lantern_geometry("few-mode", multimode_diameter=6e-6)
    assert (kwargs["f_number"], kwargs["flux"], kwargs["preset"]) == (7.0, "incident", "few-mode")
    assert options.record()["lantern"]["preset"] == "few-mode" and options.record()["flux"] == "incident"
    with pytest.raises(InputError, match="--f-number"):
        lantern_options(parser.parse_args(["--f-number", "0"]))
    with pytest.raises(InputError, match="--n-core"):
        lantern_options(parser.parse_args(["--n-core", "1.40"]))
    many = argparse.ArgumentParser()
    add_lantern_arguments(many, multiple=True)
    assert lantern_options(many.parse_args([])).presets == PRESETS
    assert lantern_options(many.parse_args(["--lantern", "few-mode"])).presets == ("few-mode",)
    assert lantern_options(many.parse_args(["--lantern", "few-mode,paper-literal"])).presets == (
        "few-mode", "paper-literal")
    with pytest.raises(InputError, match="--lantern"):
        lantern_options(many.parse_args(["--lantern", "few-mode,bogus"]))
    with pytest.raises(InputError, match="--lantern takes one preset"):
        lantern_options(many.parse_args([])).preset


def test_cache_keys_differ_between_presets():
    keys = {cache_key(lantern_geometry(p), BPMNumerics(), WL) for p in PRESETS}
    assert len(keys) == len(PRESETS)
    assert transfer_mod.MODEL_VERSION >= 2
