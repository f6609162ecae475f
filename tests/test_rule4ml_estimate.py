"""rule4ml predictions (optional extra ``fpga``): a clear error without it; with it, the paper's network.

The tests that run rule4ml skip when it is not importable (``make test`` installs the ``fpga`` extra; FPGA=0
leaves it out); importing it costs several seconds (TensorFlow, Keras, torch), each family about one more.
"""
from __future__ import annotations

import importlib.util

import pytest

from wavedriver_control.controllers import rule4ml_estimate as r4

pytestmark = pytest.mark.unit


def test_missing_rule4ml_names_the_extra(monkeypatch):
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "rule4ml" else real(name, *a))
    assert not r4.available()
    with pytest.raises(r4.Rule4mlUnavailable, match="optional extra 'fpga'") as info:
        r4.predict([4, 4, 1])
    assert isinstance(info.value, ImportError)
    with pytest.raises(r4.Rule4mlUnavailable, match="fpga"):
        r4.supported("v1-mlp")


def test_bad_family_is_refused_before_any_import():
    with pytest.raises(ValueError, match="family"):
        r4.supported("v3-xyz")
    with pytest.raises(ValueError, match="family"):
        r4.predict([4, 4, 1], families=["v1-mlp", "v3-xyz"])


@pytest.fixture(scope="module")
def rule4ml():
    return pytest.importorskip("rule4ml", reason="rule4ml is the optional extra 'fpga' (tools/install_fpga.sh)")


def test_boards_and_strategies(rule4ml):
    for family in r4.FAMILIES:
        s = r4.supported(family)
        assert "alveo-u200" in s["board"] and set(s["strategy"]) == {"latency", "resource"}
    assert r4.supported("v2-gnn")["hls4ml_version"] == ["0.8.1", "1.1.0"]
    assert r4.supported("v1-mlp")["hls4ml_version"] == []


def test_paper_network_v1_mlp(rule4ml):
    """The v1 MLP (rule4ml 0.1.x's predictor) on 111 inputs and four dense layers 111-111-111-1, Latency
    strategy: the paper's cycles, DSP and LUT shares within 5 %; its BRAM share is not reproduced (~0.3 %
    against 2.01 %).  Values seen with rule4ml 0.2.0, TensorFlow 2.22, Keras 3.16; same twice."""
    kw = dict(precision="ap_fixed<16,6>", board="alveo-u200", strategy="latency", reuse_factor=1, families=["v1-mlp"])
    first, = r4.predict(list(r4.PAPER_LAYERS_KERAS), **kw)
    again, = r4.predict(list(r4.PAPER_LAYERS_KERAS), **kw)
    for key in ("cycles", "bram_pct", "dsp_pct", "lut_pct", "dsp", "lut"):
        assert again[key] == pytest.approx(first[key], rel=1e-6), key
    paper = r4.PAPER_VALUES
    assert first["cycles"] == pytest.approx(paper["cycles"], rel=0.05)
    assert first["dsp_pct"] == pytest.approx(paper["dsp_pct"], rel=0.05)
    assert first["lut_pct"] == pytest.approx(paper["lut_pct"], rel=0.05)
    assert first["bram_pct"] < paper["bram_pct"] / 2
    assert first["dsp"] == pytest.approx(first["dsp_pct"] / 100 * 6840, rel=1e-3)
    assert first["interval"] is None  # the v1 MLPs have no INTERVAL predictor
    # The three-dense-layer reading (111-111-111-1) gives ~39 % DSP for the same model: far from the paper.
    three, = r4.predict(list(r4.PAPER_LAYERS), **kw)
    assert three["dsp_pct"] > 5 * paper["dsp_pct"]


def test_every_family_returns_plain_numbers(rule4ml):
    rows = r4.predict([16, 32, 1], strategy="resource", reuse_factor=4)
    assert [row["family"] for row in rows] == list(r4.FAMILIES)
    for row in rows:
        assert row["reuse_factor"] == 4 and row["board"] == "alveo-u200"
        for key in ("cycles", "bram", "bram_pct", "dsp", "dsp_pct", "ff", "ff_pct", "lut", "lut_pct"):
            assert isinstance(row[key], float), (row["family"], key)
    assert rows[2]["hls4ml_version"] == "1.1.0" and rows[0]["hls4ml_version"] is None


def test_unsupported_board_is_a_value_error(rule4ml):
    with pytest.raises(ValueError, match="board"):
        r4.predict([16, 32, 1], board="vu13p", families=["v2-gnn"])
