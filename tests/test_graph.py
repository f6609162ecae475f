"""The closed-loop node graph over real DDS, every node its own process, recorded and analysed."""
from __future__ import annotations

import os
import re
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

pytest.importorskip("rclpy")

from graph_runs import FAST_NGS, band_rms, launch, read_bag, start  # noqa: E402
from wavedriver_control.model.budget import BudgetParams, open_loop_wfe_pm, output_wfe_pm  # noqa: E402
from wavedriver_sim.bag.read import iter_raw  # noqa: E402
from wavedriver_sim.graph.messages import decode, encode, typestore  # noqa: E402

pytestmark = pytest.mark.graph

GAIN, LEAK = 0.5, 0.99
DIAGNOSTICS = "/diagnostics"  # the one recorded topic whose content is not deterministic (wall-time figures)


@pytest.fixture(scope="module")
def m1_bag(tmp_path_factory):
    from conftest import fresh_ros_env
    bag = tmp_path_factory.mktemp("m1") / "bag"
    run = launch(fresh_ros_env(), bag, "m1_only", "--duration", "120",
                 "--set", "m1_metrology_loop.metrology_noise_pm=0.0",
                 "--set", f"m1_metrology_loop.gain={GAIN}", "--set", f"m1_metrology_loop.leak={LEAK}")
    assert run.returncode == 0, run.stderr
    return read_bag(bag)


def test_m1_loop_rejection_matches_the_1d_budget(m1_bag):
    """Closed/open-loop ratio of the M1 loop equals the 1D model's for the same Ts, tau, gain, leak."""
    m1_error = m1_bag.streams["/telescope/m1_error"].values
    n_seg = m1_error.shape[1]
    dist = m1_bag.streams["/telescope/disturbance"].values[:, :n_seg]
    closed, open_ = band_rms(m1_error, 10.0), band_rms(dist, 10.0)
    # No metrology noise: a source so bright that the budget's noise term is < 1e-6 pm^2/Hz.
    params = BudgetParams(ts=0.1, tau=1.5e-3, wfe_in_pm=100.0, f0=2.0, alpha=-2.0, mv=-25.0, beta=0.5)
    predicted = float(output_wfe_pm(params, GAIN, LEAK)) / open_loop_wfe_pm(params)
    measured = closed / open_
    # 120 s x 111 modes: the estimate scatters by a few %; the continuous model ignores the
    # aliasing of the 5-50 Hz tail into the 10 Hz frames.  Tolerance 15 %.
    assert measured == pytest.approx(predicted, rel=0.15), (measured, predicted)
    assert closed < open_


def test_metrology_sigma_n_is_measured_from_the_bag(tmp_path, ros_env):
    """The M1 loop publishes its noisy and noiseless measurement: the analysis recovers metrology_noise_pm."""
    from wavedriver_sim.bag.analysis import analyse

    run = launch(ros_env, tmp_path / "bag", "m1_only", "--duration", "30",
                 "--set", "m1_metrology_loop.metrology_noise_pm=2.0")
    assert run.returncode == 0, run.stderr
    loop = analyse(read_bag(tmp_path / "bag")).loops["m1_metrology"]
    # White noise, 300 frames x 111 modes: the band-integrated estimate scatters by ~1 %.
    assert loop.sigma_n * 1e12 == pytest.approx(2.0, rel=0.05) and loop.sigma_n_source == "/m1/measurement"


def test_telescope_ticks_clock_for_a_sim_time_subscriber(tmp_path, ros_env):
    """/clock is not recorded by default; a recorder asked for it gets one tick per frame, at the frame's end."""
    topics = '["clock", "telescope/residual"]'
    run = launch(ros_env, tmp_path / "bag", "m1_only", "--duration", "3", "--set", f"recorder.topics={topics}")
    assert run.returncode == 0, run.stderr
    stamps = {topic: [ts for _, _, ts, _ in iter_raw(tmp_path / "bag", [topic])]
              for topic in ("/clock", "/telescope/residual")}
    assert len(stamps["/clock"]) == 30 and sorted(stamps["/clock"]) == sorted(stamps["/telescope/residual"])


def test_same_seed_gives_identical_streams(m1_bag, tmp_path, ros_env):
    run = launch(ros_env, tmp_path / "again", "m1_only", "--duration", "120",
                 "--set", "m1_metrology_loop.metrology_noise_pm=0.0",
                 "--set", f"m1_metrology_loop.gain={GAIN}", "--set", f"m1_metrology_loop.leak={LEAK}")
    assert run.returncode == 0, run.stderr
    again = read_bag(tmp_path / "again")
    for topic in ("/telescope/residual", "/telescope/m1_error", "/m1/command"):
        np.testing.assert_array_equal(again.streams[topic].values, m1_bag.streams[topic].values, err_msg=topic)


def test_wavedriver_graph_separate_and_composed_record_the_same_run(tmp_path, ros_env):
    """The full graph (spacecraft, LGS WFS, PL WFS, both loops) closes; --composed gives identical data."""
    args = ["default", "--duration", "3", *FAST_NGS]
    sep = launch(ros_env, tmp_path / "sep", *args)
    assert sep.returncode == 0, sep.stderr
    comp = launch(ros_env, tmp_path / "comp", *args, "--composed")
    assert comp.returncode == 0, comp.stderr
    a, b = read_bag(tmp_path / "sep"), read_bag(tmp_path / "comp")
    for topic in ("/telescope/residual", "/lgs_wfs/measurement", "/hbdm/command", "/pl_wfs/measurement",
                  "/lgs/state", "/m1/command"):
        assert a.streams[topic].n_frames == b.streams[topic].n_frames > 0, topic
        np.testing.assert_array_equal(a.streams[topic].values, b.streams[topic].values, err_msg=topic)
    # message by message, every topic but /diagnostics (wall-time figures: they differ run to run)
    physics = sorted(set(a.topic_counts) - {DIAGNOSTICS})
    assert physics == sorted(set(b.topic_counts) - {DIAGNOSTICS}) and DIAGNOSTICS in a.topic_counts
    for topic in physics:
        assert _raw(tmp_path / "sep", topic) == _raw(tmp_path / "comp", topic), topic
    res, dist = a.streams["/telescope/residual"].values, a.streams["/telescope/disturbance"].values
    assert res.shape == (300, 114)
    # WaveDriver's 100 Hz loop corrects what the 10 Hz M1 loop leaves: the residual is far below the input.
    assert np.std(res[100:, :111]) < 0.5 * np.std(dist[100:, :111])
    # The PL sees the tip/tilt/focus residual averaged over its 1 s exposure (100 frames) and reconstructs it.
    ngs = a.streams["/telescope/ngs_residual"].values
    np.testing.assert_allclose(ngs, res[:, 111:].reshape(3, 100, 3).mean(axis=1), rtol=1e-12)
    pl_clean = np.array([m.noiseless_coefficients for m in _messages(tmp_path / "sep", "/pl_wfs/measurement")])
    np.testing.assert_allclose(pl_clean, ngs, rtol=0, atol=0.05 * np.abs(ngs).max())
    # HBDM telemetry at the default 10 Hz: each message summarises the 10 loop frames it closes.
    tel = _messages(tmp_path / "sep", "/hbdm/telemetry")
    assert [m.frame for m in tel] == list(range(9, 300, 10)) and {m.n_frames for m in tel} == {10}
    commands = a.streams["/hbdm/command"].values.reshape(30, 10, -1)
    np.testing.assert_allclose([m.command_rms for m in tel], np.sqrt(np.mean(np.sum(commands**2, axis=2), axis=1)),
                               rtol=1e-12)


def _raw(bag: Path, topic: str) -> list[tuple[int, bytes]]:
    """(log time, CDR bytes re-encoded) of a topic's messages in log-time order, each topic's own order kept.
    Re-encoded: a message that crossed processes carries the DDS payload's alignment padding at its end."""
    return sorted(((ts, encode(decode(data, msgtype))) for _, msgtype, ts, data in iter_raw(bag, [topic])),
                  key=lambda m: m[0])


def _messages(bag: Path, topic: str) -> list:
    """A topic's messages, deserialised, in frame order."""
    store = typestore()
    return sorted((store.deserialize_cdr(data, t) for _, t, _, data in iter_raw(bag, [topic])), key=lambda m: m.frame)


def _wait_until_running(proc, extra_s: float = 1.0) -> Path:
    """Block until the telescope has started frame 0 (its log says so), then ``extra_s`` more; the run's logs."""
    first = proc.stderr.readline()
    run_dir = Path(first.rsplit("logs in ", 1)[1].strip())
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        log = run_dir / "telescope.log"
        if log.exists() and "graph wired" in log.read_text():
            time.sleep(extra_s)
            return run_dir
        time.sleep(0.1)
    raise AssertionError(f"the run never started: {first}")


def _child_pids(proc: subprocess.Popen, executable: str) -> list[int]:
    """The pids of ``executable`` started by this test's launcher ``proc`` (not another test's beside it)."""
    out = subprocess.run(["pgrep", "-P", str(proc.pid), "-f", executable], capture_output=True, text=True).stdout
    return [int(pid) for pid in out.split()]


def test_killed_node_stops_the_run_naming_it_and_keeps_a_readable_bag(tmp_path, ros_env):
    proc = start(ros_env, tmp_path / "bag", "default", "--duration", "60", *FAST_NGS)
    try:
        _wait_until_running(proc)
        # this launch's own hbdm_loop (a child of its launcher), not another test's running beside it
        pids = _child_pids(proc, "lib/wavedriver_control/hbdm_loop")
        assert pids, "hbdm_loop process not found"
        for pid in pids:
            os.kill(pid, signal.SIGKILL)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 1
    assert "node 'hbdm_loop' exited" in err
    bag = read_bag(tmp_path / "bag")
    assert bag.streams["/telescope/residual"].n_frames > 0


def test_sigint_leaves_a_readable_bag(tmp_path, ros_env):
    # started ignoring SIGINT, as a background job of a non-interactive shell (CI) is: the launcher
    # still stops on an explicit SIGINT, and so do its nodes
    proc = start(ros_env, tmp_path / "bag", "m1_only", "--duration", "3000", "--progress-every", "1",
                 preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_IGN))
    run_dir = _wait_until_running(proc, extra_s=2.5)  # past the launcher's first progress notes (every 1 s)
    # The recorder runs behind when the stop comes (here: stopped for a moment, as a busy machine does):
    # the other nodes wait for its acknowledgements before they destroy their writers.
    recorder = _child_pids(proc, "lib/wavedriver_sim/recorder")
    assert len(recorder) == 1, recorder
    os.kill(recorder[0], signal.SIGSTOP)
    try:
        time.sleep(0.3)  # unacknowledged frames pile up in the telescope's writer (about 400 here; it keeps 1000)
        proc.send_signal(signal.SIGINT)
        time.sleep(0.7)
    finally:
        os.kill(recorder[0], signal.SIGCONT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert re.search(r"\[launch\] running: frame [1-9]\d* of 30000 \(\d+ of 3000 s simulated\)", err), err
    bag = read_bag(tmp_path / "bag")
    n = bag.streams["/telescope/residual"].n_frames
    assert n > 0
    np.testing.assert_array_equal(bag.streams["/telescope/residual"].frame, np.arange(n))
    # the recorder is stopped once the other nodes have exited: every frame the telescope published is in the bag
    published = int(re.search(r"stopped: (\d+) frames published", (run_dir / "telescope.log").read_text()).group(1))
    assert n == published


def test_sigint_during_a_long_configure_stops_the_graph_at_once(tmp_path, ros_env):
    # An empty cache: pl_wfs's configure starts the photonic lantern's first transfer matrices (minutes), and
    # lgs_wfs calibrates its sensors.  A stop there ends the set-up at once instead of after it (or at the
    # launcher's kill, STOP_GRACE_S later), and leaves no half-written cache entry.
    cache = tmp_path / "cache"
    proc = start({**ros_env, "WAVEDRIVER_CACHE": str(cache)}, tmp_path / "bag", "default", "--duration", "10")
    try:
        run_dir = Path(proc.stderr.readline().rsplit("logs in ", 1)[1].strip())
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and proc.poll() is None:
            log = run_dir / "pl_wfs.log"
            if log.exists() and "first use: lantern transfer matrices" in log.read_text():
                break
            time.sleep(0.1)
        time.sleep(0.5)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 130, err
    assert "did not stop within" not in err, err  # no node had to be killed after the launcher's grace
    assert "SIGINT during configure: not configured" in (run_dir / "pl_wfs.log").read_text()
    with open(tmp_path / "bag" / "bag_0.mcap", "rb") as f:  # the recorder closed its bag, before any frame
        summary = make_reader(f).get_summary()
    assert summary is not None
    counts = {summary.channels[c].topic: n for c, n in summary.statistics.channel_message_counts.items()}
    assert set(counts) <= {DIAGNOSTICS}, counts  # at most the configured recorder's own reports
    assert not [p for p in cache.rglob("*") if ".tmp" in p.name]


@pytest.mark.parametrize("override, message", [
    ("telescope.alpha=1.0", "telescope.alpha"),
    ("lgs_wfs.wfs=shwfs", "lgs_wfs.wfs"),
    ("/**.m1_rate_hz=7.0", "m1_rate_hz"),
    ("hbdm_loop.gian=0.3", "gian"),
    ("/**.m1_rate_hz=0.1", "at most 500 are supported"),
])
def test_bad_scenario_values_are_refused_before_any_node_starts(tmp_path, ros_env, override, message):
    run = launch(ros_env, tmp_path / "bag", "default", "--set", override, timeout=60)
    assert run.returncode == 2
    assert message in run.stderr
    assert not (tmp_path / "bag").exists()


def test_a_bag_path_under_a_file_is_refused_before_any_node_starts(tmp_path, ros_env):
    (tmp_path / "notes.txt").write_text("a file, not a folder")
    run = launch(ros_env, tmp_path / "notes.txt" / "runs" / "bag", "default", timeout=60)
    assert run.returncode == 2, run.stderr
    assert f"{tmp_path / 'notes.txt'} is not a folder; choose another --bag" in run.stderr
    assert "Traceback" not in run.stderr and "ROS_DOMAIN_ID" not in run.stderr


def test_a_bag_folder_that_cannot_be_created_is_refused_before_any_node_starts(tmp_path, ros_env):
    run = launch(ros_env, Path("/proc/wavedriver-test/runs/bag"), "default", timeout=60)  # no folder is made in /proc
    assert run.returncode == 2, run.stderr
    assert "bag path /proc/wavedriver-test/runs/bag: cannot create its folder /proc/wavedriver-test/runs" in run.stderr
    assert "choose another --bag" in run.stderr
    assert "Traceback" not in run.stderr and "ROS_DOMAIN_ID" not in run.stderr


def test_a_negative_progress_interval_is_refused_before_any_node_starts(tmp_path, ros_env):
    run = launch(ros_env, tmp_path / "bag", "default", "--progress-every", "-1", timeout=60)
    assert run.returncode == 2
    assert "--progress-every must be >= 0 s" in run.stderr
    assert not (tmp_path / "bag").exists()


def test_concurrent_launches_claim_different_domains(tmp_path, ros_env):
    """Without an explicit ROS_DOMAIN_ID two runs must not answer each other's frames."""
    env = {k: v for k, v in ros_env.items() if k != "ROS_DOMAIN_ID"}
    first = start(env, tmp_path / "a", "m1_only", "--duration", "20")
    second = start(env, tmp_path / "b", "m1_only", "--duration", "20")
    outs = [p.communicate(timeout=120) for p in (first, second)]
    assert first.returncode == second.returncode == 0, outs
    domains = {line.split("ROS_DOMAIN_ID ")[1].split(";")[0] for _, err in outs for line in err.splitlines()
               if "ROS_DOMAIN_ID" in line}
    assert len(domains) == 2
    for name in ("a", "b"):
        assert read_bag(tmp_path / name).streams["/telescope/residual"].n_frames == 200


def test_hbdm_loop_equals_the_single_process_reference_loop(tmp_path, ros_env):
    """The distributed lockstep HBDM loop reproduces wavedriver_control.model.loop_sim on the same disturbance.

    M1 loop off, no photon noise: the graph's residual must equal the reference time-domain loop's,
    frame by frame, in the space the LGS reconstructor sees (the global piston of all segments is
    invisible to any WFS, so it is projected out of both).
    """
    from wavedriver_control.controllers.integrator import LeakyIntegrator
    from wavedriver_control.model.loop_sim import LoopTiming, simulate
    from wavedriver_sim.physics.telescope_model import TelescopeConfig, TelescopeModel
    from wavedriver_wfs.sensors.registry import make_sensor
    from wavedriver_wfs.studies.noise import image_response

    run = launch(ros_env, tmp_path / "bag", "default", "--duration", "4", *FAST_NGS,
                 "--set", "m1_metrology_loop.gain=0.0", "--set", "lgs_wfs.photon_noise=false",
                 "--set", "hbdm_loop.gain=1.0", "--set", "hbdm_loop.leak=0.97")
    assert run.returncode == 0, run.stderr
    graph = read_bag(tmp_path / "bag").streams["/telescope/residual"].values[:, :111]

    cfg = TelescopeConfig(n_segment_modes=111, base_rate_hz=100.0, subframes=10, m1_ratio=10, hbdm=True,
                          tau_s=1.5e-3, duration_s=4.0, seed=1, segment_wfe_m=100e-12, ttf_wfe_m=100e-12,
                          f0_hz=2.0, alpha=-2.0)
    disturbance = TelescopeModel(cfg).disturbance[:, :111].astype(float)
    ref = simulate(LeakyIntegrator(111, gain=1.0, leak=0.97), disturbance, LoopTiming(0.01, 10, 1.5e-3))
    reference = ref.residual.reshape(-1, 10, 111).mean(axis=1)

    sensor = make_sensor("zwfs", "eac1", "segments", 24)
    seen = sensor.reconstructor.linear.command_matrix @ image_response(sensor)  # ~ identity but global piston
    # Measured: agreement to 5e-6 of the residual's rms, the round-off of the WFS frame path's
    # single-precision matrices (5e-14 when they were double); a frame's slip would be ~1e-1.
    np.testing.assert_allclose(graph @ seen.T, reference @ seen.T, rtol=0, atol=3e-5 * np.std(reference))
    assert np.std(graph @ seen.T) < 0.3 * np.std(disturbance)


def test_a_run_without_the_recorder_completes(tmp_path, ros_env):
    """--no-record: every node's parameter section carries the same default recorded_topics list."""
    run = launch(ros_env, tmp_path / "bag", "m1_only", "--duration", "2", "--no-record")
    assert run.returncode == 0, run.stderr
    assert "nodes m1_metrology_loop, telescope;" in run.stderr.splitlines()[0] and not (tmp_path / "bag").exists()


def test_bag_topics_exclude_and_a_compression_preset_record_less(tmp_path, ros_env):
    """--bag-topics / --bag-exclude regexes over the full names, a rosbag2 preset; the analysis' needs are named."""
    import zstandard
    from mcap.records import Chunk
    from mcap.stream_reader import StreamReader

    run = launch(ros_env, tmp_path / "bag", "m1_only", "--duration", "3", "--bag-topics", "^/telescope/",
                 "--bag-topics", "^/clock$", "--bag-exclude", "disturbance", "--bag-compression", "zstd_small")
    assert run.returncode == 0, run.stderr
    assert "note: the bag will not hold scenario, telescope/disturbance: 'wavedriver analyze' needs them" in run.stderr
    bag = read_bag(tmp_path / "bag")
    assert set(bag.topic_counts) == {"/telescope/residual", "/telescope/m1_error", "/clock"}
    assert bag.topic_counts["/telescope/residual"] == bag.topic_counts["/clock"] == 30
    assert bag.custom_data["wavedriver_bag_compression"] == "zstd_small"
    with open(next((tmp_path / "bag").glob("*.mcap")), "rb") as f:
        chunks = [r for r in StreamReader(f, emit_chunks=True).records if isinstance(r, Chunk)]
    assert chunks and all(zstandard.ZstdCompressor(level=19).compress(zstandard.decompress(c.data)) == c.data
                          for c in chunks)


@pytest.mark.parametrize("args, message", [
    (["--bag-topics", "(residual"], "--bag-topics '(residual' is not a valid regular expression"),
    (["--bag-exclude", "*"], "--bag-exclude '*' is not a valid regular expression"),
    (["--bag-topics", "^/nope"], "--bag-topics '^/nope' matches none of the run's topics: /clock, /scenario"),
    (["--bag-exclude", "."], "no topic left to record"),
])
def test_bad_bag_topic_regexes_are_refused_before_any_node_starts(tmp_path, ros_env, args, message):
    run = launch(ros_env, tmp_path / "bag", "m1_only", *args, timeout=60)
    assert run.returncode == 2 and message in run.stderr, run.stderr
    assert "ROS_DOMAIN_ID" not in run.stderr and not (tmp_path / "bag").exists()
