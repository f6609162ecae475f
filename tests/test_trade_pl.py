"""trade pl: presets, flux convention, Cramer-Rao floor per curve, convergence check and its exclusion of
ill-conditioned curves from the sigma_10 crossing (coarse BPM, a short taper, a few frames, the session's lantern
cache)."""
from __future__ import annotations

import json

import numpy as np
import pytest

from conftest import LANTERN_TEST_NUMERICS
from wavedriver_sim.errors import InputError
from wavedriver_sim.graph.params import validate
from wavedriver_wfs.lantern import FLUX_MODES, PRESETS, lantern_geometry, make_sensor
from wavedriver_wfs.lantern.transfer import BPMNumerics
from wavedriver_wfs.studies.noise import StudyConfig, pupil_photons
from wavedriver_wfs.studies.trade_pl import (
    PlTradeConfig,
    convergence_record,
    detected_ideal_limit,
    exclude_unconverged,
    linearised_sigma,
    run_study,
)

pytestmark = pytest.mark.unit

COARSE = BPMNumerics(**LANTERN_TEST_NUMERICS)
FINE = BPMNumerics(grid_size=160, pixel=0.96e-6, step=6e-6, absorber_width=8e-6)
SHORT = (("taper_length", 1.5e-3),)


def tiny_config(cache_dir, **kw) -> PlTradeConfig:
    base = dict(frames=32, mv_min=0.0, mv_max=8.0, mv_step=8.0, f_numbers=(5.0, 6.0), zwfs_sim_pixels=12,
                pl_pixels_per_pupil=16, cache_dir=cache_dir, numerics=COARSE, fine_numerics=FINE,
                lanterns=("few-mode",), lantern_overrides=SHORT)
    return PlTradeConfig(**(base | kw))


@pytest.fixture(scope="module")
def study(tmp_path_factory, lantern_cache):
    tmp = tmp_path_factory.mktemp("trade-pl")
    # the few-mode preset only: the literal one's 36-51 MM-end modes make every sensor build slow
    result = run_study(tiny_config(lantern_cache, flux="incident"), tmp / "out")
    return tmp, result


def test_study_reports_presets_flux_floor_and_convergence(study):
    tmp, result = study
    assert json.loads((tmp / "out" / "trade_pl.json").read_text()) == json.loads(json.dumps(result))
    assert (tmp / "out" / "trade_pl_sigma_n.png").stat().st_size > 0
    assert result["flux"] == "incident" and result["lanterns"] == ["few-mode"]
    assert result["lantern"]["preset"] == "few-mode"  # top-level keys as before: the first preset
    for key in ("comparison", "loop_rate", "loop_rate_optimal_f", "sweep", "most_sensitive_f_numbers"):
        assert key in result
    for preset in result["lanterns"]:
        info = result["presets"][preset]
        assert info["preset"] == preset and info["geometry"]["taper_length"] == 1.5e-3
        thr = info["throughput_optimum"]
        assert thr["f_number"] in (5.0, 6.0) and 0 < thr["port_throughput_mean"] < 1
        assert set(info["sensitivity_optimum"]) == {"pl-achromatic", "pl-dispersed"}
        conv = result["convergence"][preset]
        assert {"default_pm", "fine_pm", "rel_diff", "condition_number", "converged"} <= set(conv)
        assert conv["converged"] == (conv["rel_diff"] is not None and conv["rel_diff"] <= conv["tolerance"])
    for name, curve in result["sweep"].items():
        if name != "zwfs":
            assert curve["flux"] == "incident" and curve["lantern"]["preset"] == name.split("/")[0]
        for p in curve["points"]:
            assert len(p["per_mode_pm"]) == 3
            assert p["sigma_n_total_pm"] == pytest.approx(np.sqrt(np.sum(np.square(p["per_mode_pm"]))), rel=1e-6)
            assert p["ratio_to_ideal"] == pytest.approx(p["sigma_n_pm"] / p["ideal_limit_pm"])
            assert len(p["ideal_limit_per_mode_pm"]) == 3 and p["ideal_limit_pm"] > 0
        # a curve is in the sigma_10 crossing unless it is listed as excluded, with the reason
        assert (curve["mv_at_sigma10"] is None) == bool(curve.get("excluded_from_crossing"))


def test_unconverged_or_unsensed_achromatic_curves_are_out_of_the_crossing(study):
    _, result = study
    for preset in result["lanterns"]:
        conv = result["presets"][preset]["convergence"]
        for name, curve in result["sweep"].items():
            if not name.startswith(f"{preset}/pl-achromatic"):
                continue
            check = conv["by_f_number"][f"f{curve['f_number']:g}"]
            left_out = not check["converged"] or curve["modes_sensed"] < 3
            assert (curve["mv_at_sigma10"] is None) == left_out
            assert (name in result["presets"][preset]["excluded_from_crossing"]) == (not check["converged"])


def test_ill_conditioned_path_excludes_the_curve():
    good, bad = ({"sigma_n_pm": 100.0, "per_mode_pm": [100.0] * 3, "condition_number": c} for c in (2.0, 40.0))
    ok = convergence_record(good, {**good, "sigma_n_pm": 105.0}, 0.10)
    ill = convergence_record(bad, {**bad, "sigma_n_pm": 160.0}, 0.10)
    assert ok["converged"] and ok["rel_diff"] == pytest.approx(5 / 105)
    assert not ill["converged"] and ill["condition_number"] == 40.0
    unsensed = convergence_record({**bad, "sigma_n_pm": None}, bad, 0.10)
    assert unsensed["rel_diff"] is None and not unsensed["converged"]

    def curve():
        return {"f_number": 5.656, "mv_at_sigma10": 4.2, "mv_at_sigma10_total": 3.9}

    for check, excluded in ((ok, False), (ill, True)):
        sweep = {"lit/pl-achromatic": curve(), "lit/pl-dispersed": curve(), "other/pl-achromatic": curve()}
        record = {**check, "mv": 9.0, "by_f_number": {"f5.656": {**check, "mv": 9.0}}}
        names = exclude_unconverged(sweep, "lit", record)
        assert names == (["lit/pl-achromatic"] if excluded else [])
        assert (sweep["lit/pl-achromatic"]["mv_at_sigma10"] is None) == excluded
        assert sweep["lit/pl-dispersed"]["mv_at_sigma10"] == 4.2 and sweep["other/pl-achromatic"]["mv_at_sigma10"]
        if excluded:
            assert "condition number 40" in sweep["lit/pl-achromatic"]["excluded_from_crossing"]
            assert sweep["lit/pl-achromatic"]["mv_at_sigma10_excluded"] == 4.2


def test_lantern_noise_sits_above_its_cramer_rao_floor(lantern_cache):
    """Detected flux: a passive, lossy optical system cannot beat the floor (ideal_limit.py); the paper's
    incident rescaling is not such a system, so it is not tested against it."""
    s = make_sensor("pl-dispersed", geometry=lantern_geometry("paper-literal", taper_length=1.5e-3),
                    numerics=COARSE, cache_dir=lantern_cache, pixels_per_pupil=16)
    study = StudyConfig(frames=32)
    photons = pupil_photons(s, 5.0, study)
    floor = detected_ideal_limit(s, photons, study)
    sigma = linearised_sigma(s, 5.0, 32)
    assert sigma["modes_sensed"] == 3
    assert sigma["sigma_n_pm"] > floor["ideal_limit_pm"]
    assert np.all(np.array(sigma["per_mode_pm"]) > np.array(floor["ideal_limit_per_mode_pm"]))
    detected = photons * s.reference_image.sum()
    assert floor["detected_photons_per_frame"] == pytest.approx(detected)


def test_trade_flags_select_presets_and_flux():
    import argparse

    from wavedriver_wfs.cli.trade_pl import add_arguments, config_from_args

    parser = argparse.ArgumentParser()
    add_arguments(parser)
    assert config_from_args(parser.parse_args(["--out", "x"])).lanterns == PRESETS
    one = config_from_args(parser.parse_args(["--out", "x", "--lantern", "few-mode", "--flux", "incident",
                                              "--mm-diameter-um", "5.5", "--fine-bpm-step-um", "0.5"]))
    assert one.lanterns == ("few-mode",) and one.flux == "incident"
    assert one.geometry("few-mode").multimode_radius == pytest.approx(2.75e-6)
    assert one.fine.step == 0.5e-6 and one.fine.pixel == pytest.approx(one.numerics.pixel / 2)
    for flags, flag in ((["--lantern", "bogus"], "--lantern"), (["--taper-factor", "0.5"], "--taper-factor"),
                        (["--f-number", "-1"], "--f-number")):
        with pytest.raises(InputError, match=flag):
            config_from_args(parser.parse_args(["--out", "x", *flags]))


def test_pl_wfs_node_declares_lantern_parameters():
    from wavedriver_wfs.nodes.pl_wfs import TABLE, PlWfsNode

    table = {p.name: p for p in TABLE}
    assert table["lantern"].choices == PRESETS and table["flux"].choices == FLUX_MODES
    assert table["f_number"].min > 0 and table["f_number"].default == pytest.approx(5.656)
    assert not {"lantern", "f_number", "flux"} & set(PlWfsNode.RUNTIME)  # start-up, read-only
    values = validate(TABLE, {"lantern": "few-mode", "f_number": 7.0, "flux": "incident"}, "pl_wfs")
    assert (values["lantern"], values["f_number"], values["flux"]) == ("few-mode", 7.0, "incident")
    for bad, word in (({"lantern": "bogus"}, "pl_wfs.lantern"), ({"f_number": 0.0}, "pl_wfs.f_number"),
                      ({"flux": "paper"}, "pl_wfs.flux")):
        with pytest.raises(InputError, match=word):
            validate(TABLE, bad, "pl_wfs")


def test_the_loop_limit_from_the_white_noise_level_is_unbiased_where_the_cumulative_crossing_is_not():
    """At the mV 9 noise (310 pm per mode, 6000 frames of 0.1 s, 3 modes) the band where white noise reaches
    sigma_10 is (10 pm / 310 pm)^2 x 5 Hz.  The fitted level gives it within 2 % (median of 60 series); the
    crossing of one periodogram's cumulative integral from 1/600 Hz falls a few bins in, and comes out biased
    high by tens of percent: why the report uses the level."""
    from wavedriver_sim.physics.conventions import BAND_MIN_HZ, SIGMA_10_M
    from wavedriver_sim.physics.psd import mode_average, one_sided_psd
    from wavedriver_wfs.studies.trade_pl import integrated_noise_limit, white_noise_level

    sigma, dt = 310e-12, 0.1
    truth = (SIGMA_10_M / sigma) ** 2 * 0.5 / dt
    rng = np.random.default_rng(7)
    level, crossing = [], []
    for _ in range(60):
        f, psd = one_sided_psd(rng.standard_normal((6000, 3)) * sigma, dt)
        mean = mode_average(psd)
        level.append(SIGMA_10_M**2 / white_noise_level(f, mean, BAND_MIN_HZ))
        crossing.append(integrated_noise_limit(f, mean, SIGMA_10_M, BAND_MIN_HZ))
    assert np.median(level) == pytest.approx(truth, rel=0.02)
    assert np.percentile(level, 16) > 0.95 * truth and np.percentile(level, 84) < 1.05 * truth
    assert np.median(crossing) > 1.2 * truth


def test_the_3px_zwfs_gap_comes_from_coarse_optics():
    """The 3 px ZWFS detector fixed, its photon-noise sigma_n at mV 3 settles once the optics are simulated on
    24 px or more (within 3 %), and only a coarse optical grid (6 px) raises it toward the paper's ~22 pm."""
    from wavedriver_wfs.studies.trade_pl import PlTradeConfig, zwfs_sampling_scan

    rows = {r["sim_pixels_per_pupil"]: r for r in zwfs_sampling_scan(PlTradeConfig(frames=1000), (6, 24, 48))}
    assert rows[24]["sigma_n_pm"] == pytest.approx(rows[48]["sigma_n_pm"], rel=0.03)
    assert rows[6]["sigma_n_pm"] > 1.15 * rows[48]["sigma_n_pm"]
    assert rows[6]["mv_at_sigma10"] < rows[48]["mv_at_sigma10"] - 0.3


def test_paper_statements_are_recomputed_from_the_study_numbers(study):
    """Each preset's verdict on the paper's lantern statements follows from the numbers the JSON carries."""
    from wavedriver_wfs.studies.reproduce_rows import _headline_row

    _, result = study
    for preset in result["lanterns"]:
        info = result["presets"][preset]
        st = info["paper_statements"]
        scan = info["checks"]["f_number_scan"]
        mean = np.asarray(scan["port_throughput"]).mean(axis=1)
        at = np.interp(result["f_number"], scan["f_numbers"], mean)
        assert st["throughput_optimum"]["throughput_at_f_number"] == pytest.approx(at)
        assert st["throughput_optimum"]["satisfied"] == bool(at >= 0.98 * mean.max())
        guided = [r["guided_modes"] for r in info["checks"]["multimode_end"].values()]
        assert st["mode_count"]["satisfied"] == all(n == 4 for n in guided)
        sensed = [k for k, r in info["achromatic_spread"]["by_wavelength_nm"].items() if r["modes_sensed"] == 3]
        assert st["senses_tip_tilt_focus"]["wavelengths_sensing_all_three_nm"] == sensed
        if "545.00" not in sensed:
            assert not st["senses_tip_tilt_focus"]["satisfied"]
        assert st["single_mode_ports"]["satisfied"] == all(r["V"] < 2.405 for r in info["checks"]["single_mode"])
    # the report's row: a statement that fails is named, and the row agrees only when all hold
    doc = {"presets": {"paper-literal": result["presets"][result["lanterns"][0]]}}
    row = _headline_row(doc, "cmd")
    held = all(v["satisfied"] for v in doc["presets"]["paper-literal"]["paper_statements"].values())
    assert row.agrees == held and (row.ours == "all (paper-literal)") == held
    assert row.reason.count(" NO (") == sum(not v["satisfied"] for v in doc["presets"]["paper-literal"]
                                             ["paper_statements"].values())
