"""``wavedriver play``: a plain rclpy subscriber on sim time receives a bag's messages in order on
the bag's clock; recorded QoS (a latched topic reaches a late transient-local subscriber); bad
and truncated bags."""
from __future__ import annotations

import json
import re
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from conftest import REPO, fresh_ros_env, replay_bag

pytest.importorskip("rclpy")
pytest.importorskip("wavedriver_msgs.msg")


from wavedriver_sim.bag.play import Pacer, QosSpec, namespaced  # noqa: E402

pytestmark = pytest.mark.graph

FRAME_NS = 10_000_000
N = 150  # 1.5 s of bag time
LISTENER = textwrap.dedent("""
    import json, sys, time
    import rclpy
    from rclpy.parameter import Parameter
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import String
    from wavedriver_msgs.msg import ModalCoefficients

    ns, n = sys.argv[1], int(sys.argv[2])
    rclpy.init()
    remap = ["--ros-args", "-r", f"/clock:=/{ns}/clock"] if ns else None
    node = rclpy.create_node("listener", cli_args=remap,
                             parameter_overrides=[Parameter("use_sim_time", Parameter.Type.BOOL, True)])
    got, scenario = [], []
    def on_residual(m):
        got.append((m.frame, m.header.stamp.sec * 10**9 + m.header.stamp.nanosec,
                    node.get_clock().now().nanoseconds))
    prefix = f"/{ns}" if ns else ""
    node.create_subscription(ModalCoefficients, prefix + "/telescope/residual", on_residual,
                             QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
    node.create_subscription(String, prefix + "/wavedriver/scenario", lambda m: scenario.append(m.data),
                             QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                                        durability=DurabilityPolicy.TRANSIENT_LOCAL))
    print("ready", flush=True)
    deadline = time.monotonic() + 40
    while len(got) < n and time.monotonic() < deadline:
        rclpy.spin_once(node, timeout_sec=0.05)
    end = time.monotonic() + 1.0  # let the last /clock ticks arrive
    while time.monotonic() < end:
        rclpy.spin_once(node, timeout_sec=0.05)
    print(json.dumps({"got": got, "scenario": scenario, "clock_end": node.get_clock().now().nanoseconds}))
""")


def _play(*args, env=None, timeout=60) -> subprocess.CompletedProcess:
    return subprocess.run([str(REPO / "wavedriver"), "play", *map(str, args)], env=env or fresh_ros_env(),
                          capture_output=True, text=True, timeout=timeout)


def _listen_while_playing(bag: Path, namespace: str, *play_args,
                          n: int = N) -> tuple[dict, subprocess.CompletedProcess]:
    env = fresh_ros_env()
    listener = subprocess.Popen([sys.executable, "-c", LISTENER, namespace, str(n)], env=env,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert listener.stdout.readline().strip() == "ready"
        played = _play(bag, "--wait-for", "/telescope/residual", "/wavedriver/scenario", "/clock", *play_args,
                       env=env)
        out, err = listener.communicate(timeout=60)
    finally:
        listener.kill()
    assert played.returncode == 0, played.stderr
    return json.loads(out.strip().splitlines()[-1]), played


@pytest.mark.parametrize("namespace", ["", "run1"])
def test_sim_time_subscriber_gets_the_bag_in_order_on_its_clock(tmp_path, namespace):
    bag = replay_bag(tmp_path / "bag", N, FRAME_NS)
    args = ("--namespace", namespace) if namespace else ()
    seen, played = _listen_while_playing(bag, namespace, *args)
    frames = [f for f, _, _ in seen["got"]]
    assert frames == list(range(N))  # all of them, in order
    assert seen["scenario"] == ['{"seed": 5}']  # latched: recorded transient-local QoS
    assert seen["clock_end"] == N * FRAME_NS  # the node's clock ends at the bag's last time
    clocks = [c for _, _, c in seen["got"]]
    assert clocks == sorted(clocks)  # the subscriber's clock only moves forward
    # on receipt the clock has reached (nearly) the message's time; on a loaded machine the subscriber may take
    # a message after the next few /clock ticks (CI: 35 of 150 messages 10-30 ms behind), so 0.1 s of delivery
    # latency at 1x is allowed past it
    late = [(f, s, c) for f, s, c in seen["got"] if not s - 0.3e9 <= c <= s + 0.1e9]
    assert len(late) <= N // 10, late[:5]
    assert f"played {N + 1} messages on 2 topics" in played.stdout  # recorded /clock not replayed


def test_start_offset_and_playback_duration_play_a_window_of_the_bag(tmp_path):
    """As ros2 bag play: 0.5 s after the bag's first message (the scenario, at 0), 0.3 s of bag time."""
    bag = replay_bag(tmp_path / "bag", N, FRAME_NS)
    seen, played = _listen_while_playing(bag, "", "--start-offset", "0.5", "--playback-duration", "0.3", n=31)
    assert [f for f, _, _ in seen["got"]] == list(range(49, 80))  # stamps 0.50 .. 0.80 s
    assert seen["scenario"] == []  # at 0, before the window
    assert seen["clock_end"] == 80 * FRAME_NS
    assert "played 31 messages on 2 topics (1.500 s of bag time, 0.300 s of it from 0.5 s)" in played.stdout


def test_loop_plays_the_window_again_until_interrupted(tmp_path):
    bag = replay_bag(tmp_path / "bag", N, FRAME_NS)
    env = fresh_ros_env()
    listener = subprocess.Popen([sys.executable, "-c", LISTENER, "", "60"], env=env, stdout=subprocess.PIPE,
                                stderr=subprocess.PIPE, text=True)
    play = None
    try:
        assert listener.stdout.readline().strip() == "ready"
        play = subprocess.Popen([str(REPO / "wavedriver"), "play", str(bag), "--loop", "--rate", "5",
                                 "--playback-duration", "0.195", "--wait-for", "/telescope/residual"], env=env,
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        out, _ = listener.communicate(timeout=60)
        play.send_signal(signal.SIGINT)
        played_out, played_err = play.communicate(timeout=30)
    finally:
        listener.kill()
        if play is not None and play.poll() is None:
            play.kill()
    frames = [f for f, _, _ in json.loads(out.strip().splitlines()[-1])["got"]]
    assert frames[:60] == list(range(19)) * 3 + [0, 1, 2]  # stamps 0.01 .. 0.19 s, again and again
    assert play.returncode == 0, played_err  # Ctrl-C is how a loop ends
    assert re.search(r"played \d+ messages on 2 topics \(1\.500 s of bag time, 0\.195 s of it from 0 s, "
                     r"\d+ loops\) in [\d.]+ s \(interrupted\)", played_out), played_out


def test_truncated_bag_plays_as_far_as_it_goes(tmp_path):
    from wavedriver_sim.bag import read as bag_io
    bag = replay_bag(tmp_path / "cut", 3000, FRAME_NS, chunk_size=16 * 1024)
    (bag / "metadata.yaml").unlink()
    mcap = next(bag.glob("*.mcap"))
    mcap.write_bytes(mcap.read_bytes()[: mcap.stat().st_size // 2])
    recovered = [m for m in bag_io.iter_raw(bag, notes=[]) if m[0] != "/clock"]
    result = _play(bag, "--rate", "0", "--json")
    assert result.returncode == 0, result.stderr
    summary = json.loads(result.stdout)
    assert summary["messages"] == len(recovered) > 0
    assert any("truncated" in n and "the rest is lost" in n for n in summary["notes"])
    assert "truncated" in result.stderr


@pytest.mark.parametrize("damage", ["missing", "garbage", "topic", "rate", "offset", "past", "duration"])
def test_bad_input_exits_2_naming_it(tmp_path, damage):
    bag = tmp_path / "bad"
    args: list = [bag]
    expect = str(bag)
    if damage == "garbage":
        bag.mkdir()
        (bag / "bad_0.mcap").write_bytes(b"this is no bag" * 20)
        expect = "bad_0.mcap is not an MCAP file"
    elif damage == "topic":
        replay_bag(bag, 3, FRAME_NS)
        args += ["--topics", "/nope"]
        expect = "/nope not in bag"
    elif damage == "rate":
        replay_bag(bag, 3, FRAME_NS)
        args += ["--rate", "-1"]
        expect = "--rate -1 must be >= 0"
    elif damage == "offset":
        replay_bag(bag, 3, FRAME_NS)
        args += ["--start-offset", "-1"]
        expect = "--start-offset -1 s must be >= 0"
    elif damage == "past":
        replay_bag(bag, 3, FRAME_NS)
        args += ["--start-offset", "5"]
        expect = "--start-offset 5 s is past the end of the bag (0.03 s of bag time)"
    elif damage == "duration":
        replay_bag(bag, 3, FRAME_NS)
        args += ["--playback-duration", "0"]
        expect = "--playback-duration 0 s must be > 0"
    result = _play(*args)
    assert result.returncode == 2 and expect in result.stderr and "Traceback" not in result.stderr, result.stderr


def test_pacer_scales_log_times_by_the_rate():
    now = [100.0]
    slept: list[float] = []

    def sleep(s):
        slept.append(s)
        now[0] += s

    pacer = Pacer(2.0, sleep=sleep, clock=lambda: now[0])
    for t in (5 * 10**9, 6 * 10**9, 6 * 10**9, 9 * 10**9):
        pacer.wait(t)
    assert slept == [0.5, 1.5]  # 1 s and 3 s of bag time at 2x
    fast = Pacer(0.0, sleep=sleep, clock=lambda: now[0])
    fast.wait(0)
    fast.wait(10**12)
    assert slept == [0.5, 1.5]


def test_recorded_qos_and_namespace_mapping():
    assert QosSpec.from_recorded([{"history": "keep_all", "depth": 0, "reliability": "reliable",
                                   "durability": "transient_local"}]) == QosSpec("keep_all", 10, "reliable",
                                                                                 "transient_local")
    assert QosSpec.from_recorded([{"history": "unknown", "depth": 0, "reliability": "unknown",
                                   "durability": "unknown"}]) == QosSpec()
    assert namespaced("/clock", "/a/b/") == "/a/b/clock" and namespaced("/x", "") == "/x"
