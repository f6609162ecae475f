"""Photometry against hand calculations (sources in the comments)."""
import numpy as np
import pytest

from wavedriver_sim.errors import InputError
from wavedriver_sim.physics import photometry as ph

pytestmark = pytest.mark.unit


def test_v_zero_point_hand_calculation():
    # Bessell, Castelli & Plez 1998, A&A 333, 231, Table A2 (V): f_lambda = 363.1e-11
    # erg s^-1 cm^-2 A^-1 at lambda_eff = 0.545 um.  Photon energy h c / lambda in erg:
    e_photon_erg = 6.626e-27 * 2.998e10 / 0.545e-4  # = 3.645e-12 erg
    per_angstrom = 363.1e-11 / e_photon_erg  # photons s^-1 cm^-2 A^-1
    assert per_angstrom == pytest.approx(996.0, rel=1e-3)  # "about 1000 photons/s/cm^2/A"
    hand = per_angstrom * 880.0 * 1e4  # x 88 nm = 880 A, per m^2 instead of cm^2
    assert ph.v_zero_photon_flux() == pytest.approx(hand, rel=1e-3)  # 8.77e9 photons/s/m^2


def test_photons_per_frame_paper_setup():
    # Paper setup: 6 m, 10 % throughput, 0.1 s frames.  V = 0:
    # 8.766e9 photons/s/m^2 * pi*3^2 m^2 * 0.1 * 0.1 s = 2.478e9 photons per frame.
    area = np.pi * 3.0**2
    hand = 996.2 * 880 * 1e4 * area * 0.1 * 0.1
    assert ph.photons_per_frame(0.0) == pytest.approx(hand, rel=2e-3)
    # 5 magnitudes = factor 100; mV = -3 is 10**1.2 brighter
    assert ph.photons_per_frame(5.0) == pytest.approx(ph.photons_per_frame(0.0) / 100.0, rel=1e-12)
    assert ph.photons_per_frame(-3.0) / ph.photons_per_frame(0.0) == pytest.approx(10**1.2, rel=1e-12)
    # Obscuration is a diameter fraction: 24 % removes 0.24^2 = 5.76 % of the area.
    assert ph.photons_per_frame(0.0, obscuration=0.24) / ph.photons_per_frame(0.0) == pytest.approx(1 - 0.0576)
    assert ph.photons_per_frame(0.0, exposure_s=0.01, throughput=0.2) == pytest.approx(
        ph.photons_per_frame(0.0) * 0.2, rel=1e-12)


def test_sub_bands():
    frac = ph.sub_band_fractions(4)
    assert frac.sum() == pytest.approx(1.0)
    assert np.all(np.diff(frac) > 0)  # redder sub-bands hold more photons at flat f_lambda
    # hand: fraction proportional to the sub-band centre for equal widths
    c = ph.sub_band_centres(4)
    np.testing.assert_allclose(frac, c / c.sum(), rtol=1e-12)
    np.testing.assert_allclose(ph.sub_band_edges(2), [501e-9, 545e-9, 589e-9])
    assert ph.sub_band_photons(3.0, 4).sum() == pytest.approx(ph.photons_per_frame(3.0))


def test_laser_magnitude_hand_calculation():
    # 1 W at 532 nm, 20 urad full 1/e^2 divergence, 36 000 km (Gaussian beam, far field):
    # w = R theta/2 = 360 m; on-axis irradiance 2P/(pi w^2) = 4.912e-6 W/m^2;
    # photons: * lambda/(h c) = 4.912e-6 * 532e-9 / 1.9864e-25 = 1.3155e13 photons/s/m^2;
    # V = 0 gives 8.766e9, so m = -2.5 log10(1.3155e13/8.766e9) = -7.94.
    m = ph.laser_magnitude(1.0, 532e-9, 20e-6, 36e6)
    assert m == pytest.approx(-2.5 * np.log10(2 / (np.pi * 360.0**2) * 532e-9 / 1.98645e-25 / 8.766e9), abs=2e-3)
    assert m == pytest.approx(-7.94, abs=0.01)
    # Inverse-square law: twice the range is 5 log10(2) = 1.505 mag fainter.
    assert ph.laser_magnitude(1.0, 532e-9, 20e-6, 72e6) - m == pytest.approx(5 * np.log10(2), abs=1e-9)
    # Top hat of the same full angle: half the on-axis irradiance of the Gaussian = +0.753 mag.
    assert ph.laser_magnitude(1.0, 532e-9, 20e-6, 36e6, beam="tophat") - m == pytest.approx(
        2.5 * np.log10(2), abs=1e-9)
    # Pointing error of half the 1/e^2 half-angle: flux * exp(-2 * 0.25) -> +0.543 mag.
    dm = ph.laser_magnitude(1.0, 532e-9, 20e-6, 36e6, pointing_error_rad=5e-6) - m
    assert dm == pytest.approx(2.5 * 0.5 / np.log(10), abs=1e-9)
    # And the photon count it implies equals the laser photon rate collected.
    n = ph.photons_per_frame(m)
    assert n == pytest.approx(1.3155e13 * np.pi * 9 * 0.1 * 0.1, rel=2e-3)


@pytest.mark.parametrize("call,name", [
    (lambda: ph.photons_per_frame(np.nan), "mv"),
    (lambda: ph.photons_per_frame(0.0, exposure_s=0.0), "exposure_s"),
    (lambda: ph.photons_per_frame(0.0, exposure_s=-1.0), "exposure_s"),
    (lambda: ph.photons_per_frame(0.0, obscuration=1.0), "obscuration"),
    (lambda: ph.photons_per_frame(0.0, throughput=0.0), "throughput"),
    (lambda: ph.photons_per_frame(0.0, diameter_m=-6.0), "diameter_m"),
    (lambda: ph.sub_band_fractions(0), "n_bands"),
    (lambda: ph.laser_magnitude(0.0, 532e-9, 2e-5, 3.6e7), "power_w"),
    (lambda: ph.laser_magnitude(1.0, 532e-9, 2e-5, 0.0), "range_m"),
    (lambda: ph.laser_magnitude(1.0, 532e-9, 2e-5, 3.6e7, beam="airy"), "beam"),
])
def test_bad_input(call, name):
    with pytest.raises(InputError, match=name):
        call()


def test_a_refusal_quotes_the_value():
    """The messages formatted only on failure (errors.require with arguments) still quote the value."""
    with pytest.raises(InputError, match=r"^exposure_s must be > 0 s, got -1.0$"):
        ph.photons_per_frame(0.0, exposure_s=-1.0)
    with pytest.raises(InputError, match=r"^beam must be 'gaussian' or 'tophat', got 'airy'$"):
        ph.laser_irradiance(1.0, 2e-5, 3.6e7, beam="airy")


def test_laser_magnitude_is_the_magnitude_of_its_irradiance():
    irr = ph.laser_irradiance(1.0, 2e-5, 3.6e7, pointing_error_rad=3e-6)
    assert ph.irradiance_magnitude(irr, 532e-9) == ph.laser_magnitude(1.0, 532e-9, 2e-5, 3.6e7, pointing_error_rad=3e-6)
    assert ph.photons_per_frame(ph.irradiance_magnitude(irr, 532e-9), exposure_s=1.0, throughput=1.0) == pytest.approx(
        irr * 532e-9 / (ph.H_PLANCK * ph.C_LIGHT) * ph.collecting_area(), rel=1e-12)


def test_paper_1d_photons_reproduce_the_1d_budget_noise_constant():
    """paper-1d: the derived photons, read back through sigma^2 = 1/(4 N) rad^2 per frame and a white
    one-sided PSD 2 sigma^2 Ts, give the 1D budget's own noise PSD at every magnitude and frame time."""
    from wavedriver_control.model.budget import noise_psd
    from wavedriver_sim.physics import paper_photometry as pp
    for mv in (-8.0, -3.0, 0.0, 4.5):
        for ts, lam in ((0.1, 500e-9), (0.01, 545e-9)):
            n = pp.photons_per_frame(mv, lam, ts)
            variance_rad2 = 1.0 / (4.0 * n)
            psd_pm2_hz = 2.0 * variance_rad2 * (lam / (2 * np.pi)) ** 2 * ts * 1e24
            assert psd_pm2_hz == pytest.approx(float(noise_psd(np.array([1.0]), mv, 0.5)[0]), rel=1e-12)
            assert pp.noise_psd_from_photons(n, lam, ts) == pytest.approx(psd_pm2_hz * 1e-24, rel=1e-12)
    # magnitude scaling 10^(-0.4 dm), proportional to the frame time, to lambda^2
    n0 = pp.photons_per_frame(-3.0, 500e-9, 0.1)
    assert pp.photons_per_frame(-0.5, 500e-9, 0.1) / n0 == pytest.approx(10 ** (-0.4 * 2.5), rel=1e-12)
    assert pp.photons_per_frame(-3.0, 500e-9, 0.2) / n0 == pytest.approx(2.0, rel=1e-12)
    assert pp.photons_per_frame(-3.0, 1000e-9, 0.1) / n0 == pytest.approx(4.0, rel=1e-12)
    # the 1D beta scaling: beta = 1 has a quarter of the beta = 0.5 noise PSD
    assert pp.noise_psd_m2_hz(0.0, beta=1.0) / pp.noise_psd_m2_hz(0.0) == pytest.approx(0.25, rel=1e-12)


def test_paper_1d_is_about_a_thousandth_of_the_first_principles_count():
    """The issue's comparison, from the two formulas: ~4e7 vs ~3.9e10 photons per 0.1 s frame at mV = -3."""
    from wavedriver_sim.physics import paper_photometry as pp
    paper = pp.photons_per_frame(-3.0, 500e-9, 0.1)
    physics = ph.photons_per_frame(-3.0)
    hand = 0.1 * (500e-9 / (2 * np.pi)) ** 2 / (2 * 8e-24)  # Ts (lambda/2pi)^2 / (2 S0)
    assert paper == pytest.approx(hand, rel=1e-12)
    assert 3.5e7 < paper < 4.5e7 and 3.5e10 < physics < 4.5e10
    assert 500 < physics / paper < 2000


@pytest.mark.parametrize("kwargs,match", [
    ({"mv": float("nan"), "wavelength_m": 5e-7, "frame_time_s": 0.1}, "mv"),
    ({"mv": 0.0, "wavelength_m": -1.0, "frame_time_s": 0.1}, "wavelength_m"),
    ({"mv": 0.0, "wavelength_m": 5e-7, "frame_time_s": 0.0}, "frame_time_s"),
])
def test_paper_1d_bad_input(kwargs, match):
    from wavedriver_sim.physics import paper_photometry as pp
    with pytest.raises(InputError, match=match):
        pp.photons_per_frame(**kwargs)
