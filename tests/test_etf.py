"""Measured error transfer functions (wavedriver_sim.bag.etf) against the loop model wavedriver_control registers
(entry-point group wavedriver.loop_models): a simulated leaky-integrator loop (model/loop_sim.py), directly and
through a bag; the analysis without a model provider; the model's forms against the budget's."""
from __future__ import annotations

import json

import numpy as np
import pytest

from loop_bags import loop_bag, simulated_loop
from wavedriver_sim.bag import etf as etf_mod
from wavedriver_sim.bag.analysis import analyse, bag_topics, summary
from wavedriver_sim.bag.read import read_bag
from wavedriver_sim.physics.psd import one_sided_psd

pytestmark = pytest.mark.unit


@pytest.fixture(scope="module")
def loop():
    return simulated_loop(n_modes=20, n_frames=6000, gain=0.6, leak=0.99, noise_pm=0.3)


def _etf(loop, model, noise: bool = True):
    dt = 1.0 / loop.rate_hz
    f, pc = one_sided_psd(loop.residual, dt)
    _, po = one_sided_psd(loop.disturbance, dt)
    controller = etf_mod.Controller("simulated", loop.rate_hz, loop.latency_s, loop.gain, loop.leak)
    f_min, f_max = 1.0 / (loop.residual.shape[0] * dt), 0.5 / dt
    noise_psd = (0.3e-12) ** 2 * 2 * dt if noise else None  # white noise of 0.3 pm per frame, one-sided
    return etf_mod.measure_etf("sim", "all", "simulated loop", f, pc.mean(axis=1), po.mean(axis=1), f_min, f_max,
                               sample_rate_hz=loop.rate_hz, n_modes=loop.residual.shape[1], closed_label="residual",
                               open_label="disturbance", closed_series=20, open_series=20, controller=controller,
                               form="sampled", model=model, noise_psd=noise_psd,
                               series=(loop.residual, loop.disturbance, loop.measurement, loop.noise))


def test_the_control_package_registers_its_loop_model():
    model = etf_mod.loop_model([])
    assert model is not None and model.entry_point == "integrator = wavedriver_control.model.etf:integrator_etf"


def test_measured_etf_of_a_simulated_integrator_loop_matches_the_model_within_its_band(loop):
    e = _etf(loop, etf_mod.loop_model([]))
    assert e.measured.f.size >= 25
    assert e.within_band == 1.0, e.outside_band_hz  # every bin: the model as measured inside the 90 % band
    lo, hi = e.measured_bandwidth_band_hz
    assert lo is not None and hi is not None and lo <= e.model_bandwidth_hz <= hi
    assert e.measured_bandwidth_hz == pytest.approx(e.model_bandwidth_hz, rel=0.1)
    (f_m, r_m), (f_b, r_b) = e.measured_peak, e.model_binned_peak
    assert f_m == f_b and 10 * np.log10(r_m) == pytest.approx(10 * np.log10(r_b), abs=0.5)
    # the simulation is the model's loop exactly: the time-domain check has nothing left
    assert e.time_domain["loop_mismatch"] < 1e-10 and e.time_domain["photon_noise_only_mismatch"] < 1e-10


def test_a_wrong_model_is_outside_the_band(loop):
    """The check can fail: the same measurement against a loop of twice the gain leaves most bins outside."""
    right = etf_mod.loop_model([])
    wrong = etf_mod.LoopModel("wrong", lambda rate, tau, g, lk, f: right.function(rate, tau, 2 * g, lk, f))
    e = _etf(loop, wrong)
    assert e.within_band < 0.5 and e.time_domain["loop_mismatch"] > 0.1


def test_the_etf_through_a_bag_uses_the_recorded_gain_leak_and_latency(tmp_path):
    sim = simulated_loop(n_frames=3000, gain=0.5, leak=0.995)
    loop_bag(tmp_path / "bag", sim)
    topics = bag_topics(tmp_path / "bag")
    assert topics.hbdm_telemetry == "/hbdm/telemetry"
    result = analyse(read_bag(tmp_path / "bag", topics.names()), topics=topics)
    assert set(result.etfs) == {"hbdm/segment", "hbdm/ttf"}
    for e in result.etfs.values():
        c = e.controller
        assert (c.rate_hz, c.latency_s, c.gain, c.leak) == (100.0, 1.5e-3, 0.5, 0.995) and e.form == "sampled"
        assert e.within_band == 1.0 and e.time_domain["loop_mismatch"] < 1e-10
    assert "segment" in result.etfs["hbdm/segment"].group and result.etfs["hbdm/segment"].n_modes == 5  # piston out
    doc = json.loads(json.dumps(summary(result, "bag")))
    seg = doc["etf"]["hbdm/segment"]
    for side in ("measured", "modelled"):  # both curves and both bandwidths in the JSON
        assert len(seg[side]["f_hz"]) == len(seg[side]["ratio"]) > 10 and seg[side]["bandwidth_hz"] > 1.0
    assert len(seg["modelled"]["binned_ratio"]) == len(seg["measured"]["ratio"])
    assert doc["architecture"]["loop_model"].startswith("integrator = ")
    lean = summary(result, "bag", etf_curves=False)["etf"]["hbdm/segment"]
    assert lean["measured"]["ratio"] is None and lean["measured"]["bandwidth_hz"] == seg["measured"]["bandwidth_hz"]


def test_without_a_loop_model_the_etfs_are_measured_only(tmp_path, monkeypatch):
    loop_bag(tmp_path / "bag", simulated_loop(n_frames=1000))
    monkeypatch.setattr(etf_mod.importlib.metadata, "entry_points", lambda group: [])
    result = analyse(read_bag(tmp_path / "bag"))
    e = result.etfs["hbdm/segment"]
    assert e.model is None and e.model_binned is None and e.measured.ratio.size > 5
    assert e.measured_bandwidth_hz is not None and e.controller is not None  # the loop is still described
    assert any("no loop model installed" in n and "wavedriver.loop_models" in n for n in result.notes)
    assert summary(result)["etf"]["hbdm/segment"]["modelled"] is None
    assert result.architecture["loop_model"] == "none installed"
    from wavedriver_sim.bag.figures import etf_figure

    etf_figure([e], "hbdm")  # the figure is drawn without the model


def test_model_forms_agree_with_the_budget():
    """sampled = python-control's exact discrete loop of budget.discrete_loop; continuous = budget.rejection_tf;
    the filters' responses = the sampled forms."""
    from scipy import signal

    from wavedriver_control.model.budget import discrete_loop, rejection_tf
    from wavedriver_control.model.etf import integrator_etf

    f = np.logspace(-2, np.log10(49.9), 40)
    for tau in (1.5e-3, 0.0, 0.025):
        out = integrator_etf(100.0, tau, 1.134, 0.9862, f)
        loop = discrete_loop(0.01, tau, 1.134, 0.9862)
        L = np.array([complex(loop(np.exp(2j * np.pi * fi * 0.01))) for fi in f])
        np.testing.assert_allclose(out["sampled"], 1 / np.abs(1 + L) ** 2, rtol=1e-10)
        np.testing.assert_allclose(out["noise"], np.abs(L / (1 + L)) ** 2, rtol=1e-10)
        np.testing.assert_allclose(out["continuous"], np.abs(rejection_tf(f, 0.01, tau, 1.134, 0.9862)) ** 2,
                                   rtol=1e-12)
        for name, expected in (("rejection", 1 / (1 + L)), ("noise", L / (1 + L))):
            _, h = signal.freqz(*out["filters"][name], worN=f, fs=100.0)
            np.testing.assert_allclose(h, expected, rtol=1e-9, atol=1e-12)


def test_integrator_fit_tells_the_input_apart():
    rng = np.random.default_rng(0)
    x, y = rng.standard_normal((2, 200, 3))
    c = np.zeros_like(x)
    for k in range(1, 200):
        c[k] = 0.9 * c[k - 1] + 0.5 * x[k]
    assert etf_mod.integrator_fit(c, x, 0.5, 0.9) < 1e-12 < 0.1 < etf_mod.integrator_fit(c, y, 0.5, 0.9)
    assert etf_mod.integrator_fit(np.zeros((5, 2)), x[:5, :2], 0.5, 0.9) == float("inf")
