"""PSD estimation, Parseval, band integrals, sigma_n and log-log fits."""
import numpy as np
import pytest
from scipy import signal

from wavedriver_sim.errors import InputError
from wavedriver_sim.physics import psd as P

pytestmark = pytest.mark.unit

DT = 0.1  # 0.1 s frames: Nyquist 5 Hz


def test_parseval_exact_window_corrected():
    rng = np.random.default_rng(0)
    for n in (1000, 1001):  # even and odd lengths (Nyquist bin or not)
        x = rng.standard_normal((n, 3)) * [1.0, 2.0, 3.0] + 5.0
        f, p = P.one_sided_psd(x, DT)
        w = signal.get_window("hann", n)[:, None]  # periodic Hann
        xd = x - x.mean(axis=0)
        np.testing.assert_allclose(p.sum(axis=0) * (f[1] - f[0]), (w**2 * xd**2).sum(axis=0) / (w**2).sum(),
                                   rtol=1e-12)


def test_parseval_within_one_percent_of_variance():
    x = np.random.default_rng(1).standard_normal(60000) * 3e-11
    f, p = P.one_sided_psd(x, DT)
    assert p.sum() * (f[1] - f[0]) == pytest.approx(x.var(), rel=0.01)


def test_matches_scipy_periodogram():
    x = np.random.default_rng(2).standard_normal((600, 2))
    f, p = P.one_sided_psd(x, DT)
    fs, ps = signal.periodogram(x, fs=1 / DT, window="hann", detrend="constant", scaling="density", axis=0)
    np.testing.assert_allclose(f, fs)
    np.testing.assert_allclose(p, ps, rtol=1e-10)
    # other axis
    f2, p2 = P.one_sided_psd(x.T, DT, axis=1)
    np.testing.assert_allclose(p2, ps.T, rtol=1e-10)


def test_sinusoid_power_recovered():
    t = np.arange(6000) * DT
    a_rms = 40e-12
    x = np.sqrt(2) * a_rms * np.sin(2 * np.pi * 1.25 * t + 0.3)
    f, p = P.one_sided_psd(x, DT)
    assert P.band_integral(f, p, 1.2, 1.3) == pytest.approx(a_rms**2, rel=1e-3)


def test_band_integral_analytic():
    f = np.linspace(0.0, 3.0, 30001)
    assert P.band_integral(f, f**2, 1.0, 2.0) == pytest.approx(7 / 3, rel=1e-7)
    two = P.band_integral(f, np.stack([f**2, 2 * f], axis=1), 1.0, 2.0)
    np.testing.assert_allclose(two, [7 / 3, 3.0], rtol=1e-7)
    assert P.band_integral(f, np.ones_like(f), 1.0) == pytest.approx(2.0)  # f_max defaults to f[-1]


def test_white_noise_sigma_n_equals_per_frame_rms():
    rng = np.random.default_rng(3)
    n_frames, n_modes, sigma = 6000, 111, 25e-12
    clean = rng.standard_normal((n_frames, n_modes)) * 100e-12
    noisy = clean + sigma * rng.standard_normal((n_frames, n_modes))
    res = P.noise_sigma(noisy, clean, DT)  # band [1/600, 5] Hz = all bins except DC
    assert res.sigma_n == pytest.approx(sigma, rel=0.01)
    assert res.sigma_n_total == pytest.approx(sigma * np.sqrt(n_modes), rel=0.01)
    assert res.per_mode.shape == (n_modes,)
    np.testing.assert_allclose(res.per_mode, sigma, rtol=0.1)
    assert res.sigma_n == pytest.approx(np.sqrt(np.mean(res.per_mode**2)), rel=1e-12)
    # Half the band holds half the white-noise variance.
    half = P.noise_sigma(noisy, clean, DT, f_max=2.5)
    assert half.sigma_n == pytest.approx(sigma / np.sqrt(2), rel=0.02)
    one = P.noise_sigma(noisy[:, 0], clean[:, 0], DT)
    assert one.per_mode.shape == (1,)


def test_loglog_fit_exact_power_law():
    f = np.linspace(0.0, 5.0, 3001)
    p = np.zeros_like(f)
    p[1:] = 3e-20 * f[1:] ** -2.5
    slope, intercept = P.loglog_fit(f, p, 1 / 600, 5.0)
    assert slope == pytest.approx(-2.5, abs=1e-10)
    assert intercept == pytest.approx(np.log10(3e-20), abs=1e-10)


def test_mode_average():
    psd = np.array([[1.0, 3.0], [2.0, 6.0]])
    np.testing.assert_allclose(P.mode_average(psd), [2.0, 4.0])
    np.testing.assert_allclose(P.mode_average(psd[:, 0]), [1.0, 2.0])


def test_bad_input():
    with pytest.raises(InputError, match="dt"):
        P.one_sided_psd(np.zeros(10), 0.0)
    with pytest.raises(InputError, match="shape"):
        P.noise_sigma(np.zeros((10, 2)), np.zeros((10, 3)), DT)
    with pytest.raises(InputError, match="f_min"):
        P.band_integral(np.arange(5.0), np.ones(5), 3.0, 1.0)
    with pytest.raises(InputError, match="log-log"):
        P.loglog_fit(np.arange(5.0), np.zeros(5), 1.0, 4.0)


def test_methods_figure_png(tmp_path):
    from wavedriver_sim.physics import disturbances
    from wavedriver_wfs.studies import methods_figure as methods_plot
    rng = np.random.default_rng(9)
    clean = disturbances.frame_average(
        disturbances.generate_modal_series(2, 6000, 0.01, 100e-12, 0.0, -1.0, f_max=5.0, rng=rng), 10)
    noisy = clean + 30e-12 * rng.standard_normal(clean.shape)
    out = tmp_path / "methods.png"
    s = methods_plot.plot_methods_figure(clean, noisy, DT, out, mode=1)
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert s.sigma_n_m == pytest.approx(30e-12, rel=0.1)
    assert s.noise_fit[0] == pytest.approx(0.0, abs=0.15)  # white noise: flat
    assert s.signal_fit[0] < -1.0  # f^-2 signal, flattened a little by frame averaging aliasing
    with pytest.raises(InputError, match="mode"):
        methods_plot.plot_methods_figure(clean, noisy, DT, out, mode=5)


# ---- log-binned PSDs and their confidence bands ----------------------------------------------------------
def test_binned_psd_integrates_to_the_raw_wfe_within_one_percent():
    """What the figures show keeps the analysis' numbers: the binned PSD's integral is the raw one's."""
    from wavedriver_sim.physics.disturbances import generate_modal_series

    rng = np.random.default_rng(3)
    x = generate_modal_series(4, 6000, 0.01, 100e-12, 2.0, -2.0, rng=rng)  # steep: most power in a few bins
    f, p = P.one_sided_psd(x, 0.01)
    psd = p.mean(axis=1)
    for f_min, f_max, per_decade in ((1 / 60, 50.0, 10), (1 / 60, 5.0, 5), (0.1, 20.0, 20)):
        raw = np.sqrt(P.band_integral(f, psd, f_min, f_max))
        b = P.log_binned_psd(f, psd, f_min, f_max, bins_per_decade=per_decade, n_series=4)
        assert np.sqrt(b.integral()) == pytest.approx(raw, rel=0.01)
        assert np.sqrt(b.integral()) == pytest.approx(raw, rel=1e-12)  # by construction: trapezoid weights
        assert b.n_raw.sum() == np.count_nonzero((f >= f_min - 1e-9) & (f <= f_max + 1e-9))
        assert np.all(np.diff(b.f) > 0) and np.all((b.lower <= b.psd) & (b.psd <= b.upper))
        assert np.all(np.log10(b.f_hi) - np.log10(b.f_lo) < 1.0 / per_decade)  # each bin within its log width


def test_binned_band_holds_the_true_psd_ninety_percent_of_the_time():
    """White noise of known PSD: the 90 % band of each bin covers it in ~90 % of bins and realisations, for one
    series and for a mean of several (the Hann correlation of neighbouring bins counted)."""
    rng = np.random.default_rng(8)
    for n_series in (1, 6):
        hits = []
        for _ in range(120):
            x = rng.standard_normal((2048, n_series))
            f, p = P.one_sided_psd(x, 1.0)
            b = P.log_binned_psd(f, p.mean(axis=1), 1 / 2048, 0.5, n_series=n_series)
            hits.append((b.lower <= 2.0) & (b.upper >= 2.0))  # one-sided PSD of unit white noise at dt = 1 s
        assert np.mean(np.concatenate(hits)) == pytest.approx(0.9, abs=0.03)


def test_hann_dof():
    assert P.hann_dof([1.0]) == pytest.approx(2.0)
    assert P.hann_dof(np.ones(1000)) == pytest.approx(2000 / (1 + 8 / 9 + 1 / 18), rel=1e-3)
    assert P.effective_series(np.array([[1.0, 1.0, 1.0], [1.0, 0.0, 0.0]])).tolist() == pytest.approx([3.0, 1.0])


def test_psd_ratio_band_and_the_unity_crossing():
    rng = np.random.default_rng(1)
    hits = []
    for _ in range(100):
        x = rng.standard_normal((2048, 2)) * [1.0, 2.0]  # independent: true ratio 1/4
        f, p = P.one_sided_psd(x, 1.0)
        r = P.psd_ratio(P.log_binned_psd(f, p[:, 0], 1 / 2048, 0.5), P.log_binned_psd(f, p[:, 1], 1 / 2048, 0.5))
        hits.append((r.lower <= 0.25) & (r.upper >= 0.25))
    assert np.mean(np.concatenate(hits)) == pytest.approx(0.9, abs=0.03)
    f = np.array([1.0, 2.0, 4.0, 8.0])
    assert P.unity_crossing(f, [0.25, 0.5, 2.0, 3.0]) == pytest.approx(np.sqrt(8.0))  # log-log between 2 and 4
    assert P.unity_crossing(f, [0.1, 0.2, 0.3, 0.4]) is None and P.unity_crossing(f, [2.0, 3, 4, 5]) is None
    assert P.peak_ratio(f, [0.1, 3.0, np.nan, 2.0]) == (2.0, 3.0)
