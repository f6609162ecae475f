"""The graph's one-frame linear sensor path: reconstruction and photon-noise statistics."""
from __future__ import annotations

import numpy as np
import pytest

from conftest import LANTERN_TEST_NUMERICS
from wavedriver_wfs.lantern.transfer import BPMNumerics
from wavedriver_wfs.sensors.base import image_response
from wavedriver_wfs.sensors.frame import GAUSSIAN_MIN_COUNTS, FrameSensor, photon_counts, photon_noise
from wavedriver_wfs.sensors.registry import make_sensor
from wavedriver_wfs.studies.noise import linear_theory_sigma

pytestmark = pytest.mark.unit


@pytest.fixture(scope="module")
def zwfs():
    return FrameSensor.from_sensor(make_sensor("zwfs", "circular", "ttf", 12))


def test_noiseless_frame_reconstructs_the_input(zwfs):
    a = np.array([30e-12, -20e-12, 10e-12])
    noisy, clean = zwfs.measure(a, 1e9, None)
    np.testing.assert_allclose(clean, a, rtol=0.02)
    np.testing.assert_array_equal(noisy, clean)


@pytest.mark.parametrize("photons", [3e4, 3e9])  # all pixels Poisson / all pixels normal approximation
def test_noise_matches_linear_propagation_of_photon_noise(zwfs, photons):
    rng = np.random.default_rng(3)
    a = np.zeros(3)
    draws = np.array([zwfs.measure(a, photons, rng)[0] - zwfs.measure(a, photons, None)[1] for _ in range(3000)])
    measured = np.sqrt(np.mean(draws.var(axis=0)))
    expected = linear_theory_sigma(zwfs.sensor.reconstructor, zwfs.reference, photons, band=1.0)
    assert measured == pytest.approx(expected, rel=0.05)


def test_photon_counts_switch_to_the_normal_approximation_only_for_bright_pixels():
    rng = np.random.default_rng(0)
    expected = np.array([0.5, 50.0, GAUSSIAN_MIN_COUNTS * 10])
    draws = np.array([photon_counts(expected, rng) for _ in range(20000)])
    assert np.all(draws[:, :2] == np.round(draws[:, :2]))  # integers: Poisson
    assert not np.all(draws[:, 2] == np.round(draws[:, 2]))
    np.testing.assert_allclose(draws.mean(axis=0), expected, rtol=0.02)
    np.testing.assert_allclose(draws.var(axis=0), expected, rtol=0.05)


def test_coarse_detector_bins_a_finely_simulated_sensor():
    """The paper's 3 px/pupil ZWFS: optics on a 48 px pupil, read by 3 x 3 pixels plus a margin ring."""
    coarse = make_sensor("zwfs", "circular", "ttf", 3)
    fine = make_sensor("zwfs", "circular", "ttf", 48)
    assert coarse.reference_image.shape == (25,)
    np.testing.assert_allclose(coarse.reference_image.sum(), fine.reference_image.sum(), rtol=1e-12)
    a = np.array([[20e-12, -10e-12, 5e-12]])
    np.testing.assert_allclose(coarse.images(a).sum(), fine.images(a).sum(), rtol=1e-12)
    clean = FrameSensor.from_sensor(coarse).measure(a[0], 1e9, None)[1]
    np.testing.assert_allclose(clean, a[0], rtol=0.05)


@pytest.mark.parametrize("kind,pupil,modes,pixels", [("zwfs", "eac1", "segments", 24), ("pl-achromatic", "circular",
                                                                                           "ttf", None)])
def test_single_precision_frame_path_matches_the_double_precision_reconstructor(kind, pupil, modes, pixels,
                                                                              lantern_cache):
    """The cached single-precision matrices change the reconstruction by < 1e-4 of the photon noise and
    3e-6 of the signal.  The lantern's BPM runs on the lantern tests' coarse numerics, in their cache."""
    lantern = {"numerics": BPMNumerics(**LANTERN_TEST_NUMERICS), "cache_dir": lantern_cache}
    sensor = make_sensor(kind, pupil, modes, pixels, **(lantern if kind.startswith("pl-") else {}))
    frame = FrameSensor.from_sensor(sensor)
    rng = np.random.default_rng(5)
    a = 50e-12 * rng.standard_normal(frame.n_modes)
    photons = 1e8
    noisy, clean, counts = frame.measure(a, photons, rng, return_counts=True)
    expected = np.clip(sensor.reference_image + image_response(sensor) @ a, 0.0, None) * photons
    ref_clean, ref_noisy = sensor.reconstructor.reconstruct(np.stack((expected, counts)), photons)
    noise = np.std(ref_noisy - ref_clean)
    assert noise > 0
    np.testing.assert_allclose(clean, ref_clean, rtol=0, atol=1e-4 * noise + 3e-6 * np.abs(ref_clean).max())
    np.testing.assert_allclose(noisy - clean, ref_noisy - ref_clean, rtol=0, atol=1e-4 * noise)


def test_photon_noise_is_the_draw_photon_counts_makes():
    """The linear path's noise and the general path's counts come from the same calls: one seed, one draw."""
    expected = np.array([0.5, 50.0, GAUSSIAN_MIN_COUNTS / 2, GAUSSIAN_MIN_COUNTS * 10, 1e9])
    counts = photon_counts(expected, np.random.default_rng(4))
    noise = photon_noise(expected, np.random.default_rng(4))
    np.testing.assert_allclose(expected + noise, counts, rtol=1e-12)
    assert np.all(counts[:3] == np.round(counts[:3]))


@pytest.mark.parametrize("amplitude", [50e-12, 3e-6])  # the linear path / a frame so large the clamp acts
def test_both_frame_paths_match_the_reconstructor_of_the_detected_counts(zwfs, amplitude):
    a = amplitude * np.array([1.0, -0.7, 0.4])
    fraction = zwfs.reference + zwfs.response @ a.astype(np.float32)
    assert (fraction.min() < 0) == (amplitude > 1e-6)
    photons = 1e9
    noisy, clean, counts = zwfs.measure(a, photons, np.random.default_rng(6), return_counts=True)
    expected = np.clip(zwfs.sensor.reference_image + image_response(zwfs.sensor) @ a, 0.0, None) * photons
    ref_clean, ref_noisy = zwfs.sensor.reconstructor.reconstruct(np.stack((expected, counts)), photons)
    noise = np.std(ref_noisy - ref_clean)
    np.testing.assert_allclose(clean, ref_clean, rtol=0, atol=1e-4 * noise + 3e-6 * np.abs(ref_clean).max())
    # single precision: 1e-4 of the noise on the linear path, 3e-6 of the signal where the signal is cast too
    np.testing.assert_allclose(noisy - clean, ref_noisy - ref_clean, rtol=0,
                               atol=1e-4 * noise + (3e-6 * np.abs(ref_clean).max() if amplitude > 1e-6 else 0.0))
