"""Our analytic FPGA model: a design that does not fit the device has no latency, and the smallest
reuse factor that fits (hls4ml-valid per layer) is reported with its latency instead."""
from __future__ import annotations

import pytest

from wavedriver_control.controllers import fpga
from wavedriver_sim.errors import InputError

pytestmark = pytest.mark.unit

PAPER = fpga.PAPER_111["layers"]  # [111, 111, 111, 1]


def test_reuse_factor_one_does_not_fit_and_has_no_latency():
    e = fpga.estimate(PAPER, 16, 1)
    # 111*111 + 111*111 + 111*1 multiplications, one DSP48E2 each at 16 bits: 362 % of the XCU200.
    assert e.multiplications == e.multipliers == e.dsps == 24_753
    assert e.dsp_fraction == pytest.approx(24_753 / 6_840)
    assert not e.fits_dsps and e.fits_bram and not e.fits
    assert e.latency_cycles is None and e.latency_s is None
    # hls4ml's valid factors of a 111 x 111 layer are 1, 3, 37, ...; 3 needs 8,251 DSPs, 37 needs 669.
    assert e.fit_reuse_factor == 37 and e.fit_layer_reuse_factors == [37, 37, 37]
    assert e.fit_dsps == 2 * 12_321 // 37 + 111 // 37 == 669 <= fpga.XCU200["dsps"]
    # 3 layers x (R = 37 multiply cycles + ceil(log2 111) = 7 adder levels + 5 pipeline) = 147
    assert e.fit_latency_cycles == 147 and e.fit_latency_s == pytest.approx(1.47e-6)
    doc = e.to_dict()
    assert doc["latency_cycles"] is None and doc["fit_latency_cycles"] == 147


def test_fit_is_the_first_that_fits():
    assert fpga.estimate(PAPER, 16, 3).dsps == 8_251 and not fpga.estimate(PAPER, 16, 3).fits
    e = fpga.estimate(PAPER, 16, 37)
    assert e.fits and e.latency_cycles == 147 and e.fit_reuse_factor == 37 and e.fit_latency_cycles == 147
    assert fpga.min_reuse_to_fit(PAPER) == 37
    # Without hls4ml's rule any factor is allowed: ceil(12321/4) * 2 + ceil(111/4) = 6,190 <= 6,840.
    assert fpga.min_reuse_to_fit(PAPER, hls4ml_valid=False) == 4
    assert fpga.estimate(PAPER, 16, 1, hls4ml_valid=False).fit_dsps == 6_190


def test_streaming_gets_no_latency_either_when_it_does_not_fit():
    e = fpga.estimate(PAPER, 16, 1, style="stream")
    assert e.latency_cycles is None and e.fit_reuse_factor == 37
    assert e.fit_latency_cycles == 3 * (111 * 37 + 7 + 5)


def test_valid_reuse_factors_follow_hls4ml():
    assert [r for r in range(1, 111 * 111 + 1) if fpga.valid_reuse_factor(111, 111, r)] == [
        1, 3, 37, 111, 333, 4107, 12321]
    assert fpga.layer_reuse_factor(111, 111, 4) == 37
    assert fpga.layer_reuse_factor(111, 1, 4) == 37
    assert fpga.layer_reuse_factor(256, 256, 16) == 16
    assert fpga.layer_reuse_factor(111, 111, 4, hls4ml_valid=False) == 4


def test_a_small_network_fits_at_reuse_one():
    e = fpga.estimate([16, 32, 1], 16, 1)
    assert e.fits and e.latency_cycles is not None and e.fit_reuse_factor == 1
    assert e.fit_latency_cycles == e.latency_cycles and e.fit_dsps == e.dsps == 16 * 32 + 32


def test_narrow_products_go_to_luts():
    e = fpga.estimate(PAPER, 8, 1)  # below lut_mult_bits: no DSPs, so it fits (LUTs are not counted)
    assert e.dsps == 0 and e.fits and e.latency_cycles == 3 * (1 + 7 + 5)


def test_nothing_fits_a_tiny_device():
    tiny = {"luts": 1, "registers": 1, "dsps": 1, "bram36": 1}  # one DSP: [4, 4, 1] needs 2 at best
    e = fpga.estimate([4, 4, 1], 16, 1, device=tiny)
    assert not e.fits and e.latency_cycles is None
    assert e.fit_reuse_factor is None and e.fit_latency_cycles is None and e.fit_dsps is None
    assert fpga.min_reuse_to_fit([4, 4, 1], device=tiny) is None


@pytest.mark.parametrize("kw", [dict(layers=[5]), dict(reuse_factor=0), dict(style="x"), dict(width_bits=1)])
def test_bad_inputs(kw):
    args = dict(layers=PAPER) | kw
    with pytest.raises(InputError):
        fpga.estimate(**args)
