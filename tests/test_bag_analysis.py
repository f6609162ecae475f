"""Bag analysis on synthetic bags written with the project's bag writer (no ROS runtime).

Known content: white residuals (reference: the series' own sample rms), a realisation-normalised
power-law disturbance (reference: the requested rms), sinusoids on exact frequency bins for the PL
noise (reference: sum of A^2/2), and corrupt/truncated bags.
"""
from __future__ import annotations

import json
import shutil
from dataclasses import replace

import numpy as np
import pytest
import yaml

from conftest import write_bag
from wavedriver_sim.bag import read as bag_io
from wavedriver_sim.bag.analysis import analyse, analysis_band, summary
from wavedriver_sim.cli.main import main as cli_main
from wavedriver_sim.graph.messages import typestore
from wavedriver_sim.physics.disturbances import generate_modal_series

pytestmark = pytest.mark.unit

N_SEG, BASE, M1, PL = 6, 100.0, 10.0, 5.0
N = 4000  # base frames: 40 s
SCENARIO = {"seed": 3, "duration_s": N / BASE, "n_segment_modes": N_SEG, "base_rate_hz": BASE,
            "m1_rate_hz": M1, "pl_rate_hz": PL, "hbdm": True}
W = "wavedriver_msgs/msg/"


def _header(store, t_ns: int):
    Time = store.types["builtin_interfaces/msg/Time"]
    return store.types["std_msgs/msg/Header"](stamp=Time(sec=t_ns // 10**9, nanosec=t_ns % 10**9), frame_id="pupil")


def synthetic_bag(path, streams: dict, scenario: dict | None, *, shuffle_seed=None, scenario_in_metadata=True,
                  custom: dict | None = None):
    """streams: topic -> (msgtype, rate_hz, values (n, m) [, noiseless (n, m)]).  shuffle_seed: write
    each stream's frames in a random order (bag timestamps follow write order, not frame order).
    custom: more custom_data entries of the bag."""
    store = typestore()
    types, messages, custom = {}, [], dict(custom or {})
    if scenario is not None:
        text = json.dumps(scenario)
        if scenario_in_metadata:
            custom[bag_io.SCENARIO_KEY] = text
        stype = types["/scenario"] = "wavedriver_msgs/msg/Scenario"
        messages.append(("/scenario", 0, store.serialize_cdr(store.types[stype](
            header=_header(store, 0), name="test", parameters_json=text), stype)))
    events = []
    for topic, (msgtype, rate, values, *rest) in streams.items():
        types[topic] = msgtype
        n = values.shape[0]
        frames = np.arange(n) if shuffle_seed is None else np.random.default_rng(shuffle_seed).permutation(n)
        events += [((i + 1) / rate, topic, int(k)) for i, k in enumerate(frames)]
    for i, (_, topic, k) in enumerate(sorted(events)):  # interleaved in time, as a recorder writes
        msgtype, rate, values, *rest = streams[topic]
        header = _header(store, int(round((k + 1) * 1e9 / rate)))
        if msgtype == W + "WfsMeasurement":
            msg = store.types[msgtype](header=header, sensor_id=topic, wfs_type="linear", frame=k,
                                       basis="b", first_mode=0, coefficients=values[k],
                                       noiseless_coefficients=rest[0][k] if rest else np.zeros(0),
                                       photons_per_frame=1e6, exposure_time=1 / rate, photon_noise=True)
        else:
            msg = store.types[msgtype](header=header, frame=k, basis="b", first_mode=0, coefficients=values[k])
        messages.append((topic, i * 1000 + 1, store.serialize_cdr(msg, msgtype)))
    write_bag(path, types, messages, custom=custom)


def sines(n: int, bins, amps_m, n_modes: int) -> np.ndarray:
    """Sinusoids on exact FFT bins (cycles per record) with amplitudes amps_m, same on every mode with a phase shift."""
    j = np.arange(n)[:, None]
    out = np.zeros((n, n_modes))
    for b, a in zip(bins, amps_m):
        out += a * np.sin(2 * np.pi * b * j / n + np.arange(n_modes)[None, :])
    return out


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory):
    rng = np.random.default_rng(11)
    n_m = N_SEG + 3
    dist = generate_modal_series(n_m, N, 1 / BASE, 100e-12, 2.0, -2.0, rng=rng)
    sig = np.r_[np.full(N_SEG, 8e-12), np.full(3, 20e-12)]
    res = rng.standard_normal((N, n_m)) * sig
    m1_err = rng.standard_normal((int(N * M1 / BASE), N_SEG)) * 5e-12
    lgs_noise = rng.standard_normal((N, n_m)) * 3e-12
    n_pl = int(N * PL / BASE)
    pl_clean = rng.standard_normal((n_pl, 3)) * 50e-12
    pl_noise = sines(n_pl, (5, 17, 31), (6e-12, 8e-12, 4e-12), 3)
    streams = {
        "/telescope/disturbance": (W + "ModalCoefficients", BASE, dist),
        "/telescope/residual": (W + "ModalCoefficients", BASE, res),
        "/telescope/m1_error": (W + "ModalCoefficients", M1, m1_err),
        "/lgs_wfs/measurement": (W + "WfsMeasurement", BASE, res + lgs_noise, res),
        "/pl_wfs/measurement": (W + "WfsMeasurement", PL, pl_clean + pl_noise, pl_clean),
    }
    path = tmp_path_factory.mktemp("bags") / "synthetic"
    synthetic_bag(path, streams, SCENARIO, shuffle_seed=5)  # frames out of order
    return path, dict(dist=dist, res=res, m1_err=m1_err, lgs_noise=lgs_noise, pl_noise=pl_noise)


def test_the_topic_table_comes_from_the_manifest_recorded_in_the_bag(synthetic, tmp_path):
    """A graph run from a manifest of the user's (``launch --manifest``) whose residual and disturbance topics
    have other names: the analysis finds them through the roles of the manifest the recorder kept."""
    from wavedriver_sim.bag.analysis import bag_topics
    from wavedriver_sim.bag.read import MANIFEST_KEY
    from wavedriver_sim.graph import manifest

    graph = yaml.safe_load(manifest.default_path().read_text())
    renamed = {"telescope/residual": "science/residual", "telescope/disturbance": "science/disturbance"}
    graph["topics"] = {renamed.get(k, k): v for k, v in graph["topics"].items()}
    _, d = synthetic
    streams = {"/science/disturbance": (W + "ModalCoefficients", BASE, d["dist"]),
               "/science/residual": (W + "ModalCoefficients", BASE, d["res"]),
               "/telescope/residual": (W + "ModalCoefficients", BASE, 100 * d["res"])}  # not the run's residual
    synthetic_bag(tmp_path / "user", streams, SCENARIO, custom={MANIFEST_KEY: yaml.safe_dump(graph)})
    topics = bag_topics(tmp_path / "user")
    assert (topics.closed_loop, topics.open_loop) == ("/science/residual", "/science/disturbance")
    hb = analyse(bag_io.read_bag(tmp_path / "user", topics.names()), topics=topics).loops["hbdm"]
    assert hb.closed_topic == "/science/residual"
    assert hb.closed_wfe == pytest.approx(rms_per_mode(d["res"]), rel=0.03)


def rms_per_mode(x):
    """sqrt(mean over modes of each mode's variance): the independent reference for a white series."""
    return float(np.sqrt(np.mean(np.var(x, axis=0))))


def test_integrated_figures_match_input(synthetic):
    path, d = synthetic
    bag = bag_io.read_bag(path)
    assert bag.scenario == SCENARIO
    assert np.array_equal(bag.streams["/telescope/residual"].frame, np.arange(N))  # sorted by frame index
    a = analyse(bag)
    hb = a.loops["hbdm"]
    assert hb.band.f_min == pytest.approx(1 / 40.0) and hb.band.f_max == pytest.approx(50.0)
    assert any("shorter than 10 min" in n for n in hb.notes)
    # white closed loop: per-group sample rms within 3 %
    assert hb.groups["segment"].closed_wfe == pytest.approx(rms_per_mode(d["res"][:, :N_SEG]), rel=0.03)
    assert hb.groups["ttf"].closed_wfe == pytest.approx(rms_per_mode(d["res"][:, N_SEG:]), rel=0.03)
    assert hb.closed_wfe == pytest.approx(rms_per_mode(d["res"]), rel=0.03)
    assert hb.groups["all"].closed_wfe_total == pytest.approx(np.sqrt(np.sum(np.var(d["res"], axis=0))), rel=0.03)
    # power-law open loop, 100 pm per mode over the band by construction
    assert hb.open_wfe == pytest.approx(100e-12, rel=0.05)
    assert not hb.meets_sigma10  # ~13 pm
    # M1 loop: closed white 5 pm at 10 Hz; open = disturbance segment modes averaged over 10 frames
    m1 = a.loops["m1_metrology"]
    assert m1.rate_hz == M1 and m1.band.f_max == pytest.approx(5.0) and m1.n_frames == N // 10
    assert m1.closed_wfe == pytest.approx(rms_per_mode(d["m1_err"]), rel=0.05)
    block = d["dist"][:, :N_SEG].reshape(-1, 10, N_SEG).mean(axis=1)
    assert m1.open_wfe == pytest.approx(rms_per_mode(block), rel=0.05)
    assert m1.open_wfe < 0.99 * hb.groups["segment"].open_wfe  # averaging removes the > 5 Hz power
    assert m1.meets_sigma10
    # sigma_n: LGS white 3 pm; PL sinusoids on exact bins: sigma^2 = sum A^2/2 (per mode)
    assert a.sensors["lgs_wfs"].sigma_n == pytest.approx(rms_per_mode(d["lgs_noise"]), rel=0.03)
    pl_exact = np.sqrt((6**2 + 8**2 + 4**2) / 2) * 1e-12
    assert a.sensors["pl_wfs"].sigma_n == pytest.approx(pl_exact, rel=1e-6)
    assert a.sensors["pl_wfs"].sigma_n_total == pytest.approx(pl_exact * np.sqrt(3), rel=1e-6)
    assert hb.sigma_n == a.sensors["lgs_wfs"].sigma_n
    assert hb.groups["ttf"].sigma_n == pytest.approx(pl_exact, rel=1e-6)


def test_skip_leaves_out_the_start_and_keeps_m1_frames_aligned(synthetic):
    path, d = synthetic
    a = analyse(bag_io.read_bag(path), skip_s=5.05)  # base frames 0..504 (stamps <= 5.05 s) left out
    hb, m1 = a.loops["hbdm"], a.loops["m1_metrology"]
    # M1 frames 50.. survive (stamps 5.1 s..) but base frames start at 505, so the first whole
    # open-loop M1 block is base frames 510..519 = M1 frame 51: frames 51..399 are compared
    assert hb.n_frames == N - 505 and m1.n_frames == N // 10 - 51
    assert hb.closed_wfe == pytest.approx(rms_per_mode(d["res"][505:]), rel=0.03)
    block = d["dist"][:, :N_SEG].reshape(-1, 10, N_SEG).mean(axis=1)
    np.testing.assert_allclose(m1.time[0], 5.2)
    assert m1.open_wfe == pytest.approx(rms_per_mode(block[51:]), rel=0.05)
    assert any("--skip" in n for n in a.notes)


def test_summary_json_fields(synthetic):
    doc = summary(analyse(bag_io.read_bag(synthetic[0])), "x")
    json.dumps(doc)
    for name in ("hbdm", "m1_metrology"):
        lp = doc["loops"][name]
        for key in ("closed_loop_wfe_pm", "open_loop_wfe_pm", "sigma_n_pm", "meets_sigma10"):
            assert key in lp
    assert doc["loops"]["hbdm"]["open_loop_wfe_pm"] == pytest.approx(100, rel=0.05)
    assert doc["loops"]["m1_metrology"]["sigma_n_pm"] is None
    assert doc["scenario"] == SCENARIO


def test_band_is_ten_minutes_for_long_runs():
    b = analysis_band(60000, 0.01)
    assert b.f_min == pytest.approx(1 / 600) and b.f_max == pytest.approx(50) and b.note is None


def test_cli_writes_json_and_plots(synthetic, tmp_path, capsys):
    out = tmp_path / "out"
    assert cli_main(["analyze", str(synthetic[0]), "--out", str(out), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["loops"]["hbdm"]["meets_sigma10"] is False and doc["loops"]["m1_metrology"]["meets_sigma10"] is True
    assert sorted(p.name for p in out.iterdir()) == ["etf_hbdm.png", "etf_m1_metrology.png", "psd_hbdm.png",
                                                     "psd_m1_metrology.png", "summary.json", "summary.png",
                                                     "timeseries.png"]
    # the raw periodograms stay in the JSON beside the binned ones the figures show, in pm^2/Hz
    seg = doc["psd"]["loops"]["hbdm"]["groups"]["segment"]
    assert len(seg["raw"]["f_hz"]) == len(seg["raw"]["closed"]) > len(seg["binned"]["closed"]) > 10
    raw_wfe = np.sqrt(np.trapezoid(seg["raw"]["closed"], seg["raw"]["f_hz"]))
    assert raw_wfe == pytest.approx(doc["loops"]["hbdm"]["groups"]["segment"]["closed_loop_wfe_pm"], rel=1e-3)
    # no telemetry in this bag: the ETFs are measured, without a model, and say why
    assert doc["etf"]["hbdm/segment"]["modelled"] is None and doc["etf"]["hbdm/segment"]["measured"]["ratio"]
    assert any("no HBDM loop telemetry" in n for n in doc["notes"])
    assert cli_main(["analyze", str(synthetic[0]), "--out", str(out), "--no-plots"]) == 0
    text = capsys.readouterr().out
    assert "hbdm" in text and "does NOT meet sigma_10" in text and "meets sigma_10" in text


def test_m1_only_bag_and_scenario_from_topic(tmp_path):
    rng = np.random.default_rng(2)
    n = 400
    dist = rng.standard_normal((n, N_SEG + 3)) * 50e-12
    res = dist * 0.2
    m1e = res[:, :N_SEG]
    sc = {**SCENARIO, "base_rate_hz": M1, "hbdm": False}
    path = tmp_path / "m1only"
    synthetic_bag(path, {"/telescope/disturbance": (W + "ModalCoefficients", M1, dist),
                     "/telescope/residual": (W + "ModalCoefficients", M1, res),
                     "/telescope/m1_error": (W + "ModalCoefficients", M1, m1e)}, sc, scenario_in_metadata=False)
    a = analyse(bag_io.read_bag(path))
    assert a.scenario == sc  # from the scenario topic
    assert set(a.loops) == {"science", "m1_metrology"} and not a.sensors
    assert a.loops["m1_metrology"].closed_wfe / a.loops["m1_metrology"].open_wfe == pytest.approx(0.2, rel=1e-9)


# ---- corrupt, truncated, missing ----------------------------------------------------------

def _run_cli(capsys, *args):
    code = cli_main(["analyze", *map(str, args), "--no-plots"])
    cap = capsys.readouterr()
    return code, cap.out, cap.err


def test_truncated_mcap_is_analysed_as_far_as_it_goes(tmp_path, capsys):
    """A recorder killed before closing leaves an .mcap without footer (and no metadata.yaml)."""
    rng = np.random.default_rng(4)
    n = 3000  # 2 x 3000 messages of 40 modes: ~2 MB, i.e. two of rosbags' 1 MiB chunks
    res = rng.standard_normal((n, 40)) * 7e-12
    bag = tmp_path / "killed"
    synthetic_bag(bag, {"/telescope/disturbance": (W + "ModalCoefficients", BASE, res * 10),
                    "/telescope/residual": (W + "ModalCoefficients", BASE, res)}, SCENARIO)
    (bag / "metadata.yaml").unlink()
    mcap = next(bag.glob("*.mcap"))
    mcap.write_bytes(mcap.read_bytes()[: int(mcap.stat().st_size * 0.6)])
    data = bag_io.read_bag(bag)
    assert any("truncated" in note and "recovered" in note for note in data.notes)
    kept = data.streams["/telescope/residual"].n_frames
    assert 0 < kept < n and np.array_equal(data.streams["/telescope/residual"].frame, np.arange(kept))
    code, out, err = _run_cli(capsys, bag, "--out", tmp_path / "o")
    assert code == 0 and "truncated" in out and "Traceback" not in err
    # the recovered prefix gives the right figure
    lp = analyse(data).loops["hbdm"]
    assert lp.closed_wfe == pytest.approx(rms_per_mode(res[: lp.n_frames]), rel=0.05)


def test_truncated_before_any_message_is_a_clear_error(synthetic, tmp_path, capsys):
    bag = tmp_path / "cut"
    shutil.copytree(synthetic[0], bag)
    mcap = next(bag.glob("*.mcap"))
    mcap.write_bytes(mcap.read_bytes()[:300])
    code, _, err = _run_cli(capsys, bag, "--out", tmp_path / "o")
    assert code == 2 and "truncated" in err and "no complete message" in err and "Traceback" not in err


def test_missing_metadata_reads_mcap_and_says_so(synthetic, tmp_path, capsys):
    bag = tmp_path / "nometa"
    shutil.copytree(synthetic[0], bag)
    (bag / "metadata.yaml").unlink()
    data = bag_io.read_bag(bag)
    assert any("metadata.yaml missing" in n for n in data.notes)
    assert data.scenario == SCENARIO  # from the topic
    code, out, _ = _run_cli(capsys, bag, "--out", tmp_path / "o")
    assert code == 0 and "metadata.yaml missing" in out


@pytest.mark.parametrize("damage", ["garbage_yaml", "empty_dir", "missing", "garbage_mcap"])
def test_broken_bags_exit_2_naming_the_problem(synthetic, tmp_path, capsys, damage):
    bag = tmp_path / "broken"
    expect = {"garbage_yaml": "metadata", "empty_dir": "no metadata.yaml and no .mcap",
              "missing": "does not exist", "garbage_mcap": "magic"}[damage]
    if damage == "garbage_yaml":
        shutil.copytree(synthetic[0], bag)
        (bag / "metadata.yaml").write_text("rosbag2_bagfile_information: [not: a, mapping")
    elif damage == "empty_dir":
        bag.mkdir()
    elif damage == "garbage_mcap":
        bag.mkdir()
        (bag / "broken.mcap").write_bytes(b"not an mcap file at all" * 10)
    code, _, err = _run_cli(capsys, bag, "--out", tmp_path / "o")
    assert code == 2 and expect in err and "Traceback" not in err, err


# ---- global piston ------------------------------------------------------------------------

def _with_piston(rng, n: int, sigma: float, piston_rms: float):
    """White (n, N_SEG + 3) series of sigma per mode plus a white global piston of piston_rms (m)."""
    from wavedriver_sim.bag.analysis import global_piston_direction
    base = rng.standard_normal((n, N_SEG + 3)) * sigma
    piston = rng.standard_normal(n) * piston_rms
    u = np.r_[global_piston_direction(N_SEG), np.zeros(3)]
    return base, piston, base + piston[:, None] * u[None, :]


def test_global_piston_is_projected_out_and_reported():
    """A 90 pm global piston on top of 8 pm/mode white: the segment figures stay those without it."""
    from wavedriver_sim.bag.analysis import compare_loop, mode_groups
    rng = np.random.default_rng(21)
    n = 4000
    base_c, piston_c, closed = _with_piston(rng, n, 8e-12, 90e-12)
    base_o, piston_o, open_ = _with_piston(rng, n, 50e-12, 200e-12)
    groups = mode_groups(N_SEG + 3, N_SEG)
    lp = compare_loop("hbdm", closed, open_, 1 / BASE, groups, n_segment_modes=N_SEG)
    bare = compare_loop("hbdm", base_c, base_o, 1 / BASE, groups, n_segment_modes=N_SEG)
    seg = lp.groups["segment"]
    assert seg.n_modes == N_SEG - 1 and lp.groups["all"].n_modes == N_SEG + 2 and lp.groups["ttf"].n_modes == 3
    # the injected piston leaves every projected figure exactly as without it
    for g in ("segment", "all", "ttf"):
        assert lp.groups[g].closed_wfe == pytest.approx(bare.groups[g].closed_wfe, rel=1e-9)
        assert lp.groups[g].open_wfe == pytest.approx(bare.groups[g].open_wfe, rel=1e-9)
    np.testing.assert_allclose(lp.closed_rms["segment"], bare.closed_rms["segment"], rtol=1e-9)
    # white: the per-mode figure is the level per mode (the piston kept would give ~38 pm)
    assert seg.closed_wfe == pytest.approx(8e-12, rel=0.05)
    assert seg.closed_wfe_with_global_piston == pytest.approx(np.sqrt(8e-12**2 + (90e-12)**2 / N_SEG), rel=0.05)
    assert lp.groups["ttf"].closed_wfe_with_global_piston is None
    # the piston on its own: its rms over the pupil
    assert lp.global_piston.closed_wfe == pytest.approx(np.std(piston_c), rel=0.05)
    assert lp.global_piston.open_wfe == pytest.approx(np.std(piston_o), rel=0.05)
    assert compare_loop("hbdm", closed, open_, 1 / BASE, groups).global_piston is None


def test_global_piston_direction_is_the_uniform_piston_of_the_segment_basis():
    """Sum of the pupil-rms-normalised segment pistons / sqrt(37) is a unit piston over the EAC1 pupil."""
    from wavedriver_sim.bag.analysis import global_piston_direction
    from wavedriver_wfs.sensors.pupils import make_pupil, segment_basis
    pupil = make_pupil("eac1")
    modes = segment_basis(pupil).modes[:, pupil.inside]
    u = global_piston_direction(modes.shape[0])
    surface = u @ modes
    # sampled segments differ in pixel count by a few %, so the piston is uniform to ~2 %
    assert np.mean(surface) == pytest.approx(1.0, rel=0.02) and np.std(surface) < 0.03
    with pytest.raises(Exception, match="per segment"):
        global_piston_direction(40)


def test_analyze_reports_the_global_piston_in_json_and_text(tmp_path, capsys):
    rng = np.random.default_rng(22)
    n = 1000
    _, piston_c, res = _with_piston(rng, n, 8e-12, 90e-12)
    _, _, dist = _with_piston(rng, n, 50e-12, 200e-12)
    path = tmp_path / "piston"
    synthetic_bag(path, {"/telescope/disturbance": (W + "ModalCoefficients", BASE, dist),
                     "/telescope/residual": (W + "ModalCoefficients", BASE, res)}, SCENARIO)
    assert cli_main(["analyze", str(path), "--out", str(tmp_path / "o"), "--json", "--no-plots"]) == 0
    doc = json.loads(capsys.readouterr().out)
    lp = doc["loops"]["hbdm"]
    assert "global piston" in doc["global_piston_convention"] and lp["global_piston_removed"] is True
    assert lp["global_piston"]["closed_loop_pm"] == pytest.approx(np.std(piston_c) * 1e12, rel=0.1)
    seg = lp["groups"]["segment"]
    assert seg["n_modes"] == N_SEG - 1 and seg["closed_loop_wfe_pm"] == pytest.approx(8, rel=0.1)
    assert seg["closed_loop_wfe_with_global_piston_pm"] > 3 * seg["closed_loop_wfe_pm"]
    assert cli_main(["analyze", str(path), "--out", str(tmp_path / "o"), "--no-plots"]) == 0
    text = capsys.readouterr().out
    assert "global piston (left out above" in text and "with the global piston" in text


def test_tip_tilt_focus_loop_on_its_own_frames(tmp_path):
    """pl_ttf: /telescope/ngs_residual vs the disturbance's tip/tilt/focus averaged over each PL frame."""
    rng = np.random.default_rng(23)
    n, ratio = 2000, int(BASE / PL)
    dist = rng.standard_normal((n, N_SEG + 3)) * 50e-12
    ngs = 0.5 * dist[:, N_SEG:].reshape(-1, ratio, 3).mean(axis=1)
    path = tmp_path / "ttf"
    synthetic_bag(path, {"/telescope/disturbance": (W + "ModalCoefficients", BASE, dist),
                     "/telescope/residual": (W + "ModalCoefficients", BASE, dist * 0.1),
                     "/telescope/ngs_residual": (W + "ModalCoefficients", PL, ngs)}, SCENARIO)
    a = analyse(bag_io.read_bag(path))
    lp = a.loops["pl_ttf"]
    assert lp.rate_hz == PL and lp.n_frames == n // ratio and lp.global_piston is None
    assert lp.closed_wfe / lp.open_wfe == pytest.approx(0.5, rel=1e-9)
    assert lp.open_wfe == pytest.approx(rms_per_mode(dist[:, N_SEG:].reshape(-1, ratio, 3).mean(axis=1)), rel=0.05)
    no_hbdm = replace(bag_io.read_bag(path), scenario={**SCENARIO, "hbdm": False})
    assert "pl_ttf" not in analyse(no_hbdm).loops


def test_a_loop_that_corrects_nothing_is_named_and_its_modes_measured_over_the_requirement_band():
    """A 1 Hz tip/tilt/focus loop whose closed loop equals its open loop is said to correct nothing, and its
    modes are also reported over the requirement band (to 5 Hz) from the base-rate residual of the same modes,
    which its own frames (Nyquist 0.5 Hz) cannot show."""
    from wavedriver_sim.bag.analysis import compare_loop, requirement_band

    rng = np.random.default_rng(3)
    base = rng.standard_normal((6000, 3)) * 20e-12          # 100 Hz residual of the 3 modes, white
    corrected = 0.5 * base                                   # a base-rate loop that halves it
    ttf = {"all": slice(0, 3), "ttf": slice(0, 3)}
    hbdm = compare_loop("hbdm", corrected, base, 0.01, ttf)
    slow = rng.standard_normal((60, 3)) * 30e-12            # the 1 Hz loop's frames: closed = open
    pl = compare_loop("pl_ttf", slow, slow, 1.0, ttf)
    loops = {"hbdm": hbdm, "pl_ttf": pl}
    requirement_band(loops)
    assert any(n.startswith("ttf: closed/open 1.000") and "corrects nothing" in n for n in pl.notes)
    assert not any("corrects nothing" in n for n in hbdm.notes)
    req = pl.requirement_band["ttf"]
    assert req["f_max_hz"] == pytest.approx(5.0) and req["from"] == hbdm.closed_topic
    # white: the band to 5 Hz holds (5 - f_min) / 50 Hz of each series' variance
    share = np.sqrt((5.0 - hbdm.band.f_min) / (50.0 - hbdm.band.f_min))
    assert req["closed_wfe"] == pytest.approx(rms_per_mode(corrected) * share, rel=0.08)
    assert req["open_wfe"] == pytest.approx(rms_per_mode(base) * share, rel=0.08)
