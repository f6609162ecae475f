"""ZWFS / PCWFS / MZWFS optics, the sensor interface, linearity and the ideal photon floor."""
import numpy as np
import pytest

from wavedriver_sim.errors import InputError
from wavedriver_sim.physics.conventions import BAND_MIN_HZ
from wavedriver_wfs.sensors.base import WavefrontSensor
from wavedriver_wfs.sensors.ideal_limit import crb_mode_variance_rad2, ideal_limit
from wavedriver_wfs.sensors.mzwfs import MachZehnderWFS
from wavedriver_wfs.sensors.pcwfs import PupilChoppingWFS, chop_phase
from wavedriver_wfs.sensors.pupils import make_basis, make_pupil
from wavedriver_wfs.sensors.registry import make_sensor
from wavedriver_wfs.sensors.zwfs import ZernikeWFS
from wavedriver_wfs.studies.noise import linear_theory_sigma

pytestmark = pytest.mark.unit


@pytest.fixture(scope="module")
def eac1_sensors():
    return {name: make_sensor(name, "eac1", "segments", pixels_per_pupil=24) for name in ("zwfs", "pcwfs", "mzwfs")}


def test_interface(eac1_sensors):
    for name, s in eac1_sensors.items():
        assert isinstance(s, WavefrontSensor)
        assert s.name == name and s.n_modes == 111 and len(s.mode_names) == 111 and s.wavelength == 500e-9
        img = s.images(np.zeros((2, s.n_modes)))
        assert img.shape == (2, s.reference_image.size)
        np.testing.assert_allclose(img[0], s.reference_image)
        assert 0.9 < img[0].sum() <= 1.0 + 1e-9  # throughput: fraction of pupil photons detected


def test_zwfs_reference_matches_independent_fft():
    """Flat-pupil ZWFS image against a zero-padded numpy FFT with a 2 lambda/D pi/2 dot."""
    p = make_pupil("circular", 32)
    s = ZernikeWFS(p, make_basis(p, "ttf"), static_opd=np.zeros(p.grid.size))
    ny, nx = p.grid.shape
    pad = 16  # FFT samples per lambda/D: (pad * nx) / 32 px per pupil
    n = pad * 32
    e = np.zeros((n, n), complex)
    e[:ny, :nx] = p.aperture.reshape(ny, nx) / np.sqrt(p.area)
    k = np.hypot(*np.meshgrid(np.fft.fftfreq(n), np.fft.fftfreq(n))) * 32  # lambda/D units
    b = np.fft.ifft2(np.fft.fft2(e) * (k <= 1.0))[:ny, :nx]
    expected = np.abs(e[:ny, :nx] - (1 - 1j) * b) ** 2 * np.broadcast_to(p.grid.weights, (p.grid.size,))[0]
    got = s.reference_image.reshape(ny, nx)
    assert np.abs(got - expected).sum() / expected.sum() < 0.03


def test_zwfs_small_dot_analytic():
    """Dot of d << 1 lambda/D: b = eta E with eta = (pi/4) pi (d/2)^2, so I = |1 - (1 - i) eta|^2 I_in."""
    p = make_pupil("circular", 24)
    d = 0.1
    s = ZernikeWFS(p, make_basis(p, "ttf"), dot_diameter=d, static_opd=np.zeros(p.grid.size))
    eta = np.pi / 4 * np.pi * (d / 2) ** 2
    flat = np.broadcast_to(p.grid.weights, (p.grid.size,))[0] / p.area
    inside = p.inside
    np.testing.assert_allclose(s.reference_image[inside], flat * abs(1 - (1 - 1j) * eta) ** 2, rtol=2e-3)
    assert np.all(s.reference_image[~inside] < 1e-3 * flat)


def test_mzwfs_is_fringed_psf_blind_to_even_modes():
    """Identical arms: linear response only to inversion-odd phase (tip), none to focus (documented)."""
    p = make_pupil("circular", 24)
    s = MachZehnderWFS(p, make_basis(p, "ttf"), static_opd=np.zeros(p.grid.size))
    im = np.linalg.norm(s.reconstructor.linear.interaction_matrix, axis=0)
    assert im[2] < 1e-6 * im[0]
    assert s.separation_actual == pytest.approx(1.1, abs=0.5 / 24)
    pc = PupilChoppingWFS(p, make_basis(p, "ttf"), static_opd=np.zeros(p.grid.size))
    im_pc = np.linalg.norm(pc.reconstructor.linear.interaction_matrix, axis=0)
    assert im_pc[2] > 0.05 * im_pc[0]  # the asymmetric chop makes focus visible


def _direct_focal_intensity(field_2d, x, y, focal_grid, wavelength):
    """|Fraunhofer field|^2 x focal weights by a plain 2-D DFT sum over every pupil-grid pixel (reference)."""
    xx, yy = np.meshgrid(x, y)
    phase = np.outer(focal_grid.x, xx.ravel()) + np.outer(focal_grid.y, yy.ravel())
    dft = np.exp(-2j * np.pi / wavelength * phase)
    pixel = (x[1] - x[0]) * (y[1] - y[0])
    focal = dft @ field_2d.ravel() * pixel / wavelength
    return np.abs(focal) ** 2 * focal_grid.weights


@pytest.mark.parametrize("ridgeline", ["straight", "hexagonal"])
def test_pcwfs_frame_matches_direct_dft(ridgeline):
    """One PCWFS frame (both chop states) against a direct 2-D DFT of the chopped full-grid pupil field."""
    p = make_pupil("eac1", 24)
    s = PupilChoppingWFS(p, make_basis(p, "segments"), ridgeline=ridgeline)
    c = np.random.default_rng(3).normal(0, 100e-12, (1, s.n_modes))
    field = np.asarray(s.pupil_field(c))[0]
    chop = chop_phase(p, 12.0, 0.3, ridgeline)
    x, y = p.grid.separated_coords
    ref = np.concatenate([0.5 * _direct_focal_intensity((field * np.exp(sign * 1j * chop)).reshape(p.grid.shape),
                                                        x, y, s._focal_grid, s.wavelength) for sign in (1, -1)])
    np.testing.assert_allclose(s.images(c)[0], ref, rtol=0, atol=1e-12 * ref.max())


def test_mzwfs_frame_matches_direct_dft():
    """One MZWFS frame against a direct 2-D DFT of the explicitly built two-pupil plane."""
    p = make_pupil("circular", 16)
    s = MachZehnderWFS(p, make_basis(p, "zernike:10"))
    c = np.random.default_rng(4).normal(0, 100e-12, (1, s.n_modes))
    e = np.asarray(s.pupil_field(c))[0].reshape(p.grid.shape) / np.sqrt(2)
    ny, nx = p.grid.shape
    two = np.zeros((ny, nx + s._shift), complex)
    two[:, :nx] += e
    two[:, s._shift:] += e
    pitch = p.grid.delta[0]
    x = (np.arange(nx + s._shift) - (nx + s._shift - 1) / 2) * pitch
    y = (np.arange(ny) - (ny - 1) / 2) * pitch
    ref = _direct_focal_intensity(two, x, y, s._focal_grid, s.wavelength)
    np.testing.assert_allclose(s.images(c)[0], ref, rtol=0, atol=1e-12 * ref.max())


def test_chop_phase_shapes():
    p = make_pupil("eac1", 48)
    for ridge in ("straight", "hexagonal"):
        ph = chop_phase(p, 12.0, 0.3, ridge)
        assert ph[p.inside].max() == pytest.approx(12.0) and ph.min() == 0.0
        chopped = p.inside & (ph > 0)
        x = p.grid.x[chopped]
        assert x.min() >= p.grid.x[p.inside].max() - 0.3 * 6.0 - 1e-9
    with pytest.raises(InputError, match="straight, hexagonal"):
        chop_phase(p, 12.0, 0.3, "curved")


@pytest.mark.parametrize("name,tol100", [("zwfs", 0.08), ("pcwfs", 0.25)])
def test_linearity_over_input_range(eac1_sensors, name, tol100):
    """Reconstruction error of the VMM at the 100 pm rms per mode input; quadratic-order scaling."""
    s = eac1_sensors[name]
    rec = s.reconstructor
    resolution = rec.linear.command_matrix @ rec.linear.interaction_matrix
    rng = np.random.default_rng(3)
    rel = []
    for amp in (100e-12, 10e-12):
        c = rng.normal(0, amp, (4, s.n_modes))
        est = rec.reconstruct(s.images(c) * 1e9, 1e9)
        truth = c @ resolution.T
        rel.append(np.sqrt(np.mean((est - truth) ** 2)) / amp)
    assert rel[0] < tol100
    assert rel[1] < 0.2 * rel[0]  # error shrinks with amplitude: non-linearity, not a calibration error


def test_crb_floor_values_and_sensors_above_it(eac1_sensors):
    np.testing.assert_allclose(crb_mode_variance_rad2(np.eye(3), 1e6), 1 / 4e6)
    s = eac1_sensors["zwfs"]
    var = crb_mode_variance_rad2(s.mode_covariance, 1e6)
    # 37 segment pistons contain the global piston, which no sensor sees: the pseudo-inverse drops it
    assert np.all(np.isfinite(var)) and np.all(var > 0)
    lim = ideal_limit(np.eye(4), 1e8, 500e-9, 0.1)
    band = 2 * 0.1 * (5 - BAND_MIN_HZ)
    assert lim.per_mode == pytest.approx(500e-9 / (2 * np.pi) / np.sqrt(4e8) * np.sqrt(band))
    assert lim.total == pytest.approx(2 * lim.per_mode)
    assert lim.guyon_beta1_per_mode == pytest.approx(2 * lim.per_mode)
    for sensor in eac1_sensors.values():
        floor = ideal_limit(sensor.mode_covariance, 1e8, sensor.wavelength, 0.1).per_mode
        got = linear_theory_sigma(sensor.reconstructor, sensor.reference_image, 1e8, band)
        assert got > floor
    zwfs = linear_theory_sigma(s.reconstructor, s.reference_image, 1e8, band)
    assert zwfs < 2.0 * ideal_limit(s.mode_covariance, 1e8, 500e-9, 0.1).per_mode  # ZWFS near the floor


def test_factory_errors():
    with pytest.raises(InputError, match="zwfs, pcwfs, mzwfs, pl-achromatic, pl-dispersed"):
        make_sensor("shack-hartmann")
    with pytest.raises(InputError, match="svd-cutoff"):
        make_sensor("zwfs", "circular", "ttf", pixels_per_pupil=16, svd_cutoff=1.5)
    with pytest.raises(InputError, match="dot-diameter"):
        make_sensor("zwfs", "circular", "ttf", pixels_per_pupil=16, dot_diameter=0.0)
    with pytest.raises(InputError, match="chop-amplitude"):
        make_sensor("pcwfs", "circular", "ttf", pixels_per_pupil=16, chop_amplitude=-1.0)


def test_trade_lgs_flags_build_its_config():
    """The CLI's defaults are the config's, and bad values are refused before anything runs."""
    import argparse

    from wavedriver_wfs.cli.trade_lgs import add_arguments, config_from_args
    from wavedriver_wfs.studies.trade_lgs import LgsTradeConfig

    parser = argparse.ArgumentParser()
    add_arguments(parser)
    assert config_from_args(parser.parse_args(["--out", "x"])) == LgsTradeConfig()
    config = config_from_args(parser.parse_args(["--out", "x", "--chop-amplitudes", "3, 5", "--mv-min", "0",
                                                 "--mv-max", "2", "--mv-step", "0.5"]))
    assert config.chop_amplitudes == (3.0, 5.0) and config.mvs.tolist() == [0.0, 0.5, 1.0, 1.5, 2.0]
    for flags, words in ((["--chop-amplitudes", "3,x"], "comma-separated numbers"),
                         (["--chop-amplitudes", ","], "at least one value"),
                         (["--seeds", "0"], r"seeds must be in \[1, 1000\]"),
                         (["--mv-step", "0"], "mv-step > 0")):
        with pytest.raises(InputError, match=words):
            config_from_args(parser.parse_args(["--out", "x", *flags]))


def test_trade_lgs_under_paper_1d_reports_both_curves_and_the_floor(tmp_path):
    """A tiny trade under paper-1d: physics and paper-calibration curves from the same images, crossings
    shifted by the photometries' photon ratio (sigma ~ N^-1/2), conventions named, CRB floor drawn."""
    import json

    from wavedriver_sim.physics import paper_photometry
    from wavedriver_sim.physics.photometry import photons_per_frame
    from wavedriver_wfs.studies.trade_lgs import LgsTradeConfig, run_study

    config = LgsTradeConfig(frames=40, pixels_per_pupil=26, mv_min=-4.0, mv_max=4.0, mv_step=8.0, seeds=2,
                            chop_amplitudes=(4.0, 8.0), photometry="paper-1d")
    summary = run_study(config, tmp_path)
    assert json.loads((tmp_path / "trade_lgs_wfs.json").read_text())["photometry"] == "paper-1d"
    assert summary["conventions"]["photometry"] == "paper-1d"
    assert set(summary["conventions"]["photometry_definitions"]) == {"first-principles", "paper-1d"}
    shift = 2.5 * np.log10(photons_per_frame(0.0) / paper_photometry.photons_per_frame(0.0, 500e-9, 0.1))
    for key, case in summary["magnitude_sweep"].items():
        curves = case["curves"]
        assert case["photometry"] == "paper-1d" and case["mv_at_sigma10"] == curves["paper-1d"]["mv_at_sigma10"]
        fp, paper = curves["first-principles"], curves["paper-1d"]
        assert fp["ideal_mv_at_sigma10"] - paper["ideal_mv_at_sigma10"] == pytest.approx(shift, abs=1e-6)
        for name in ("mv_at_sigma10", "mv_at_sigma10_segment_normalised"):  # 40 frames: a few % of noise in sigma
            assert fp[name] - paper[name] == pytest.approx(shift, abs=0.6)
        for point in case["points"]:
            assert point["ratio_to_ideal"] > 1.0
            assert point["sigma_n_segment_normalised_pm"] > 5 * point["sigma_n_pm"]  # ~sqrt(37) on EAC1/EAC3
        assert case["segment_normalisation_factor_rms"] == pytest.approx(
            np.sqrt(np.mean([1.0 / np.mean(seg) for seg in _segment_fractions(case["pupil"])])), rel=1e-6)
    low = summary["low_order_check"]
    assert set(low["by_photometry"]) == {"first-principles", "paper-1d"} and "sigma_n_segment_normalised_pm" not in low
    per_mode = np.array(low["per_mode_pm"])
    assert low["sigma_n_total_pm"] == pytest.approx(np.sqrt(np.sum(per_mode**2)), rel=1e-9)
    assert "sigma_n_vs_mv_by_photometry.png" in summary["pngs"]


def _segment_fractions(pupil_name):
    """Each segment's share of the pupil pixels, as a one-element list per segment mode (3 per segment)."""
    p = make_pupil(pupil_name, 26)
    return [[np.sum(p.segment_map == k) / p.inside.sum()] for k in range(p.n_segments) for _ in range(3)]
