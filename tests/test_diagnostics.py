"""/diagnostics during a run: a plain rclpy subscriber (conftest.RosListener) reads every node's report live;
the recorder keeps them in the bag by default; a loop whose residual runs away is flagged diverging."""
from __future__ import annotations

import time

import pytest

pytest.importorskip("rclpy")
pytest.importorskip("diagnostic_msgs.msg")

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: E402

from conftest import RosListener, fresh_ros_env  # noqa: E402
from graph_runs import FAST_NGS, launch, start  # noqa: E402
from wavedriver_control.model.loop_defaults import NODE_DEFAULTS  # noqa: E402
from wavedriver_sim.bag.read import BagReader  # noqa: E402
from wavedriver_sim.graph import diagnostics  # noqa: E402
from wavedriver_sim.graph.messages import cdr_leading_stamp_ns  # noqa: E402

pytestmark = pytest.mark.graph

NODES = {"recorder", "lgs_spacecraft", "lgs_wfs", "pl_wfs", "m1_metrology_loop", "hbdm_loop", "telescope"}
COMMON = ("lifecycle_state", "frame", "stamp_s", "rate_sim_hz", "rate_wall_hz", "real_time_factor", "lag_s",
          "lag_frames")
DURATION_S = 4.0
PERIOD = ["--set", "/**.diagnostics_period_s=0.2"]


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    """A short composed run of the default scenario with reports every 0.2 s, read live and from its bag."""
    env = fresh_ros_env()
    bag = tmp_path_factory.mktemp("diag") / "bag"
    listener = RosListener(env, "/diagnostics", DiagnosticArray)
    try:
        proc = start(env, bag, "default", "--duration", str(DURATION_S), "--composed", *FAST_NGS, *PERIOD)
        _, err = proc.communicate(timeout=300)
        time.sleep(0.3)
    finally:
        listener.close()
    assert proc.returncode == 0, err
    return [(received, msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec, list(msg.status))
            for received, msg in listener.got], bag


def _by_node(got) -> dict[str, list[tuple[int, DiagnosticStatus]]]:
    out: dict[str, list] = {}
    for _, stamp, statuses in got:
        for status in statuses:
            out.setdefault(status.name, []).append((stamp, status))
    return out


def _values(status) -> dict[str, str]:
    return {kv.key: kv.value for kv in status.values}


def test_every_node_reports_live_stamped_in_simulated_time(live):
    got, _ = live
    reports = _by_node(got)
    assert NODES <= set(reports), sorted(reports)
    for name in NODES:
        stamps = [s for s, _ in reports[name]]
        assert len(stamps) >= 2, name
        assert stamps == sorted(stamps) and 0 <= stamps[0] and stamps[-1] <= DURATION_S * 1e9, (name, stamps)
        states = set()
        for _, status in reports[name]:
            values = _values(status)
            assert list(values)[:len(COMMON)] == list(COMMON), (name, list(values))
            assert status.hardware_id == "/"  # the graph's namespace
            states.add(values["lifecycle_state"])
        assert "active" in states, (name, states)
    # the telescope owns the clock: its report is stamped with its newest frame's end and it lags nothing
    for stamp, status in reports["telescope"]:
        values = _values(status)
        if int(values["frame"]) >= 0:
            assert round(float(values["stamp_s"]) * 1e9) == stamp and values["lag_s"] == "0"
            assert float(values["rate_sim_hz"]) in (0.0, 100.0) and values["n_frames"] == "400"


def test_loops_report_controller_and_divergence_and_the_sensors_their_noise(live):
    got, _ = live
    reports = _by_node(got)
    hbdm = _values(reports["hbdm_loop"][-1][1])
    gain, leak = NODE_DEFAULTS["hbdm_segments"]
    assert hbdm["controller"] == "integrator" and float(hbdm["gain"]) == pytest.approx(gain, rel=1e-5)
    assert float(hbdm["leak"]) == pytest.approx(leak, rel=1e-5)
    assert hbdm["diverging"] == hbdm["segments_diverging"] == hbdm["ttf_diverging"] == "false"
    assert float(hbdm["stroke_rms_pm"]) > 0 and float(hbdm["stroke_peak_pm"]) >= float(hbdm["stroke_rms_pm"])
    assert reports["hbdm_loop"][-1][1].level == DiagnosticStatus.OK
    m1 = _values(reports["m1_metrology_loop"][-1][1])
    assert m1["diverging"] == "false" and m1["mode"] == "offload" and float(m1["rate_sim_hz"]) in (0.0, 10.0)
    lgs = _values(reports["lgs_wfs"][-1][1])
    assert float(lgs["photons_per_frame"]) > 1e9 and 0 < float(lgs["sigma_n_segments_pm"]) < 10
    pl = _values(reports["pl_wfs"][-1][1])
    assert float(pl["photons_per_frame"]) > 0 and float(pl["sigma_n_pm"]) > 0
    lags = [float(_values(s)["lag_s"]) for _, s in reports["lgs_spacecraft"] if _values(s)["frame"] != "-1"]
    assert min(lags) < 0 and max(lags) <= 0  # it publishes ahead (and stops with the run's last frame)


def test_the_recorder_reports_each_topic_against_the_manifests_counts(live):
    got, _ = live
    reports = _by_node(got)
    residual = [_values(s) for _, s in reports["recorder: /telescope/residual"]]
    assert {v["expected"] for v in residual} == {"400"}
    assert all(int(v["messages"]) <= 400 and int(v["expected_now"]) <= 400 for v in residual)
    assert max(int(v["messages"]) for v in residual) > 0 and int(residual[-1]["bytes"]) > 0
    for topic in ("/diagnostics", "/run_status"):  # no fixed count (per: none)
        last = _values(reports[f"recorder: {topic}"][-1][1])
        assert last["expected"] == last["behind"] == "none" and int(last["messages"]) > 0, topic
    assert _values(reports["recorder: /scenario"][-1][1])["expected"] == "1"


def test_the_bag_holds_the_diagnostics_by_default_at_their_simulated_stamps(live):
    _, bag = live
    reader = BagReader(bag)
    topic = reader.topics["/diagnostics"]
    assert topic.msgtype == "diagnostic_msgs/msg/DiagnosticArray" and topic.count > 0
    assert "DiagnosticStatus[] status" in topic.schema
    names = set()
    for _, _, log_ns, data in reader.messages(["/diagnostics"]):
        assert log_ns == cdr_leading_stamp_ns(data)  # log time = the report's simulated stamp
        names |= {s.name for s in diagnostics.decode(data)}
    assert NODES <= names


def test_a_residual_that_runs_away_is_flagged_diverging(tmp_path, ros_env):
    """The HBDM alone on a fast segment drift it cannot hold (100 pm range): its residual runs away.  60 s
    simulated: a window is a report period of wall time, so on a fast machine the first (best) window already
    holds the saturation's start (0.5 s); the residual then has to grow well past 10x that window's rms (at 20x
    real time, windows of 270 pm rms at first and 4100 pm at 30 s: too close to 10x for 30 s runs)."""
    run = launch(ros_env, tmp_path / "bag", "default", "--duration", "60", "--composed", *FAST_NGS, *PERIOD,
                 "--set", "m1_metrology_loop.mode=off", "--set", "/**.hbdm_stroke_pm=100",
                 "--set", "telescope.segment_drift_pm_per_s=200")
    assert run.returncode == 0, run.stderr
    flags = []
    for _, _, _, data in BagReader(tmp_path / "bag").messages(["/diagnostics"]):
        for status in diagnostics.decode(data):
            if status.name == "hbdm_loop":
                values = dict(status.values)
                flags.append((values["diverging"], values["segments_diverging"], status.level))
    assert flags[0][0] == "false" and ("true", "true", diagnostics.ERROR) in flags, flags


def test_without_reports_the_run_records_no_diagnostics(tmp_path, ros_env):
    run = launch(ros_env, tmp_path / "bag", "m1_only", "--duration", "3", "--set", "/**.diagnostics_period_s=0",
                 timeout=120)
    assert run.returncode == 0, run.stderr
    topics = BagReader(tmp_path / "bag").topics
    assert "/diagnostics" not in topics and topics["/telescope/residual"].count == 30
