"""LGS spacecraft geometry (analytic and exact-path checks) and relative-motion model."""
import numpy as np
import pytest

from wavedriver_sim.errors import InputError
from wavedriver_sim.physics import spacecraft as sc

pytestmark = pytest.mark.unit

D = 6.0


def test_quarter_wave_range_and_static_focus():
    r0 = sc.quarter_wave_range(D, 500e-9)
    assert r0 == pytest.approx(3.6e7)  # 36 000 km
    # sag D^2/(8 R0) = lambda/4 PV, i.e. lambda / (8 sqrt 3) rms on Z4
    assert sc.focus_from_range(r0, D) == pytest.approx(500e-9 / (8 * np.sqrt(3)))


def test_focus_sign_and_scale():
    r0 = 3.6e7
    assert sc.focus_from_range(r0, D) > 0
    assert sc.focus_from_range(2 * r0, D) == pytest.approx(sc.focus_from_range(r0, D) / 2)
    # moving away lowers focus; exact difference and its linearisation
    assert sc.focus_change(r0 + 1e3, r0, D) < 0
    assert sc.focus_change(2 * r0, r0, D) == pytest.approx(sc.focus_from_range(2 * r0, D) - sc.focus_from_range(r0, D))
    assert sc.focus_change(r0 + 1.0, r0, D) == pytest.approx(-D**2 / (16 * np.sqrt(3) * r0**2), rel=1e-6)


def test_geometry_against_exact_path_difference():
    """Least-squares Zernike fit of the exact spherical-wave path over a sampled pupil."""
    r, s = 1.0e3, np.array([0.3, -0.2])
    n = 201
    x = np.linspace(-D / 2, D / 2, n)
    xx, yy = np.meshgrid(x, x)
    inside = xx**2 + yy**2 <= (D / 2) ** 2
    px, py = xx[inside], yy[inside]
    w = np.sqrt(r**2 + (px - s[0]) ** 2 + (py - s[1]) ** 2) - np.sqrt(r**2 + s @ s)
    rho, phi = np.hypot(px, py) / (D / 2), np.arctan2(py, px)
    basis = np.stack([np.ones_like(rho), 2 * rho * np.cos(phi), 2 * rho * np.sin(phi),
                      np.sqrt(3) * (2 * rho**2 - 1)], axis=1)
    coef, *_ = np.linalg.lstsq(basis, w, rcond=None)
    np.testing.assert_allclose(coef[1:3], sc.tip_tilt_from_offset(s, r, D), rtol=2e-3)
    assert coef[3] == pytest.approx(sc.focus_from_range(r, D), rel=2e-3)
    # tilt = angle * D/4
    assert sc.tip_tilt_from_offset([1.0, 0.0], 3.6e7, D)[0] == pytest.approx(-(1 / 3.6e7) * D / 4)


def test_zero_drift_gives_zero_tip_tilt_and_unit_flux():
    cfg = sc.FormationConfig(accel_max_m_s2=0.0, burn_dv_error_m_s=0.0, pointing_jitter_rad=0.0)
    out = sc.simulate_formation(1800.0, 1.0, cfg, rng=np.random.default_rng(0))
    np.testing.assert_array_equal(out["zernike_m"], 0.0)
    np.testing.assert_array_equal(out["offset_m"], 0.0)
    np.testing.assert_allclose(out["flux_factor"], 1.0)
    np.testing.assert_allclose(out["range_m"], 3.6e7)


def test_seeded_and_independent_of_step_size():
    cfg = sc.FormationConfig()
    a = sc.LGSFormation(cfg, np.random.default_rng(5))
    b = sc.LGSFormation(cfg, np.random.default_rng(5))
    for _ in range(1300):
        sa = a.step(1.0)
    for _ in range(2600):
        sb = b.step(0.5)
    assert sa.t_s == sb.t_s == 1300.0
    assert sa.n_burns == sb.n_burns == 2
    np.testing.assert_allclose(sa.offset_m, sb.offset_m, rtol=1e-9, atol=1e-15)
    c = sc.simulate_formation(100.0, 1.0, cfg, rng=np.random.default_rng(5))
    d = sc.simulate_formation(100.0, 1.0, cfg, rng=np.random.default_rng(5))
    np.testing.assert_array_equal(c["zernike_m"], d["zernike_m"])


def test_motion_stays_in_control_box_and_matches_geometry():
    cfg = sc.FormationConfig(box_half_width_m=1e-3, range_box_half_width_m=1e-3, accel_max_m_s2=1e-6,
                             burn_period_s=300.0)
    model = sc.LGSFormation(cfg, np.random.default_rng(1))
    worst = 0.0
    for _ in range(3600):
        s = model.step(1.0)
        worst = max(worst, np.abs(s.offset_m).max())
        # the wavefront terms follow the geometry of the current offset
        np.testing.assert_allclose(s.zernike_m[:2], sc.tip_tilt_from_offset(s.offset_m[:2], s.range_m, D))
        half = cfg.laser_divergence_full_rad / 2
        expected_flux = (3.6e7 / s.range_m) ** 2 * np.exp(-2 * (s.pointing_error_rad @ s.pointing_error_rad) / half**2)
        assert s.flux_factor == pytest.approx(expected_flux, rel=1e-9)
    assert s.n_burns > 3600 / 300  # the box guard added burns to the 12 scheduled ones
    # a guard burn comes at the end of the 1 s step that crossed the edge: small overshoot only
    assert worst < 1.5e-3


@pytest.mark.parametrize("call,name", [
    (lambda: sc.LGSFormation(sc.FormationConfig(), np.random.default_rng(0)).step(0.0), "dt"),
    (lambda: sc.LGSFormation(sc.FormationConfig(), np.random.default_rng(0)).step(-1.0), "dt"),
    (lambda: sc.FormationConfig(accel_max_m_s2=-1.0), "accel_max_m_s2"),
    (lambda: sc.FormationConfig(burn_period_s=0.0), "burn_period_s"),
    (lambda: sc.FormationConfig(range_m=10.0), "range_m"),
    (lambda: sc.simulate_formation(0.0, 1.0, rng=np.random.default_rng(0)), "duration_s"),
    (lambda: sc.focus_from_range(0.0, D), "range_m"),
])
def test_bad_input(call, name):
    with pytest.raises(InputError, match=name):
        call()
