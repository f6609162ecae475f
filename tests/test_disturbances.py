"""Temporal disturbances: PSD shapes, FFT synthesis against its target, extras, bad input."""
import numpy as np
import pytest
from scipy import signal

from wavedriver_sim.errors import InputError
from wavedriver_sim.physics import disturbances as d

pytestmark = pytest.mark.unit

DT = 0.01  # 100 Hz subframes, as the paper


def test_psd_shape_values_and_slopes():
    f0 = 2.0
    assert d.psd_shape(f0, f0, -2.0, "gui") == pytest.approx((2 * f0**2) ** -2.0)
    assert d.psd_shape(f0, f0, -2.0, "knee") == pytest.approx(0.5)
    # High-frequency log-log slopes: 2 alpha for the GUI form, alpha for the knee form.
    f = np.array([1e3, 1e4])
    for form, expected in (("gui", -3.0), ("knee", -1.5)):
        p = d.psd_shape(f, 0.5, -1.5, form)
        assert np.log10(p[1] / p[0]) == pytest.approx(expected, rel=1e-5)
    # The two forms coincide up to a constant when 2*alpha_gui == alpha_knee.
    f = np.logspace(-3, 2, 50)
    ratio = d.psd_shape(f, 0.7, -1.0, "gui") / d.psd_shape(f, 0.7, -2.0, "knee")
    np.testing.assert_allclose(ratio, 0.7**-2, rtol=1e-12)


def test_pure_power_law_has_no_dc():
    f = np.array([0.0, 1.0, 2.0])
    np.testing.assert_allclose(d.psd_shape(f, 0.0, -2.0, "gui"), [0.0, 1.0, 2.0**-4])
    np.testing.assert_allclose(d.psd_shape(f, 0.0, -2.0, "knee"), [0.0, 1.0, 2.0**-2])
    x = d.generate_modal_series(3, 1000, DT, 1e-10, 0.0, -2.0, rng=np.random.default_rng(0))
    np.testing.assert_allclose(x.mean(axis=0), 0.0, atol=1e-25)


def test_target_psd_matches_analytic_integral():
    # (f^2 + f0^2)^-1 integrates to arctan(f/f0)/f0.
    f0, f_min, f_max, wfe = 2.0, 1 / 600, 5.0, 100e-12
    area = (np.arctan(f_max / f0) - np.arctan(f_min / f0)) / f0
    f = np.array([0.3, 3.0])
    np.testing.assert_allclose(d.target_psd(f, wfe, f0, -1.0, f_min=f_min, f_max=f_max),
                               wfe**2 / (f**2 + f0**2) / area, rtol=1e-8)
    # and the paper's Potier-like case integrates back to WFE_in^2 on a dense grid
    fg = np.geomspace(f_min, f_max, 200001)
    p = d.target_psd(fg, wfe, 2.0, -2.0, f_min=f_min, f_max=f_max)
    assert np.trapezoid(p, fg) == pytest.approx(wfe**2, rel=1e-6)


@pytest.mark.parametrize("f0,alpha", [(2.0, -2.0), (1.0, -1.0), (1 / 1800, -4.0), (0.0, -2.0)])
def test_target_psd_agrees_with_gui_trapezoid(f0, alpha):
    """The reference GUI normalises on 1000 log-spaced points with np.trapz over [1/600, 5] Hz."""
    f = np.logspace(np.log10(1 / 600), np.log10(5.0), 1000)
    p = d.target_psd(f, 100e-12, f0, alpha, f_min=1 / 600, f_max=5.0)
    assert np.trapezoid(p, f) == pytest.approx(1e-20, rel=5e-4)


def test_realisation_normalisation_is_exact():
    wfe = np.array([100e-12, 30e-12, 5e-12])
    n = 60000  # 600 s at 100 Hz: the band [1/600 s, Nyquist] holds every bin except DC
    x = d.generate_modal_series(3, n, DT, wfe, 2.0, -2.0, rng=np.random.default_rng(1))
    assert x.shape == (n, 3)
    np.testing.assert_allclose(x.var(axis=0), wfe**2, rtol=1e-10)
    # Band-limited to the 5 Hz Nyquist of 0.1 s frames: independent rectangular periodogram.
    y = d.generate_modal_series(2, 6000, DT, 100e-12, 0.0, -1.0, f_max=5.0,
                                rng=np.random.default_rng(2), form="knee")
    spec = np.fft.rfft(y, axis=0)
    f = np.fft.rfftfreq(6000, DT)
    band = (f >= 1 / 60 - 1e-12) & (f <= 5.0 + 1e-12)  # 60 s series: lowest bin 1/60 Hz
    band_var = 2 * (np.abs(spec[band]) ** 2).sum(axis=0) / 6000**2
    np.testing.assert_allclose(band_var, 1e-20, rtol=1e-10)


def test_expectation_normalisation_scatters_around_target():
    n_modes, n = 400, 2048
    x = d.generate_modal_series(n_modes, n, DT, 1.0, 1.0, -1.0, f_min=0.0,
                                rng=np.random.default_rng(3), normalise="expectation")
    v = x.var(axis=0)
    assert v.std() > 0.01  # realisations differ
    assert abs(v.mean() - 1.0) < 4 * v.std() / np.sqrt(n_modes)


@pytest.mark.parametrize("form,f0,alpha", [("gui", 2.0, -1.0), ("gui", 0.0, -2.0), ("knee", 1.0, -2.0)])
def test_generated_psd_matches_target(form, f0, alpha):
    """Mode-averaged Hann periodogram of many realisations vs the expected PSD, octave by octave."""
    n_modes, n = 200, 8192
    x = d.generate_modal_series(n_modes, n, DT, 1.0, f0, alpha, form=form, f_min=0.0,
                                rng=np.random.default_rng(4), normalise="expectation")
    f, p = signal.periodogram(x, fs=1 / DT, window="hann", detrend="constant", axis=0)
    p = p.mean(axis=1)
    shape = d.psd_shape(f, f0, alpha, form)
    expected = shape / (shape[1:].sum() * (f[1] - f[0]))  # unit variance in expectation
    edges = np.geomspace(0.1, 50.0, 10)
    for lo, hi in zip(edges[:-1], edges[1:]):
        sel = (f >= lo) & (f < hi)
        assert p[sel].mean() / expected[sel].mean() == pytest.approx(1.0, abs=0.08), (lo, hi)


def test_seeds_reproducible():
    args = (4, 512, DT, 1e-10, 2.0, -2.0)
    a = d.generate_modal_series(*args, rng=np.random.default_rng(7))
    b = d.generate_modal_series(*args, rng=np.random.default_rng(7))
    c = d.generate_modal_series(*args, rng=np.random.default_rng(8))
    np.testing.assert_array_equal(a, b)
    assert np.abs(a - c).max() > 0.1 * np.abs(a).max()


def test_frame_average():
    x = np.arange(20.0).reshape(10, 2)
    np.testing.assert_allclose(d.frame_average(x, 5), [[4.0, 5.0], [14.0, 15.0]])
    np.testing.assert_allclose(d.frame_average(np.arange(4.0), 2), [0.5, 2.5])
    np.testing.assert_array_equal(d.frame_average(x, 1), x)


def test_frame_average_aliases_fast_lines():
    """A 27 Hz line averaged over 0.1 s frames appears at 3 Hz, attenuated by |sinc(f T)|."""
    amp, f_line, subframes = 50e-12, 27.0, 10
    x = d.deterministic_components(60000, DT, 1, lines=[d.VibrationLine(f_line, amp)])
    frames = d.frame_average(x, subframes)[:, 0]
    # Box average of sin over T = 0.1 s scales it by sinc(f T); the mean-over-subframes of the
    # sampled sine is the discrete analogue: sum of 10 samples of a 27 Hz sine at 100 Hz.
    k = np.arange(subframes)
    gain = abs(np.exp(2j * np.pi * f_line * DT * k).mean())
    assert gain == pytest.approx(abs(np.sinc(f_line * 0.1)) * (np.pi * 0.27 / np.sin(np.pi * 0.27)), rel=1e-9)
    assert frames.std() == pytest.approx(amp * gain, rel=1e-3)
    f, p = signal.periodogram(frames, fs=10.0, window="hann")
    assert f[np.argmax(p)] == pytest.approx(3.0, abs=0.01)


def test_deterministic_components():
    n, lines = 10000, [d.VibrationLine(30.0, 20e-12), d.VibrationLine(45.0, 10e-12)]
    x = d.deterministic_components(n, DT, 3, static_m=[1e-9, 0.0, -1e-9], lines=lines,
                                   drift_m_per_s=0.0, rng=np.random.default_rng(0))
    np.testing.assert_allclose(x.mean(axis=0), [1e-9, 0.0, -1e-9], atol=1e-15)
    np.testing.assert_allclose(x.std(axis=0), np.hypot(20e-12, 10e-12), rtol=1e-6)
    drift = d.deterministic_components(5, 0.5, 2, drift_m_per_s=2e-12)
    np.testing.assert_allclose(drift[:, 0], 2e-12 * 0.5 * np.arange(5))


@pytest.mark.parametrize("kwargs,name", [
    (dict(dt=0.0), "dt"), (dict(dt=-1.0), "dt"), (dict(n_samples=0), "n_samples"),
    (dict(n_samples=np.nan), "n_samples"), (dict(n_modes=2.5), "n_modes"),
    (dict(f0=-1.0), "f0"), (dict(alpha=0.0), "alpha"), (dict(alpha=1.0), "alpha"),
    (dict(wfe_rms=np.nan), "wfe_rms"), (dict(form="bogus"), "form"), (dict(f_max=60.0), "f_max"),
    (dict(normalise="x"), "normalise"),
])
def test_bad_input_names_parameter(kwargs, name):
    args = dict(n_modes=2, n_samples=100, dt=DT, wfe_rms=1e-10, f0=1.0, alpha=-2.0)
    args.update(kwargs)
    with pytest.raises(InputError, match=name):
        d.generate_modal_series(rng=np.random.default_rng(0), **args)


def test_bad_subframes_and_lines():
    with pytest.raises(InputError, match="subframes"):
        d.frame_average(np.zeros((10, 1)), 0)
    with pytest.raises(InputError, match="subframes"):
        d.frame_average(np.zeros((10, 1)), 3)
    with pytest.raises(InputError, match="freq_hz"):
        d.deterministic_components(10, DT, 1, lines=[d.VibrationLine(60.0, 1e-12)])
    with pytest.raises(InputError, match="alpha"):
        d.psd_shape(1.0, 1.0, 0.0)


@pytest.mark.parametrize("n", [6000, 6001])
def test_the_one_core_and_the_threaded_fft_give_the_same_series(monkeypatch, n):
    """numpy's and scipy.fft's inverse transforms (the threshold between them is a speed choice) agree bit for bit."""
    series = {}
    for threshold in (n + 1, n):  # numpy's, then scipy's
        monkeypatch.setattr(d, "THREADED_FFT_MIN_SAMPLES", threshold)
        series[threshold] = d.generate_modal_series(114, n, DT, 1e-10, 1.0, -2.0, rng=np.random.default_rng(4))
    np.testing.assert_array_equal(series[n + 1], series[n])
