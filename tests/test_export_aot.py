"""``wavedriver export BAG --aot OUT.fits``: the AOT file read back with aotpy and astropy.io.fits (not our code)
equals the bag's messages, decoded with the official mcap-ros2 reader, frame by frame.

One module-scoped 5 s composed launch of the default scenario (the ZWFS stands in for the lantern, the LGS WFS
publishes its detector images) gives the real bag; a truncated copy of it, a synthetic M1-only bag whose loop
gains change mid-run, and bad input (missing bag, existing output, aotpy absent) cover the rest.
"""
from __future__ import annotations

import importlib.util
import json
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import fresh_ros_env, write_bag
from graph_runs import FAST_NGS, launch
from wavedriver_sim.cli.main import main as cli_main

pytestmark = pytest.mark.graph

HAVE_AOTPY = importlib.util.find_spec("aotpy") is not None
needs_aotpy = pytest.mark.skipif(not HAVE_AOTPY, reason="aotpy (the optional extra 'aot': make aot) is not installed")
DURATION, N_SEG, N_TTF = 5.0, 111, 3


def bag_messages(bag: Path, topic: str) -> list:
    """(log time ns, decoded message) of ``topic``, in file order, by the official mcap-ros2 reader."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    (mcap,) = bag.glob("*.mcap")
    with mcap.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        return [(m.log_time, msg) for _, _, m, msg in reader.iter_decoded_messages(topics=[topic])]


def stamp(msg) -> float:
    return msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec


def by_uid(items, uid):
    return next(i for i in items if i.uid == uid)


def export(capsys, *args) -> tuple[int, str, str]:
    code = cli_main(["export", *map(str, args)])
    cap = capsys.readouterr()
    return code, cap.out, cap.err


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> Path:
    bag = tmp_path_factory.mktemp("aot") / "bag"
    result = launch(fresh_ros_env(), bag, "default", "--duration", str(DURATION), "--composed", *FAST_NGS,
                    "--set", "lgs_wfs.publish_image=true", timeout=300)
    assert result.returncode == 0, result.stderr[-3000:]
    return bag


@pytest.fixture(scope="module")
def exported(run, tmp_path_factory):
    """(AOT file, the export's summary) of the run's bag."""
    from wavedriver_sim.bag.export import export_aot

    if not HAVE_AOTPY:
        pytest.skip("aotpy (the optional extra 'aot': make aot) is not installed")
    out = tmp_path_factory.mktemp("aot") / "run.fits"
    return out, export_aot(run, out).summary()


@needs_aotpy
def test_sensors_and_correctors_equal_the_bag_frame_by_frame(run, exported):
    import aotpy

    out, _ = exported
    system = aotpy.AOSystem.read_from_file(out)
    assert system.ao_mode == "SLAO"
    for topic, uid in (("/lgs_wfs/measurement", "lgs_wfs"), ("/pl_wfs/measurement", "pl_wfs"),
                       ("/m1/measurement", "m1_metrology")):
        msgs = [m for _, m in bag_messages(run, topic)]
        assert msgs, topic
        wfs, twin = by_uid(system.wavefront_sensors, uid), by_uid(system.wavefront_sensors, f"{uid} noiseless")
        data, clean = wfs.measurements.data, twin.measurements.data
        assert data.shape == (len(msgs), 1, len(msgs[0].coefficients)) and wfs.n_valid_subapertures == data.shape[2]
        for k, m in enumerate(sorted(msgs, key=lambda m: m.frame)):
            np.testing.assert_array_equal(data[k, 0], np.asarray(m.coefficients), err_msg=f"{topic} frame {m.frame}")
            np.testing.assert_array_equal(clean[k, 0], np.asarray(m.noiseless_coefficients))
            assert wfs.measurements.time.frame_numbers[k] == m.frame
            assert wfs.measurements.time.timestamps[k] == stamp(m)
        assert wfs.measurements.unit == "m"
        assert wfs.measurements.metadata_to_dict()["WDWFS"] == msgs[0].wfs_type
    assert by_uid(system.wavefront_sensors, "lgs_wfs").source.uid == "LGS spacecraft laser"
    assert by_uid(system.wavefront_sensors, "pl_wfs").source.uid == "NGS"

    loops = {loop.uid: loop for loop in system.loops}
    for topic, uid in (("/hbdm/command", "HBDM segment loop"), ("/m1/command", "M1 metrology loop")):
        msgs = sorted((m for _, m in bag_messages(run, topic)), key=lambda m: m.frame)
        commands = loops[uid].commands
        np.testing.assert_array_equal(commands.data, np.array([np.asarray(m.command) for m in msgs]))
        assert commands.time.frame_numbers == [float(m.frame) for m in msgs]
        assert commands.time.timestamps == [stamp(m) for m in msgs]
        assert loops[uid].commanded_corrector.n_valid_actuators == commands.data.shape[1]
    # the tip/tilt/focus loop's output: the HBDM command's last columns at the frames closing a PL frame (1 Hz)
    hbdm = sorted((m for _, m in bag_messages(run, "/hbdm/command")), key=lambda m: m.frame)
    closing = [m for m in hbdm if (m.frame + 1) % 100 == 0]
    ttf = loops["HBDM tip/tilt/focus loop"]
    np.testing.assert_array_equal(ttf.modal_coefficients.data, [np.asarray(m.command)[N_SEG:] for m in closing])
    assert ttf.input_sensor.uid == "pl_wfs" and ttf.modal_coefficients.time.frame_numbers == list(
        np.arange(len(closing), dtype=float))
    # the detector images (sensor_msgs/Image 32FC1) as the LGS WFS detector's pixel intensities
    images = [m for _, m in bag_messages(run, "/lgs_wfs/image")]
    pixels = by_uid(system.wavefront_sensors, "lgs_wfs").detector.pixel_intensities.data
    assert pixels.shape == (len(images), images[0].height, images[0].width)
    for k in (0, len(images) - 1):
        np.testing.assert_array_equal(pixels[k], np.frombuffer(bytes(images[k].data), "<f4").reshape(pixels.shape[1:]))


@needs_aotpy
def test_loops_rates_delays_and_gains_come_from_the_scenario_and_telemetry(run, exported):
    import aotpy

    out, summary = exported
    system = aotpy.AOSystem.read_from_file(out)
    scenario = json.loads(system.config)
    tau = scenario["tau_s"]
    loops = {loop.uid: loop for loop in system.loops}
    hbdm_tel = bag_messages(run, "/hbdm/telemetry")[0][1]
    m1_tel = bag_messages(run, "/m1/telemetry")[0][1]
    expected = {"HBDM segment loop": (scenario["base_rate_hz"], np.asarray(hbdm_tel.gain)[:N_SEG],
                                      np.asarray(hbdm_tel.leak)[:N_SEG]),
                "HBDM tip/tilt/focus loop": (scenario["pl_rate_hz"], np.asarray(hbdm_tel.gain)[N_SEG:],
                                             np.asarray(hbdm_tel.leak)[N_SEG:]),
                "M1 metrology loop": (scenario["m1_rate_hz"], np.asarray(m1_tel.gain), np.asarray(m1_tel.leak))}
    for uid, (rate, gain, leak) in expected.items():
        loop = loops[uid]
        assert loop.framerate == rate and loop.delay == pytest.approx(1 + tau * rate, rel=1e-12)
        np.testing.assert_array_equal(loop.time_filter_num.data[:, 0], gain)
        np.testing.assert_array_equal(loop.time_filter_den.data, np.stack((np.ones_like(leak), -leak), axis=1))
    assert loops["M1 metrology loop"].input_sensor.uid == "m1_metrology"
    assert {lp["uid"] for lp in summary["loops"]} == set(expected)


@needs_aotpy
def test_sources_pupil_and_modes(run, exported):
    import aotpy

    out, _ = exported
    system = aotpy.AOSystem.read_from_file(out)
    states = [m for _, m in bag_messages(run, "/lgs/state")]
    lgs = by_uid(system.sources, "LGS spacecraft laser")
    assert isinstance(lgs, aotpy.RayleighLaserGuideStar)
    assert lgs.distance == pytest.approx(np.median([m.range for m in states]), rel=1e-12)
    offset = lgs.laser_launch_telescope.transformation_matrix.data  # 3 x 3 x frames
    np.testing.assert_array_equal(offset[0, 2], [m.position.x for m in states])
    np.testing.assert_array_equal(offset[1, 2], [m.position.y for m in states])
    np.testing.assert_array_equal(offset[2], np.tile([[0.0], [0.0], [1.0]], (1, len(states))))
    tel = system.main_telescope
    assert isinstance(tel.segments, aotpy.HexagonalSegments) and len(tel.segments.coordinates) == 37
    mask = tel.pupil_mask.data.astype(bool)
    seg = by_uid(system.loops, "HBDM segment loop").modes.data
    ttf = by_uid(system.loops, "HBDM tip/tilt/focus loop").modes.data
    assert seg.shape == (N_SEG, *mask.shape) and ttf.shape == (N_TTF, *mask.shape)
    np.testing.assert_allclose(np.mean(seg[:, mask] ** 2, axis=1), 1.0, rtol=1e-5)  # rms-normalised (float32)
    np.testing.assert_allclose(np.mean(ttf[:, mask] ** 2, axis=1), 1.0, rtol=1e-5)
    assert not np.any(seg[:, ~mask])
    influence = by_uid(system.wavefront_correctors, "HBDM").influence_function.data
    np.testing.assert_array_equal(influence, np.concatenate((seg, ttf)))
    # piston of segment 0 is the centre segment (its pixels around the centre of the grid)
    rows, cols = np.nonzero(seg[0])
    assert abs(rows.mean() - (mask.shape[0] - 1) / 2) < 1 and abs(cols.mean() - (mask.shape[1] - 1) / 2) < 1


@needs_aotpy
def test_astropy_reads_the_same_arrays_and_aotpy_finds_no_problem(run, exported):
    from aotpy.io.fits._file import AOTFITSErrorLevel, AOTFITSFile
    from astropy.io import fits

    out, summary = exported
    msgs = sorted((m for _, m in bag_messages(run, "/lgs_wfs/measurement")), key=lambda m: m.frame)
    with fits.open(out) as hdus:
        data = hdus["LGS_WFS_MEASUREMENTS"].data
        assert data.shape == (len(msgs), 1, 114)
        np.testing.assert_array_equal(data[:, 0, :], [np.asarray(m.coefficients) for m in msgs])
        assert hdus["LGS_WFS_MEASUREMENTS"].header["BUNIT"] == "m"
        times = hdus["AOT_TIME"].data
        row = list(times["UID"]).index("/lgs_wfs/measurement frames")
        np.testing.assert_array_equal(times["TIMESTAMPS"][row], [stamp(m) for m in msgs])
        np.testing.assert_array_equal(times["FRAME_NUMBERS"][row], [m.frame for m in msgs])
        loops = hdus["AOT_LOOPS"].data
        assert sorted(loops["FRAMERATE"]) == [1.0, 10.0, 100.0]
        header = hdus[0].header
        assert header["AOT-VERS"] == summary["aot_version"] and header["WDSCEN"] == "default"
        lost = " ".join(str(v) for k, v in header.items() if k.startswith("WDLOST"))
        for what in ("/telescope/residual", "/telescope/disturbance", "/lgs/state", "/run_status"):
            assert what in lost
        assert "simulated" in header["WDTIME"] and "Pyramid" in " ".join(
            str(v) for k, v in header.items() if k.startswith("WDCONV"))
    f = AOTFITSFile.from_file(out, exception_level=AOTFITSErrorLevel.CRITICAL, log_level=AOTFITSErrorLevel.CRITICAL)
    issues = [(level.name, msg) for errors in f.issue_manager.error.values() for level, msg in errors]
    # the export's own header cards (WD*) are the only remark: non-AOT keywords, at aotpy's lowest level
    assert all(level == "PEDANTIC" and "non-AOT keywords" in msg for level, msg in issues), issues


@needs_aotpy
def test_json_summary_counts_every_stream_and_names_what_was_left_out(run, tmp_path, capsys):
    code, out, err = export(capsys, run, "--aot", tmp_path / "x.fits", "--json")
    assert code == 0, err
    doc = json.loads(out)
    n = int(DURATION * 100)
    counts = {name: (s["in_bag"], s["exported"]) for name, s in doc["streams"].items()}
    assert counts["/lgs_wfs/measurement"] == (n, n) and counts["/hbdm/command"] == (n, n)
    assert counts["/m1/command"] == (n // 10, n // 10) and counts["/pl_wfs/measurement"] == (n // 100, n // 100)
    assert doc["streams"]["/telescope/residual"]["exported_as"] == []
    assert all(s.get("missing", 0) == 0 for s in doc["streams"].values())
    left = {item["what"].split(":")[0] for item in doc["left_out"]}
    assert {"/telescope/residual", "/telescope/disturbance", "/telescope/m1_error", "/lgs/state"} <= left
    assert doc["bytes"] == (tmp_path / "x.fits").stat().st_size and doc["aotpy_version"] == "3.2.1"


@needs_aotpy
def test_truncated_bag_exports_what_was_recorded_and_says_what_was_lost(run, tmp_path, capsys):
    import aotpy

    bag = tmp_path / "killed"
    shutil.copytree(run, bag)
    (bag / "metadata.yaml").unlink()  # as a killed recorder leaves it: no metadata, no footer
    (mcap,) = bag.glob("*.mcap")
    mcap.write_bytes(mcap.read_bytes()[: int(mcap.stat().st_size * 0.6)])
    code, out, err = export(capsys, bag, "--aot", tmp_path / "killed.fits")
    assert code == 0, err
    assert "truncated" in out and "lost" in out and "Traceback" not in err
    system = aotpy.AOSystem.read_from_file(tmp_path / "killed.fits")
    notes = " ".join(str(m.value) for m in system.metadata if m.key.startswith("WDNOTE"))
    assert "truncated" in notes and "frames" in notes
    wfs = by_uid(system.wavefront_sensors, "lgs_wfs")
    frames = np.asarray(wfs.measurements.time.frame_numbers, dtype=int)
    assert 0 < frames.size < int(DURATION * 100)
    full = {m.frame: m for _, m in bag_messages(run, "/lgs_wfs/measurement")}
    for k, f in enumerate(frames):  # what was recovered is exactly what was recorded
        np.testing.assert_array_equal(wfs.measurements.data[k, 0], np.asarray(full[f].coefficients))


@needs_aotpy
def test_existing_output_is_refused_unless_force(run, tmp_path, capsys):
    out = tmp_path / "taken.fits"
    out.write_text("keep me")
    code, _, err = export(capsys, run, "--aot", out)
    assert code == 2 and "exists" in err and "--force" in err and "Traceback" not in err
    assert out.read_text() == "keep me"
    code, _, err = export(capsys, run, "--aot", out, "--force")
    assert code == 0, err
    assert out.read_bytes()[:6] == b"SIMPLE"
    assert not list(tmp_path.glob(".taken.fits.tmp*"))


def test_bad_input_is_a_clear_error(tmp_path, capsys):
    code, _, err = export(capsys, tmp_path / "nothing", "--aot", tmp_path / "x.fits")
    assert code == 2 and "does not exist" in err and "Traceback" not in err
    code, _, err = export(capsys, tmp_path, "--aot", tmp_path / "x.txt")
    assert code == 2 and ".fits" in err
    assert not (tmp_path / "x.fits").exists()


def test_without_aotpy_the_error_names_the_extra(tmp_path, capsys, monkeypatch):
    from wavedriver_sim.graph.messages import typestore

    store = typestore()
    T = store.types
    header = T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=0, nanosec=0), frame_id="")
    scenario = T["wavedriver_msgs/msg/Scenario"](header=header, name="x", parameters_json="{}")
    write_bag(tmp_path / "bag", {"/scenario": "wavedriver_msgs/msg/Scenario"},
              [("/scenario", 0, store.serialize_cdr(scenario, "wavedriver_msgs/msg/Scenario"))])
    monkeypatch.setitem(sys.modules, "aotpy", None)  # import aotpy -> ImportError
    code, _, err = export(capsys, tmp_path / "bag", "--aot", tmp_path / "x.fits")
    assert code == 2 and "aotpy" in err and "'aot'" in err and "make aot" in err and "Traceback" not in err


@needs_aotpy
def test_m1_only_bag_with_a_gain_change_mid_run(tmp_path, capsys):
    """A bag with the M1 loop alone (no WaveDriver), written here: SCAO, one loop; the telemetry's gain changes at
    frame 5 (a run-time `ros2 param set`), which the file cannot hold and the output names."""
    import aotpy

    from wavedriver_sim.bag.read import SCENARIO_KEY
    from wavedriver_sim.graph.messages import typestore

    store = typestore()
    T = store.types
    n, rate = 12, 10.0
    scenario = {"scenario_name": "m1_test", "seed": 2, "pupil": "eac1", "n_segment_modes": N_SEG, "tau_s": 0.0015,
                "m1_rate_hz": rate, "base_rate_hz": rate, "m1_ratio": 1, "pl_ratio": 0, "hbdm": False,
                "n_frames": n, "telemetry_rate_hz": rate}
    rng = np.random.default_rng(7)

    def header(k):
        t = round((k + 1) * 1e9 / rate)
        return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=t // 10**9, nanosec=t % 10**9),
                                        frame_id="pupil")

    W = "wavedriver_msgs/msg/"
    types = {"/scenario": W + "Scenario", "/m1/measurement": W + "WfsMeasurement", "/m1/command": W + "ActuatorCommand",
             "/m1/telemetry": W + "LoopTelemetry", "/someone/else": "std_msgs/msg/String"}
    messages = [("/scenario", 0, store.serialize_cdr(T[W + "Scenario"](header=header(-1), name="m1_test",
                                                                       parameters_json=json.dumps(scenario)),
                                                     W + "Scenario"))]
    meas, cmds = rng.standard_normal((n, N_SEG)) * 1e-11, rng.standard_normal((n, N_SEG)) * 1e-11
    for k in range(n):
        t = round((k + 1) * 1e9 / rate)
        gain = 0.3 if k < 5 else 0.5
        msgs = {"/m1/measurement": T[W + "WfsMeasurement"](
                    header=header(k), sensor_id="m1_metrology", wfs_type="laser_metrology", frame=k, basis="eac1_ptt",
                    first_mode=0, coefficients=meas[k], noiseless_coefficients=meas[k] * 0.5, photons_per_frame=0.0,
                    exposure_time=1 / rate, photon_noise=False),
                "/m1/command": T[W + "ActuatorCommand"](header=header(k), actuator=0, frame=k, basis="eac1_ptt",
                                                        first_mode=0, command=cmds[k]),
                "/m1/telemetry": T[W + "LoopTelemetry"](
                    header=header(k), loop_id="m1_metrology", controller_type="integrator", frame=k, n_frames=1,
                    rate_hz=rate, gain=np.full(N_SEG, gain), leak=np.full(N_SEG, 0.99), measured_rms=1e-11,
                    command_rms=1e-11),
                "/someone/else": T["std_msgs/msg/String"](data="not AO telemetry")}
        messages += [(topic, t, store.serialize_cdr(m, types[topic])) for topic, m in msgs.items()]
    write_bag(tmp_path / "m1", types, messages, custom={SCENARIO_KEY: json.dumps(scenario)})
    code, out, err = export(capsys, tmp_path / "m1", "--aot", tmp_path / "m1.fits", "--json")
    assert code == 0, err
    doc = json.loads(out)
    system = aotpy.AOSystem.read_from_file(tmp_path / "m1.fits")
    assert system.ao_mode == "SCAO" and [loop.uid for loop in system.loops] == ["M1 metrology loop"]
    loop = system.loops[0]
    np.testing.assert_array_equal(loop.commands.data, cmds)
    np.testing.assert_array_equal(loop.input_sensor.measurements.data[:, 0], meas)
    np.testing.assert_array_equal(loop.time_filter_num.data[:, 0], np.full(N_SEG, 0.3))  # in force at the start
    assert loop.framerate == rate and loop.delay == pytest.approx(1.015)
    lost = " ".join(f"{i['what']}: {i['why']}" for i in doc["left_out"])
    assert "from 0.6 s on" in lost and "changed during the run" in lost
    assert "/someone/else" in lost and doc["streams"]["/someone/else"]["exported_as"] == []


@pytest.mark.parametrize("controller, gain, leak, seg, ttf", [
    ("integrator", [0.5] * N_SEG + [0.1] * 3, [0.9] * N_SEG + [0.0] * 3, True, True),
    ("integrator", [0.5] * N_SEG + [7.0] * 3, [0.9] * N_SEG, True, False),  # tip/tilt/focus: LQG (Kalman gains)
    ("integrator", [0.5] * N_SEG, [0.9] * N_SEG, True, False),  # tip/tilt/focus: NN (nothing)
    ("lqg", [7.0] * N_SEG + [0.1] * 3, [0.0] * 3, False, True),  # segments: LQG
    ("nn", [0.1] * 3, [0.0] * 3, False, True),  # segments: NN
])
def test_hbdm_telemetry_splits_into_its_two_integrators(controller, gain, leak, seg, ttf):
    """LoopTelemetry gain/leak are the sub-loops' telemetry_gains concatenated (segments, then tip/tilt/focus):
    an integrator gives gain and leak per mode, an LQG Kalman gains and no leak, an NN nothing."""
    from types import SimpleNamespace

    from wavedriver_sim.bag.export import _split_telemetry

    got = _split_telemetry(SimpleNamespace(controller_type=controller, gain=gain, leak=leak), N_SEG, 2)
    assert (got[0] is not None, got[1] is not None) == (seg, ttf)
    if seg:
        np.testing.assert_array_equal(got[0][0], [0.5] * N_SEG)
        np.testing.assert_array_equal(got[0][1], [0.9] * N_SEG)
    if ttf:
        np.testing.assert_array_equal(got[1][0], [0.1] * 3)
        np.testing.assert_array_equal(got[1][1], [0.0] * 3)


def test_the_tip_tilt_focus_source_is_inferred_from_the_hbdm_commands():
    from wavedriver_sim.bag.export import _ttf_from_pl

    frames = np.arange(400)
    pl = ((frames + 1) // 100)[:, None] * np.ones(3)  # updated at the frames closing a PL frame (99, 199, ...), held
    assert _ttf_from_pl(pl, frames, 100, True)[0] is True
    assert _ttf_from_pl(pl[::2], frames[::2], 100, True)[0] is True  # gaps (a truncated bag): no false change
    lgs = np.random.default_rng(1).standard_normal((400, 3))
    assert _ttf_from_pl(lgs, frames, 100, True)[0] is False
    assert _ttf_from_pl(np.zeros((400, 3)), frames, 100, True)[0] is True  # never changes: the default, said so
    assert "never change" in _ttf_from_pl(np.zeros((400, 3)), frames, 100, True)[1]
    assert _ttf_from_pl(pl, frames, 100, False)[0] is False  # no PL in the bag
