"""Noise time-series engine: optical vs linear paths, sigma_n vs analytic propagation, CLI."""
import json

import numpy as np
import pytest

from wavedriver_sim.cli.main import main
from wavedriver_sim.errors import InputError
from wavedriver_wfs.sensors.registry import make_sensor
from wavedriver_wfs.studies.noise import StudyConfig, noise_point, pupil_photons, simulate_noiseless

pytestmark = pytest.mark.unit


@pytest.fixture(scope="module")
def zwfs():
    return make_sensor("zwfs", "eac1", "segments", pixels_per_pupil=24)


@pytest.fixture(scope="module")
def runs(zwfs):
    return {path: simulate_noiseless(zwfs, StudyConfig(frames=300, path=path, seed=4))
            for path in ("optical", "linear")}


def test_optical_and_linear_paths_agree_within_linearity(zwfs, runs):
    photons = pupil_photons(zwfs, 0.0)
    pts = {p: noise_point(zwfs, runs[p], photons, np.random.default_rng(7)) for p in runs}
    np.testing.assert_array_equal(runs["optical"].truth, runs["linear"].truth)  # same disturbance
    rec = zwfs.reconstructor
    opt = rec.reconstruct(runs["optical"].images.astype(float), 1.0)
    lin = rec.reconstruct(runs["linear"].images.astype(float), 1.0)
    diff = np.sqrt(np.mean((opt - lin) ** 2))
    assert pts["linear"].linearity_error < 1e-13  # linear path: exact up to the push-pull step
    assert 0 < diff < 1.5 * pts["optical"].linearity_error < 0.1 * pts["optical"].sigma_s
    assert pts["optical"].sigma_n == pytest.approx(pts["linear"].sigma_n, rel=0.03)


def test_sigma_n_matches_analytic_noise_propagation(zwfs, runs):
    """PSD-integrated sigma_n vs sqrt(mean_j sum_k C_jk^2 I_k / N) band-scaled; scales as N^-1/2."""
    run = runs["optical"]
    a = noise_point(zwfs, run, 1e8, np.random.default_rng(1))
    b = noise_point(zwfs, run, 1e10, np.random.default_rng(2))
    assert a.sigma_n == pytest.approx(a.sigma_n_linear_theory, rel=0.05)
    assert a.sigma_n / b.sigma_n == pytest.approx(10.0, rel=0.05)
    assert a.sigma_n_total == pytest.approx(np.sqrt(zwfs.n_modes) * a.sigma_n, rel=0.1)
    assert a.sigma_n > a.ideal_limit and a.sigma_n_total > a.ideal_limit_total
    # input 100 pm rms per mode; the one-segment Hann PSD + trapezoid (half weight on the first bin,
    # where an f^-4 spectrum has most of its power) integrates to less than the series variance
    truth_rms = np.sqrt(np.mean((run.truth - run.truth.mean(axis=0)) ** 2))
    assert 0.5 * truth_rms < a.sigma_s < 1.05 * truth_rms


def test_noise_reuses_noiseless_cube(zwfs, runs):
    run = runs["linear"]
    before = run.images.copy()
    x = noise_point(zwfs, run, 1e9, np.random.default_rng(5))
    y = noise_point(zwfs, run, 1e9, np.random.default_rng(5))
    np.testing.assert_array_equal(run.images, before)
    assert x.sigma_n == y.sigma_n  # seeded


def test_photons_scale_with_pupil_area():
    e1 = make_sensor("zwfs", "eac1", "segments", pixels_per_pupil=24)
    e3 = make_sensor("zwfs", "eac3", "segments", pixels_per_pupil=28)
    ratio = pupil_photons(e3, 0.0) / pupil_photons(e1, 0.0)
    assert ratio == pytest.approx(e3.collecting_area / e1.collecting_area)
    assert pupil_photons(e1, 0.0) / pupil_photons(e1, 5.0) == pytest.approx(100.0)


def test_config_errors():
    with pytest.raises(InputError, match="optical, linear"):
        StudyConfig(path="fast")
    with pytest.raises(InputError, match="frames"):
        StudyConfig(frames=3)


def test_cli_json(capsys):
    code = main(["wfs-noise", "--wfs", "zwfs", "--pupil", "circular", "--modes", "ttf", "--pixels-per-pupil",
                 "12", "--mv", "3", "--frames", "200", "--json"])
    assert code == 0
    out = json.loads(capsys.readouterr().out)
    for key in ("sigma_n_pm", "sigma_n_total_pm", "ideal_limit_pm", "sigma_s_pm", "photons_per_frame", "modes"):
        assert key in out
    assert out["sigma_n_pm"] > out["ideal_limit_pm"] > 0 and out["modes"] == "ttf"


@pytest.mark.parametrize("argv,match", [
    (["--wfs", "pyramid"], "zwfs, pcwfs, mzwfs"),
    (["--pupil", "eac9"], "eac1, eac3, circular"),
    (["--pixels-per-pupil", "10"], "too small"),
    (["--svd-cutoff", "0"], r"svd-cutoff must be in \(0, 1\)"),
    (["--pupil", "circular", "--modes", "zernike:100000"], "Zernike modes must be in"),
])
def test_cli_errors(capsys, argv, match):
    assert main(["wfs-noise", *argv, "--frames", "100"]) == 2
    import re
    assert re.search(match, capsys.readouterr().err)


@pytest.fixture(scope="module")
def eac1_json():
    """wfs-noise --json on a small EAC1 ZWFS under both photometries (same seed, same images)."""
    out = {}
    for photometry in ("first-principles", "paper-1d"):
        import contextlib
        import io

        buf = io.StringIO()
        with contextlib.redirect_stdout(buf):
            code = main(["wfs-noise", "--wfs", "zwfs", "--pupil", "eac1", "--pixels-per-pupil", "24", "--mv", "0",
                         "--frames", "200", "--photometry", photometry, "--json"])
        assert code == 0
        out[photometry] = json.loads(buf.getvalue())
    return out


def test_conventions_block_is_consistent(eac1_json):
    from wavedriver_wfs.sensors.pupils import make_pupil

    out = eac1_json["first-principles"]
    conv = out["conventions"]
    assert conv["photometry"] == out["photometry"] == "first-principles"
    for key in ("sigma_n_pm", "sigma_n_total_pm", "ideal_limit_pm", "ratio_to_ideal", "sigma_n_segment_normalised_pm",
                "mode_normalisation", "band_hz"):
        assert key in conv
    per_mode = np.array(out["per_mode_pm"])
    assert out["sigma_n_total_pm"] == pytest.approx(np.sqrt(np.sum(per_mode**2)), rel=1e-9)  # quadrature total
    assert out["sigma_n_pm"] == pytest.approx(np.sqrt(np.mean(per_mode**2)), rel=1e-9)  # rms over modes
    # per-segment normalisation: each mode's factor is sqrt(pupil pixels / its segment's pixels), from the pupil
    pupil = make_pupil("eac1", 24)
    n_inside = pupil.inside.sum()
    expected = np.repeat([np.sqrt(n_inside / np.sum(pupil.segment_map == k)) for k in range(pupil.n_segments)], 3)
    np.testing.assert_allclose(np.array(out["per_mode_segment_normalised_pm"]) / per_mode, expected, rtol=1e-9)
    assert conv["segment_normalisation_factor_rms"] == pytest.approx(np.sqrt(np.mean(expected**2)), rel=1e-9)
    assert conv["segment_normalisation_factor_rms"] == pytest.approx(np.sqrt(37), rel=0.05)  # 37 near-equal segments
    assert out["sigma_n_segment_normalised_pm"] == pytest.approx(
        np.sqrt(np.mean((per_mode * expected) ** 2)), rel=1e-9)
    assert out["ratio_to_ideal"] == pytest.approx(out["sigma_n_pm"] / out["ideal_limit_pm"], rel=1e-9)
    assert 1.0 < out["ratio_to_ideal"] < 2.0 and out["ratio_to_ideal_total"] > 1.0  # a ZWFS sits just above the CRB
    assert out["ideal_limit_segment_normalised_pm"] > out["ideal_limit_pm"]


def test_paper_1d_photometry_through_the_cli(eac1_json):
    from wavedriver_sim.physics import paper_photometry
    from wavedriver_sim.physics.photometry import photons_per_frame

    fp, paper = eac1_json["first-principles"], eac1_json["paper-1d"]
    assert paper["photometry"] == paper["conventions"]["photometry"] == "paper-1d"
    assert "paper-1d" in paper["conventions"]["photometry_definitions"]
    ratio = photons_per_frame(0.0) / paper_photometry.photons_per_frame(0.0, 500e-9, 0.1)
    assert fp["photons_per_frame"] / paper["photons_per_frame"] == pytest.approx(ratio, rel=1e-9)
    assert paper["photons_per_frame_by_photometry"]["first-principles"] == pytest.approx(fp["photons_per_frame"])
    # photon noise: sigma and its floor scale as N^-1/2 (same noiseless images, other Poisson draws)
    assert paper["sigma_n_pm"] / fp["sigma_n_pm"] == pytest.approx(np.sqrt(ratio), rel=0.05)
    assert paper["ideal_limit_pm"] / fp["ideal_limit_pm"] == pytest.approx(np.sqrt(ratio), rel=1e-9)


def test_zernike_modes_have_no_segment_normalisation():
    from wavedriver_wfs.studies.noise import segment_normalisation

    assert segment_normalisation(make_sensor("zwfs", "circular", "ttf", pixels_per_pupil=12)) is None


@pytest.mark.parametrize("command", [["wfs-noise"], ["trade", "lgs-wfs", "--out", "unused"]])
def test_bad_photometry_is_refused(capsys, tmp_path, command):
    argv = [*command, "--photometry", "paper-2d", "--frames", "100"]
    assert main(argv) == 2
    assert "photometry must be one of first-principles, paper-1d; got 'paper-2d'" in capsys.readouterr().err
    assert not (tmp_path / "unused").exists()
    with pytest.raises(InputError, match="photometry"):
        StudyConfig(photometry="vega")


def test_lantern_flags_reach_the_sensor_factory():
    import argparse

    from wavedriver_wfs.cli.noise import add_arguments, sensor_kwargs

    parser = argparse.ArgumentParser()
    add_arguments(parser)
    args = parser.parse_args(["--wfs", "pl-dispersed", "--lantern", "few-mode", "--f-number", "8", "--flux",
                              "incident", "--svd-cutoff", "0.01"])
    kwargs = sensor_kwargs(args)
    assert kwargs["preset"] == "few-mode" and kwargs["f_number"] == 8.0 and kwargs["flux"] == "incident"
    assert kwargs["svd_cutoff"] == 0.01 and 2 * kwargs["geometry"].multimode_radius == pytest.approx(5.1e-6, rel=0.01)
    assert "preset" not in sensor_kwargs(parser.parse_args(["--wfs", "zwfs", "--lantern", "few-mode"]))


def test_bad_lantern_flags_are_refused(capsys):
    assert main(["wfs-noise", "--wfs", "pl-dispersed", "--f-number", "-1", "--frames", "100"]) == 2
    assert "f-number must be > 0" in capsys.readouterr().err
