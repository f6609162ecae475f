"""Recorder node over real DDS: separate publisher and recorder processes, bag read back with rosbags."""
from __future__ import annotations

import json
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rclpy")
pytest.importorskip("wavedriver_msgs.msg")

from rosbags.rosbag2 import Reader  # noqa: E402

from conftest import REPO
from wavedriver_sim.bag import read as bag_io  # noqa: E402

pytestmark = pytest.mark.graph

SCENARIO = {"seed": 7, "base_rate_hz": 100.0, "n_segment_modes": 2}

# A stand-in telescope written with plain rclpy (no project code): drives the recorder's lifecycle
# through the standard lifecycle_msgs services (configure, activate), publishes the scenario and
# ModalCoefficients frames k = 0.. with coefficients [k, -2k, 3.5] pm on telescope/residual, then per mode:
#   done N: N frames, then run_status COMPLETE; waits for the recorder's own COMPLETE
#   stream: frames at ~1 kHz until killed (prints "streaming" once started)
PUBLISHER = textwrap.dedent("""
    import json, sys, time
    import rclpy
    from lifecycle_msgs.msg import Transition
    from lifecycle_msgs.srv import ChangeState
    from rclpy.clock import Clock, ClockType
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    from wavedriver_msgs.msg import ModalCoefficients, RunStatus, Scenario

    mode, n = sys.argv[1], int(sys.argv[2])
    lockstep = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.VOLATILE)
    latched = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    rclpy.init()
    node = rclpy.create_node("fake_telescope")
    pub = node.create_publisher(ModalCoefficients, "telescope/residual", lockstep)
    pub_scn = node.create_publisher(Scenario, "scenario", latched)
    pub_status = node.create_publisher(RunStatus, "run_status", latched)
    done = []
    node.create_subscription(RunStatus, "run_status",
                             lambda m: done.append(m) if m.node == "/recorder" else None, latched)
    change = node.create_client(ChangeState, "/recorder/change_state")
    if not change.wait_for_service(timeout_sec=30):
        sys.exit("no /recorder/change_state service")
    for transition in (Transition.TRANSITION_CONFIGURE, Transition.TRANSITION_ACTIVATE):
        future = change.call_async(ChangeState.Request(transition=Transition(id=transition)))
        rclpy.spin_until_future_complete(node, future, timeout_sec=30)
        if not future.result().success:
            sys.exit(f"transition {transition} refused")
    t0 = time.monotonic()
    while pub.get_subscription_count() == 0:
        rclpy.spin_once(node, timeout_sec=0.01)
        if time.monotonic() - t0 > 20:
            sys.exit("recorder never subscribed")
    pub_scn.publish(Scenario(name="test", parameters_json=json.dumps(%(scenario)s)))

    def frame(k):
        m = ModalCoefficients(frame=k, basis="test_basis", first_mode=3,
                              coefficients=[k * 1e-12, -2 * k * 1e-12, 3.5e-12])
        m.header.stamp.sec, m.header.stamp.nanosec = divmod((k + 1) * 10_000_000, 1_000_000_000)
        m.header.frame_id = "pupil"
        return m

    if mode == "done":
        for k in range(n):
            pub.publish(frame(k))
        status = RunStatus(node="/telescope", state=RunStatus.COMPLETE, frame=n, n_frames=n, duration=n / 100)
        status.header.stamp.sec, status.header.stamp.nanosec = divmod(n * 10_000_000, 1_000_000_000)
        pub_status.publish(status)
        end = time.monotonic() + 20
        while not done and time.monotonic() < end:
            rclpy.spin_once(node, timeout_sec=0.05)
        print("recorder status:", f"{done[-1].message} (state {done[-1].state})" if done else "none", flush=True)
    else:
        k = 0
        def tick():
            global k
            pub.publish(frame(k))
            k += 1
            if k == 1:
                print("streaming", flush=True)
        node.create_timer(0.001, tick, clock=Clock(clock_type=ClockType.STEADY_TIME))
        rclpy.spin(node)
""") % {"scenario": repr(SCENARIO)}
TOPICS = "topics:=['telescope/residual','scenario','run_status']"


def _recorder_cmd(bag: Path, frames: int, *extra: str, installed: bool = False) -> list[str]:
    """The recorder of a run of ``frames`` frames at 100 Hz (M1 loop only), recording residual, scenario, status."""
    exe = [str(REPO / "install/lib/wavedriver_sim/recorder")] if installed else [
        sys.executable, "-m", "wavedriver_sim.bag.recorder"]
    return [*exe, "--ros-args", "-p", f"bag_path:={bag}", "-p", TOPICS, "-p", "use_sim_time:=true",
            "-p", "hbdm_rate_hz:=0.0", "-p", "m1_rate_hz:=100.0", "-p", f"duration_s:={frames / 100}", *extra]


def _start(cmd: list[str], env: dict[str, str]) -> subprocess.Popen:
    """Start a process on the test's own ROS domain (``ros_env``: loopback only)."""
    return subprocess.Popen(cmd, env={**env, "PYTHONUNBUFFERED": "1"}, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)


def _publisher(env: dict[str, str], *args: str) -> subprocess.Popen:
    return _start([sys.executable, "-c", PUBLISHER, *args], env)


def _finish(proc: subprocess.Popen, timeout: float = 20.0) -> tuple[int, str]:
    try:
        out, _ = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, _ = proc.communicate()
        pytest.fail(f"process did not exit: {' '.join(proc.args[:4])}\n{out}")
    return proc.returncode, out


def _check_frames(bag: Path) -> bag_io.ModalStream:
    data = bag_io.read_bag(bag)
    assert data.scenario == SCENARIO
    s = data.streams["/telescope/residual"]
    n = s.n_frames
    assert n > 0 and np.array_equal(s.frame, np.arange(n))
    assert s.basis == "test_basis" and s.first_mode == 3
    k = np.arange(n) * 1e-12
    np.testing.assert_array_equal(s.values, np.column_stack([k, -2 * k, np.full(n, 3.5e-12)]))
    np.testing.assert_allclose(s.stamp, (np.arange(n) + 1) * 0.01, atol=1e-12)
    return s


def _record_until_done(cmd, env, n: int):
    """Run the recorder while the stand-in sends n frames then COMPLETE; (publisher's output, recorder's log)."""
    rec = _start(cmd, env)
    pub = _publisher(env, "done", str(n))
    try:
        _, pub_out = _finish(pub, timeout=60)
    finally:
        rec.send_signal(signal.SIGINT)
        _, rec_out = _finish(rec)
    return pub_out, rec_out


def test_complete_run_closes_bag_with_every_message_on_one_timeline(tmp_path, ros_env):
    bag, n = tmp_path / "run", 60
    pub_out, rec_out = _record_until_done(_recorder_cmd(bag, n, installed=True), ros_env, n)
    assert "recorder status: every expected message recorded" in pub_out, pub_out + rec_out
    assert f"bag closed: {bag}" in rec_out
    s = _check_frames(bag)
    assert s.n_frames == n
    with Reader(bag) as reader:  # plain rosbags: metadata, custom data and bag timestamps
        counts = {c.topic: c.msgcount for c in reader.connections}
        assert counts == {"/telescope/residual": n, "/scenario": 1, "/run_status": 1}
        assert json.loads(reader.storage.metadata.custom[bag_io.SCENARIO_KEY]) == SCENARIO
        stamps = {c.topic: sorted(t for _, t, _ in reader.messages(connections=[c])) for c in reader.connections}
    assert stamps["/telescope/residual"] == [(k + 1) * 10_000_000 for k in range(n)]  # header stamp (simulated)
    assert stamps["/run_status"] == [n * 10_000_000] and stamps["/scenario"] == [0]  # control topics too


def test_short_run_names_the_short_topic(tmp_path, ros_env):
    bag, n = tmp_path / "short", 15
    pub_out, rec_out = _record_until_done(_recorder_cmd(bag, n + 2, "-p", "done_timeout_s:=0.3"), ros_env, n)
    assert f"still short: /telescope/residual {n}/{n + 2} (state 3)" in pub_out, pub_out + rec_out  # FAILED
    assert _check_frames(bag).n_frames == n


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_signal_mid_run_leaves_readable_bag(tmp_path, ros_env, sig):
    bag = tmp_path / "interrupted"
    rec = _start(_recorder_cmd(bag, 100000), ros_env)
    pub = _publisher(ros_env, "stream", "0")
    try:
        deadline = time.monotonic() + 20
        while pub.stdout.readline().strip() != "streaming":
            assert pub.poll() is None and time.monotonic() < deadline, "publisher did not start"
        time.sleep(0.7)  # messages are flowing into the bag while the signal lands
        rec.send_signal(sig)
        code, out = _finish(rec, timeout=10)
    finally:
        pub.kill()
        pub.communicate()
    assert code == 0, out
    assert f"{sig.name}: closing the bag" in out
    assert (bag / "metadata.yaml").is_file()
    assert _check_frames(bag).n_frames > 10


# The recorder node in this process, configured (bag open), with the stop-signal handling of every node
# process; a SIGTERM lands inside the bag's close (a killed launcher's parent-death signal does so).
SIGNAL_DURING_CLOSE = textwrap.dedent("""
    import os, signal, sys
    from wavedriver_sim.graph import node as ros_common
    from wavedriver_sim.bag.recorder import RecorderNode
    ros_common.init_process(sys.argv)
    node = RecorderNode()
    node.trigger_configure()
    writer = node.writer
    close = writer.close
    def close_with_a_signal():
        os.kill(os.getpid(), signal.SIGTERM)  # its Python handler runs here, inside the close
        close()
    writer.close = close_with_a_signal
    node.close()
    print("close: returned; stop requested by", ros_common.STOP.signal_name)
""")


def test_a_signal_during_the_close_leaves_a_closed_bag(tmp_path, ros_env):
    """The close is never interrupted: the signal is recorded as a stop request."""
    bag = tmp_path / "signalled"
    cmd = [sys.executable, "-c", SIGNAL_DURING_CLOSE, *_recorder_cmd(bag, 10)[3:]]
    code, out = _finish(_start(cmd, ros_env))
    assert code == 0, out
    assert "close: returned; stop requested by SIGTERM" in out, out
    with Reader(bag) as reader:  # a whole bag: metadata and the .mcap's summary, no message yet
        assert {c.topic for c in reader.connections} == {"/telescope/residual", "/scenario", "/run_status"}


def test_existing_bag_path_refused(tmp_path, ros_env):
    bag = tmp_path / "exists"
    bag.mkdir()
    (bag / "keep.txt").write_text("not a bag")
    code, out = _finish(_start(_recorder_cmd(bag, 10), ros_env))
    assert code == 2
    assert "exists already; refusing to overwrite" in out
    assert sorted(p.name for p in bag.iterdir()) == ["keep.txt"]


def test_a_bag_its_writer_process_cannot_create_fails_the_activation(tmp_path, ros_env):
    """The child creates the bag after configure returned; the recorder's activation waits for it and refuses."""
    (tmp_path / "file").write_text("")
    pub_out, rec_out = _record_until_done(_recorder_cmd(tmp_path / "file" / "bag", 10), ros_env, 1)
    assert "transition 3 refused" in pub_out, pub_out + rec_out  # TRANSITION_ACTIVATE
    assert "activate failed: cannot create bag" in rec_out and "Not a directory" in rec_out, rec_out


def test_bad_topic_entry_refused(tmp_path, ros_env):
    bag = tmp_path / "never"
    code, out = _finish(_start([sys.executable, "-m", "wavedriver_sim.bag.recorder", "--ros-args",
                                "-p", f"bag_path:={bag}", "-p", "topics:=['x/nope']", "-p", "use_sim_time:=true"],
                               ros_env))
    assert code == 2 and "'x/nope' is not a manifest topic" in out
    assert not bag.exists()
