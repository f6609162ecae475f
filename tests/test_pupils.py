"""Pupil geometry, modal bases and the static WFE (wavedriver_wfs.sensors.pupils, static_wfe)."""
import numpy as np
import pytest

from wavedriver_sim.errors import InputError
from wavedriver_wfs.sensors.pupils import hex_segment_pitch, keystone_ring_radii, make_basis, make_pupil, segment_basis
from wavedriver_wfs.sensors.static_wfe import make_static_wfe

pytestmark = pytest.mark.unit


@pytest.mark.parametrize("name,n_seg", [("eac1", 37), ("eac3", 34)])
def test_segment_count_and_extent(name, n_seg):
    p = make_pupil(name, 48)
    counts = np.bincount(p.segment_map[p.inside], minlength=n_seg)
    assert p.n_segments == n_seg and counts.size == n_seg and counts.min() > 0
    r = np.hypot(p.grid.x, p.grid.y)[p.inside]
    assert r.max() <= 3.0 + 1e-9  # inside the 6 m circle
    assert p.pixels_per_pupil == 48


def test_eac1_area_matches_37_hexagons():
    p = make_pupil("eac1", 96)
    pitch = hex_segment_pitch(3)
    assert p.area == pytest.approx(37 * np.sqrt(3) / 2 * pitch**2, rel=0.02)


def test_eac3_obscuration_and_equal_keystones():
    p = make_pupil("eac3", 96)
    r = np.hypot(p.grid.x, p.grid.y)
    assert not np.any(p.inside & (r < 0.24 * 3.0 - 1e-9))
    assert p.inside[np.argmin(np.abs(r - 0.25 * 3.0))]
    counts = np.bincount(p.segment_map[p.inside])
    assert counts.max() / counts.min() < 1.15  # equal-area rings, pixelised
    edges = keystone_ring_radii()
    assert edges[0] == pytest.approx(0.24) and edges[-1] == pytest.approx(1.0)
    assert p.area == pytest.approx(np.pi * 9 * (1 - 0.24**2), rel=0.02)


def test_segment_basis_normalised_and_local():
    p = make_pupil("eac1", 32)
    b = segment_basis(p)
    assert b.n_modes == 111 and b.names[:3] == ("seg00_piston", "seg00_tip", "seg00_tilt")
    z = b.modes[:, p.inside]
    np.testing.assert_allclose(np.mean(z**2, axis=1), 1.0, rtol=1e-12)
    gram = z @ z.T / z.shape[1]
    np.testing.assert_allclose(gram[0:3, 0:3] - np.diag(np.diag(gram[0:3, 0:3])), 0.0, atol=1e-12)
    assert np.all(gram[0, 3:] == 0.0)  # segment 0 modes do not overlap other segments
    assert make_basis(make_pupil("eac3", 32), "segments").n_modes == 102


def test_zernike_tip_is_x_and_ttf():
    p = make_pupil("circular", 32)
    b = make_basis(p, "zernike:5")
    assert b.names == ("Z2", "Z3", "Z4", "Z5", "Z6")
    x = p.grid.x[p.inside]
    tip = b.modes[0, p.inside]
    assert abs(np.corrcoef(tip, x)[0, 1]) > 0.999
    np.testing.assert_allclose(np.mean(b.modes[:, p.inside] ** 2, axis=1), 1.0)
    np.testing.assert_allclose(make_basis(p, "ttf").modes, b.modes[:3])
    assert np.all(np.isfinite(make_basis(make_pupil("circular", 15), "zernike:15").modes))


@pytest.mark.parametrize("call,match", [
    (lambda: make_pupil("eac2"), "eac1, eac3, circular"),
    (lambda: make_pupil("eac1", 15), "too small for the 37 segments"),
    (lambda: make_pupil("eac3", 20), "too small for the 34 segments"),
    (lambda: make_basis(make_pupil("circular", 16), "zernike:0"), r"in \[1, "),
    (lambda: make_basis(make_pupil("circular", 16), "zernike:999"), r"in \[1, "),
    (lambda: make_basis(make_pupil("circular", 16), "zernike:x"), "integer"),
    (lambda: make_basis(make_pupil("circular", 16), "segments"), "no segments"),
    (lambda: make_basis(make_pupil("circular", 16), "hexapods"), "segments, zernike:N"),
])
def test_bad_input(call, match):
    with pytest.raises(InputError, match=match):
        call()


def test_static_wfe_rms_and_band():
    p = make_pupil("circular", 64)
    opd = make_static_wfe(p)
    inside = p.inside
    assert np.sqrt(np.mean(opd[inside] ** 2)) == pytest.approx(1e-9, rel=1e-12)
    assert abs(opd[inside].mean()) < 1e-21 and np.all(opd[~inside] == 0)
    # spatial content: power beyond ~10 cycles/pupil only from the pupil-edge truncation
    n = 512
    screen = np.zeros((n, n))
    ny, nx = p.grid.shape
    screen[:ny, :nx] = opd.reshape(ny, nx)
    power = np.abs(np.fft.fft2(screen)) ** 2
    k = np.hypot(*np.meshgrid(np.fft.fftfreq(n), np.fft.fftfreq(n))) * p.pixels_per_pupil  # cycles/pupil
    assert power[k > 14].sum() / power.sum() < 0.05
    # -2 power law: 1-5 cycles carry more power than 5-10 cycles (analytic ratio ln5/ln2 = 2.3)
    low = power[(k > 1) & (k <= 5)].sum()
    high = power[(k > 5) & (k <= 10)].sum()
    assert 1.3 < low / high < 4.0
    np.testing.assert_array_equal(opd, make_static_wfe(p))  # deterministic


@pytest.mark.parametrize("name,n_seg,shape", [("eac1", 37, "hexagon"), ("eac3", 34, "keystone")])
def test_pupil_and_bases_as_arrays(name, n_seg, shape):
    """What the AOT export reads (entry-point group wavedriver.pupils): images rows = y, columns = x; exact segment
    centres within a pixel of the pixels' centroids; the bases the graph's segment and tip/tilt/focus modes use."""
    from wavedriver_wfs.sensors.pupils import pupil_and_bases

    d = pupil_and_bases(name, 48)
    p = make_pupil(name, 48)
    mask = d["mask"]
    assert mask.shape == tuple(p.grid.shape) and mask.sum() == p.inside.sum() and d["segment_shape"] == shape
    np.testing.assert_array_equal(d["segment_modes"].reshape(3 * n_seg, -1), segment_basis(p).modes)
    np.testing.assert_array_equal(d["ttf_modes"].reshape(3, -1), make_basis(p, "ttf").modes)
    x = np.broadcast_to(np.arange(mask.shape[1]) * d["pixel_m"], mask.shape)
    assert np.corrcoef(d["ttf_modes"][0][mask], x[mask])[0, 1] > 0.999  # tip along the columns
    centres = d["segment_centres_m"]
    pixels = np.array([[p.grid.x[p.segment_map == k].mean(), p.grid.y[p.segment_map == k].mean()]
                       for k in range(n_seg)])
    assert centres.shape == (n_seg, 2) and np.abs(centres - pixels).max() < d["pixel_m"]
    assert (d["segment_size_m"] is None) == (shape != "hexagon")
    assert d["obscuration_m"] == pytest.approx(0.24 * 6.0 if name == "eac3" else 0.0)
