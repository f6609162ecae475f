"""Photonic-lantern sensor: injection, outputs, reconstructor, photon noise, factory (coarse BPM, the session's
lantern cache)."""
from __future__ import annotations

import hcipy
import numpy as np
import pytest

from conftest import LANTERN_TEST_NUMERICS
from wavedriver_sim.errors import InputError
from wavedriver_wfs.lantern import LanternGeometry, lantern_geometry, make_sensor
from wavedriver_wfs.lantern.injection import Injection, flat_pupil_field, focal_grid, focal_modes, mode_projector
from wavedriver_wfs.lantern.transfer import BPMNumerics
from wavedriver_wfs.sensors import registry
from wavedriver_wfs.sensors.base import WavefrontSensor

pytestmark = pytest.mark.unit

COARSE = BPMNumerics(**LANTERN_TEST_NUMERICS)


@pytest.fixture(scope="module")
def cache(lantern_cache):
    return lantern_cache


@pytest.fixture(scope="module")
def achromatic(cache):
    return make_sensor("pl-achromatic", numerics=COARSE, cache_dir=cache, pixels_per_pupil=32)


def test_projector_equals_hcipy_forward_overlap(achromatic):
    s = achromatic
    tm = s.transfer[0]
    inj = Injection()
    c = mode_projector(tm, s.pupil.grid, s._inside, inj)
    rng = np.random.default_rng(3)
    e_in = flat_pupil_field(s.pupil.grid, s._inside) * np.exp(1j * rng.normal(0, 0.3, s._inside.sum()))
    field = np.zeros(s.pupil.grid.size, complex)
    field[s._inside] = e_in
    fgrid = focal_grid(tm, inj)
    prop = hcipy.FraunhoferPropagator(s.pupil.grid, fgrid, focal_length=inj.focal_length)
    focal = prop.forward(hcipy.Wavefront(hcipy.Field(field, s.pupil.grid), tm.wavelength)).electric_field
    direct = focal_modes(tm, fgrid) @ (np.asarray(focal) * fgrid.weights)
    assert np.allclose(c @ e_in, direct, atol=1e-9)
    assert np.sum(abs(direct) ** 2) <= 1.0 + 1e-9  # power into guided modes <= pupil power


def test_outputs_units_and_shapes(achromatic, cache):
    s = achromatic
    ref = s.reference_image
    assert ref.shape == (4,) and s.n_pixels == 4 and s.mode_names == ["tip", "tilt", "focus"]
    assert 0.2 < s.throughput < 1.0  # fraction of pupil photons reaching the ports
    assert s.images(np.zeros((2, 3))).shape == (2, 4)
    # a short (fast to simulate) lantern is enough to check the wavelength bookkeeping
    short = LanternGeometry(taper_length=1.5e-3)
    kw = dict(geometry=short, numerics=COARSE, cache_dir=cache, pixels_per_pupil=32)
    d = make_sensor("pl-dispersed", **kw)
    img = d.reference_image
    assert img.shape == (20,) and d.wavelength == pytest.approx(545e-9)
    # each wavelength gets 1/5 of the pupil photons: the central block is the achromatic image / 5
    assert img[8:12] == pytest.approx(make_sensor("pl-achromatic", **kw).reference_image / 5, rel=1e-9)
    assert np.all(img.reshape(5, 4).sum(axis=1) < 0.2)


def test_noiseless_reconstruction_is_diagonal_and_photon_independent(achromatic):
    s = achromatic
    rec = s.reconstructor
    assert rec.linear.n_kept == 3
    amp = 10e-12
    got = rec.reconstruct(s.images(np.eye(3) * amp) * 1e7, 1e7) / amp
    assert np.allclose(got, np.eye(3), atol=2e-4)
    # normalisation by the total port flux: the result does not depend on the photon count
    coeffs = np.array([[30e-12, -20e-12, 50e-12]])
    img = s.images(coeffs)
    assert np.allclose(rec.reconstruct(img * 1e3, 1e3), rec.reconstruct(img * 1e9, 1e9), rtol=1e-10, atol=0)
    assert np.allclose(rec.reconstruct(img, 1.0), coeffs, rtol=2e-3)


def test_photon_noise_matches_analytic_propagation(achromatic):
    """Poisson noise on the flat image vs the linearised covariance of flux-normalised ports."""
    s = achromatic
    rec = s.reconstructor
    photons = 1e6
    expected = s.reference_image * photons
    rng = np.random.default_rng(7)
    est = rec.reconstruct(rng.poisson(expected, size=(20000, 4)), photons)
    p = expected / expected.sum()
    cov = (np.diag(p) - np.outer(p, p)) / expected.sum()  # multinomial-like: fluxes normalised by their sum
    c = rec.linear.command_matrix
    theory = np.sqrt(np.diag(c @ cov @ c.T))
    assert np.std(est, axis=0) == pytest.approx(theory, rel=0.04)
    assert s.photon_noise_per_frame(photons) == pytest.approx(theory, rel=1e-9)


def test_tip_tilt_focus_symmetries(achromatic):
    """Mirror y -> -y of lantern and pupil: tilt (odd in y) swaps the 120/240 degree ports, leaves the others."""
    s = achromatic
    plus, minus = s.images(np.array([[0, 50e-12, 0], [0, -50e-12, 0]]))
    d_tilt = plus - minus  # odd (linear + cubic) response
    assert abs(d_tilt[0]) < 1e-5 * abs(d_tilt[2]) and abs(d_tilt[1]) < 1e-5 * abs(d_tilt[2])  # complex64 BPM
    assert d_tilt[2] == pytest.approx(-d_tilt[3], rel=1e-4)


def test_common_factory_and_bad_input(cache):
    s = registry.make_sensor("pl-achromatic", pupil="circular", modes="ttf", pixels_per_pupil=32,
                             numerics=COARSE, cache_dir=cache)
    assert isinstance(s, WavefrontSensor)
    with pytest.raises(InputError, match="ttf"):
        make_sensor("pl-achromatic", modes="segments", numerics=COARSE, cache_dir=cache)
    with pytest.raises(InputError, match="f_number"):
        make_sensor("pl-achromatic", f_number=0.0, numerics=COARSE, cache_dir=cache)
    with pytest.raises(InputError, match="pl-achromatic"):
        make_sensor("pl-bogus")


def test_trade_pl_flags_build_its_config():
    """The CLI's defaults are the config's; BPM flags and bad values are checked before anything runs."""
    import argparse

    from wavedriver_wfs.cli.trade_pl import add_arguments, config_from_args
    from wavedriver_wfs.lantern.transfer import BPM_COARSE_NUMERICS, COARSE_NUMERICS, CoupledModeNumerics
    from wavedriver_wfs.studies.trade_pl import PlTradeConfig

    parser = argparse.ArgumentParser()
    add_arguments(parser)
    assert config_from_args(parser.parse_args(["--out", "x"])) == PlTradeConfig()
    coarse = config_from_args(parser.parse_args(["--out", "x", "--coarse", "--f-numbers", "4,5"]))
    assert coarse.numerics == COARSE_NUMERICS and coarse.f_numbers == (4.0, 5.0)
    assert isinstance(PlTradeConfig().numerics, CoupledModeNumerics)  # the converged method by default
    finer = config_from_args(parser.parse_args(["--out", "x", "--bpm-pixel-um", "0.25"]))  # a BPM flag: the BPM
    assert isinstance(finer.numerics, BPMNumerics)
    assert finer.numerics.pixel == 0.25e-6 and finer.numerics.grid_size * 0.25e-6 >= 0.999 * (
        BPMNumerics().grid_size * BPMNumerics().pixel)
    bpm = config_from_args(parser.parse_args(["--out", "x", "--lantern-method", "bpm", "--coarse"]))
    assert bpm.numerics == BPM_COARSE_NUMERICS and bpm.fine.pixel == BPM_COARSE_NUMERICS.pixel / 2
    for flags, words in ((["--coarse", "--bpm-step-um", "1"], "cannot be combined"),
                         (["--f-numbers", "5"], "f-numbers must be >= 2 values"),
                         (["--f-numbers", "5,x"], "comma-separated numbers"),
                         (["--mv-min", "3", "--mv-max", "1"], "mv-max > mv-min"),
                         (["--zwfs-pixels-per-pupil", "0"], "zwfs-pixels-per-pupil"),
                         (["--lantern-method", "coupled-mode", "--bpm-step-um", "1"], "need --lantern-method bpm")):
        with pytest.raises(InputError, match=words):
            config_from_args(parser.parse_args(["--out", "x", *flags]))


def test_incident_flux_differs_from_detected_by_the_port_throughput(cache):
    """incident = each wavelength's detected ports rescaled to its 1/n share; for one wavelength the photon
    noise then falls by sqrt(port throughput) (same normalised signal, 1/T more detected photons)."""
    short = LanternGeometry(taper_length=1.5e-3)
    kw = dict(geometry=short, numerics=COARSE, cache_dir=cache, pixels_per_pupil=32)
    det, inc = (make_sensor("pl-dispersed", flux=f, **kw) for f in ("detected", "incident"))
    throughput = det.port_throughput_per_wavelength
    assert np.all((throughput > 0) & (throughput < 1)) and inc.port_throughput == pytest.approx(det.port_throughput)
    assert det.throughput == pytest.approx(det.port_throughput) and inc.throughput == pytest.approx(1.0)
    coeffs = np.array([[0.0, 0.0, 0.0], [40e-12, -30e-12, 60e-12]])
    d_img, i_img = det.images(coeffs).reshape(2, 5, 4), inc.images(coeffs).reshape(2, 5, 4)
    assert np.allclose(i_img.sum(axis=2), 1 / 5)
    assert np.allclose(d_img[0], i_img[0] * throughput[:, None], rtol=1e-9)  # flat: block j scaled by T_j
    assert np.allclose(d_img / d_img.sum(axis=2, keepdims=True), i_img * 5, rtol=1e-9)
    a_det, a_inc = (make_sensor("pl-achromatic", flux=f, **kw) for f in ("detected", "incident"))
    ratio = a_det.photon_noise_per_frame(1e6) / a_inc.photon_noise_per_frame(1e6)
    assert ratio == pytest.approx(np.full(3, 1 / np.sqrt(a_det.port_throughput)), rel=1e-6)
    record = inc.lantern_record()
    assert record["flux"] == "incident" and record["f_number"] == pytest.approx(5.656)
    assert record["lantern"]["preset"] == "custom" and record["lantern"]["geometry"]["taper_length"] == 1.5e-3
    with pytest.raises(InputError, match="flux"):
        make_sensor("pl-achromatic", flux="paper", **kw)


def test_factory_takes_a_preset_name(cache):
    s = make_sensor("pl-achromatic", geometry="few-mode", numerics=COARSE, cache_dir=cache, pixels_per_pupil=32)
    assert s.preset == "few-mode" and s.geometry == lantern_geometry("few-mode")
    assert s.lantern_record()["lantern"]["multimode_diameter_um"] == pytest.approx(5.1)
    with pytest.raises(InputError, match="--lantern"):
        make_sensor("pl-achromatic", geometry="bogus", numerics=COARSE, cache_dir=cache)
