"""Live Foxglove view: a WebSocket client speaking the Foxglove protocol (``websockets``,
subprotocol foxglove.sdk.v1, the one foxglove-sdk 0.30 accepts) subscribes to the residual while
``play --foxglove`` serves a bag, and while the bridge node serves a live publisher; it decodes
the messages with the schema the server advertised (mcap_ros2's decoder, no project code).
Ports in use are refused naming the port; the shipped layout names fields that exist."""
from __future__ import annotations

import asyncio
import json
import os
import re
import socket
import struct
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from conftest import REPO, free_port, fresh_ros_env, replay_bag

pytest.importorskip("rclpy")
pytest.importorskip("wavedriver_msgs.msg")
websockets = pytest.importorskip("websockets")

from mcap_ros2._dynamic import generate_dynamic  # noqa: E402

from wavedriver_sim.errors import InputError  # noqa: E402
from wavedriver_sim.graph.foxglove import check_port_free, layout  # noqa: E402

pytestmark = pytest.mark.graph

SUBPROTOCOL = "foxglove.sdk.v1"
RESIDUAL = "/telescope/residual"
FRAME_NS = 10_000_000


async def _connect(port: int, timeout: float):
    """A Foxglove WebSocket connection to 127.0.0.1:``port``, retried while the server starts."""
    deadline = time.monotonic() + timeout
    while True:
        try:
            ws = await websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=[SUBPROTOCOL], max_size=None)
            break
        except OSError:
            assert time.monotonic() < deadline, "server never came up"
            await asyncio.sleep(0.1)
    return ws


async def _subscribe(port: int, topic: str, n: int, timeout: float = 40.0) -> tuple[dict, list[tuple[int, bytes]]]:
    """Connect (retrying while the server starts), subscribe to ``topic`` once advertised, collect
    ``n`` messages (log time, payload); returns the advertised channel and the messages."""
    deadline = time.monotonic() + timeout
    ws = await _connect(port, timeout)
    channel, got = None, []
    async with ws:
        assert ws.subprotocol == SUBPROTOCOL
        while len(got) < n:
            frame = await asyncio.wait_for(ws.recv(), timeout=max(0.1, deadline - time.monotonic()))
            if isinstance(frame, str):
                msg = json.loads(frame)
                if msg["op"] == "advertise" and channel is None:
                    channel = next((c for c in msg["channels"] if c["topic"] == topic), None)
                    if channel is not None:
                        await ws.send(json.dumps({"op": "subscribe",
                                                  "subscriptions": [{"id": 7, "channelId": channel["id"]}]}))
            elif frame[0] == 0x01:  # message data: subscription id, log time, payload
                sub_id, log_time = struct.unpack_from("<IQ", frame, 1)
                assert sub_id == 7
                got.append((log_time, frame[13:]))
    return channel, got


def _decode(channel: dict, payloads) -> list:
    assert channel["encoding"] == "cdr" and channel["schemaEncoding"] == "ros2msg"
    decoder = generate_dynamic(channel["schemaName"], channel["schema"])[channel["schemaName"]]
    return [decoder(p) for p in payloads]


def test_play_serves_the_bag_live(tmp_path):
    bag = replay_bag(tmp_path / "bag", 300, FRAME_NS)
    port = free_port()
    play = subprocess.Popen([str(REPO / "wavedriver"), "play", str(bag), "--foxglove", "--foxglove-port", str(port),
                             "--delay", "4"], env=fresh_ros_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    try:
        channel, got = asyncio.run(_subscribe(port, RESIDUAL, 50))
    finally:
        out, err = play.communicate(timeout=60)
    assert play.returncode == 0, err
    assert f"Foxglove WebSocket at ws://127.0.0.1:{port}" in err
    assert channel["schemaName"] == "wavedriver_msgs/msg/ModalCoefficients"
    assert "# m rms, one per mode" in channel["schema"]  # the .msg text, units kept
    msgs = _decode(channel, [p for _, p in got])
    frames = [m.frame for m in msgs]
    assert frames == list(range(frames[0], frames[0] + len(frames)))  # consecutive, in order
    for (log_time, _), m in zip(got, msgs, strict=True):
        assert log_time == (m.frame + 1) * FRAME_NS  # log time = the bag's (simulated) time
        assert list(m.coefficients) == [m.frame * 1e-12, 1e-12]


# ---- playback control and the connection graph (the Foxglove app's controls, as its protocol sends them) -----
PLAY, PAUSE = 0, 1  # PlaybackCommand
STATUS = {0: "playing", 1: "paused", 2: "buffering", 3: "ended"}  # PlaybackStatus


def _control(command: int, request_id: str, seek_ns: int | None = None, speed: float = 1.0) -> bytes:
    """A PlaybackControlRequest (client binary opcode 3): command u8, speed f32, had seek u8, seek time u64,
    request id (u32 length + UTF-8), little endian."""
    rid = request_id.encode()
    return struct.pack("<BBfBQI", 3, command, speed, seek_ns is not None, seek_ns or 0, len(rid)) + rid


def _state(frame: bytes) -> dict:
    """A PlaybackState (server binary opcode 5): status u8, current time u64, speed f32, did seek u8, request id."""
    status, current, speed, did_seek, n = struct.unpack_from("<BQfBI", frame, 1)
    return {"status": STATUS[status], "time_ns": current, "speed": speed, "did_seek": bool(did_seek),
            "request_id": frame[19:19 + n].decode()}


class Session:
    """One client connection: what it received so far, sorted by kind."""

    def __init__(self, ws):
        self.ws, self.info, self.channels, self.states, self.graph, self.data = ws, None, {}, {}, [], []

    async def pump(self, until, timeout: float = 30.0) -> None:
        """Handle incoming frames until ``until()`` holds (AssertionError after ``timeout`` s)."""
        deadline = time.monotonic() + timeout
        while not until():
            left = deadline - time.monotonic()
            assert left > 0, "timed out waiting for the server"
            try:
                frame = await asyncio.wait_for(self.ws.recv(), timeout=left)
            except asyncio.TimeoutError:
                continue
            if isinstance(frame, str):
                msg = json.loads(frame)
                if msg["op"] == "serverInfo":
                    self.info = msg
                elif msg["op"] == "advertise":
                    self.channels.update({c["topic"]: c for c in msg["channels"]})
                elif msg["op"] == "connectionGraphUpdate":
                    self.graph.append(msg)
            elif frame[0] == 0x01:
                _, log_time = struct.unpack_from("<IQ", frame, 1)
                self.data.append((time.monotonic(), log_time, frame[13:]))
            elif frame[0] == 0x05:
                state = _state(frame)
                self.states[state["request_id"]] = state

    async def quiet(self, seconds: float) -> None:
        """Handle frames for ``seconds``."""
        end = time.monotonic() + seconds
        await self.pump(lambda: time.monotonic() > end, timeout=seconds + 5)

    async def request(self, command: int, request_id: str, seek_ns: int | None = None, speed: float = 1.0) -> dict:
        await self.ws.send(_control(command, request_id, seek_ns, speed))
        await self.pump(lambda: request_id in self.states)
        return self.states[request_id]


async def _drive_playback(port: int, seek_ns: int) -> tuple[Session, list, list]:
    """Play a little, pause, let what is in flight arrive, seek to ``seek_ns`` while paused, resume at twice the
    speed; (the session, the messages after the resume, the connection-graph updates)."""
    ws = await _connect(port, 40.0)
    async with ws:
        s = Session(ws)
        await s.pump(lambda: s.info is not None and RESIDUAL in s.channels)
        await ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": 7, "channelId":
                                                                        s.channels[RESIDUAL]["id"]}]}))
        await ws.send(json.dumps({"op": "subscribeConnectionGraph"}))
        await s.pump(lambda: len(s.data) >= 20)
        paused = await s.request(PAUSE, "pause-1")
        assert paused["status"] == "paused" and not paused["did_seek"]
        await s.quiet(0.5)  # what was sent before the pause arrives
        before_seek = len(s.data)
        sought = await s.request(PAUSE, "seek-1", seek_ns)
        assert sought == {"status": "paused", "time_ns": seek_ns, "speed": 1.0, "did_seek": True,
                          "request_id": "seek-1"}
        await s.quiet(0.4)
        assert len(s.data) == before_seek, "messages while paused"
        start = len(s.data)  # (the first message may come before the reply: data and control are two queues)
        resumed = await s.request(PLAY, "play-1", speed=2.0)
        assert resumed["status"] == "playing" and resumed["speed"] == 2.0
        await s.pump(lambda: len(s.data) >= start + 30 and s.graph)
        return s, s.data[start:], s.graph


def test_playback_control_pauses_seeks_and_resumes_with_the_clock_following(tmp_path):
    """The app's controls over the protocol: after a pause and a seek back to frame 5, the messages start at
    that simulated time, in order; /clock (a plain rclpy subscriber) jumps there while paused."""
    from rosgraph_msgs.msg import Clock

    from conftest import RosListener

    bag = replay_bag(tmp_path / "bag", 1000, FRAME_NS)  # 10 s of bag time at --rate 1
    port = free_port()
    env = fresh_ros_env()
    clock = RosListener(env, "/clock", Clock, depth=1000)
    play = subprocess.Popen([str(REPO / "wavedriver"), "play", str(bag), "--foxglove", "--foxglove-port", str(port),
                             "--delay", "2"], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    seek_ns = 6 * FRAME_NS  # frame 5's stamp
    try:
        session, after, graph = asyncio.run(_drive_playback(port, seek_ns))
    finally:
        play.terminate()
        play.communicate(timeout=60)
        clock.close()
    caps = session.info["capabilities"]
    assert {"time", "playbackControl", "connectionGraph"} <= set(caps), caps
    assert session.info["dataStartTime"] == {"sec": 0, "nsec": 0}  # the window: the bag's first message..
    assert session.info["dataEndTime"] == {"sec": 10, "nsec": 0}   # ..its last
    msgs = _decode(session.channels[RESIDUAL], [p for _, _, p in after])
    assert [m.frame for m in msgs] == list(range(5, 5 + len(msgs)))  # from the seek time on
    assert [log for _, log, _ in after] == [(m.frame + 1) * FRAME_NS for m in msgs]
    assert max(log for _, log, _ in session.data[:20]) > seek_ns  # it had played past it: a seek back
    # /clock: the seek's time while paused, then on from there
    times = [(received, m.clock.sec * 10**9 + m.clock.nanosec) for received, m in clock.got]
    at_seek = [i for i, (_, t) in enumerate(times) if t == seek_ns]
    assert at_seek, "no /clock at the seek time"
    later = [t for _, t in times[at_seek[-1]:]]
    assert later == sorted(later) and later[-1] > seek_ns
    # the connection graph: this play node publishes the residual and /clock; our rclpy listener subscribes
    published = {t["name"]: t["publisherIds"] for u in graph for t in u.get("publishedTopics", [])}
    subscribed = {t["name"]: t["subscriberIds"] for u in graph for t in u.get("subscribedTopics", [])}
    assert "/wavedriver_play" in published[RESIDUAL] and "/wavedriver_play" in published["/clock"]
    assert "/test_listener" in subscribed["/clock"]


PUBLISHER = textwrap.dedent("""
    import sys, time
    import rclpy
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from wavedriver_msgs.msg import ModalCoefficients
    rclpy.init()
    node = rclpy.create_node("fake_telescope", namespace="/run2")
    pub = node.create_publisher(ModalCoefficients, "telescope/residual",
                                QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE))
    k = 0
    while rclpy.ok():
        m = ModalCoefficients(frame=k, basis="b", coefficients=[float(k), -1.0])
        m.header.stamp.sec, m.header.stamp.nanosec = divmod(k * 1_000_000, 1_000_000_000)
        pub.publish(m)
        k += 1
        time.sleep(0.005)
""")


def test_bridge_node_serves_a_live_topic():
    port = free_port()
    env = fresh_ros_env()
    pub = subprocess.Popen([sys.executable, "-c", PUBLISHER], env=env, stdout=subprocess.DEVNULL,
                           stderr=subprocess.DEVNULL)
    bridge = subprocess.Popen([str(REPO / "install/lib/wavedriver_sim/foxglove_bridge"), "--ros-args",
                               "-r", "__ns:=/run2", "-p", f"port:={port}",
                               "-p", "topics:=['telescope/residual:wavedriver_msgs/msg/ModalCoefficients']"],
                              env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        channel, got = asyncio.run(_subscribe(port, "/run2" + RESIDUAL, 30))
        published, subscribed, services = asyncio.run(_graph(port, "/run2" + RESIDUAL))
    finally:
        for proc in (bridge, pub):
            proc.terminate()
        out, _ = bridge.communicate(timeout=20)
        pub.communicate(timeout=20)
    msgs = _decode(channel, [p for _, p in got])
    assert [m.coefficients[0] for m in msgs] == [float(m.frame) for m in msgs]
    assert [log for log, _ in got] == [m.frame * 1_000_000 for m in msgs]  # the header stamp
    assert f"on Foxglove WebSocket ws://127.0.0.1:{port}" in out
    # the connection graph: the publisher and the bridge's own subscription, the nodes' services
    assert published["/run2" + RESIDUAL] == ["/run2/fake_telescope"]
    assert "/run2/foxglove_bridge" in subscribed["/run2" + RESIDUAL]
    assert "/run2/fake_telescope" in services["/run2/fake_telescope/get_parameters"]


async def _graph(port: int, topic: str, timeout: float = 30.0) -> tuple[dict, dict, dict]:
    """Subscribe to the connection graph until ``topic`` appears in it with a publisher; the graph as
    (topic -> publisher ids, topic -> subscriber ids, service -> provider ids), the updates merged."""
    async with websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=[SUBPROTOCOL], max_size=None) as ws:
        s = Session(ws)
        await ws.send(json.dumps({"op": "subscribeConnectionGraph"}))

        def merged(key: str, ids: str) -> dict:
            return {t["name"]: t[ids] for u in s.graph for t in u.get(key, [])}

        await s.pump(lambda: topic in merged("publishedTopics", "publisherIds")
                     and topic in merged("subscribedTopics", "subscriberIds"), timeout)
        return (merged("publishedTopics", "publisherIds"), merged("subscribedTopics", "subscriberIds"),
                merged("advertisedServices", "providerIds"))


def test_port_in_use_is_refused_naming_it_before_anything_starts(tmp_path):
    bag = replay_bag(tmp_path / "bag", 3, FRAME_NS)
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        with pytest.raises(InputError, match=f"port {port} on 127.0.0.1 is already in use"):
            check_port_free("127.0.0.1", port)
        result = subprocess.run([str(REPO / "wavedriver"), "play", str(bag), "--foxglove", "--foxglove-port",
                                 str(port)], env=fresh_ros_env(), capture_output=True, text=True, timeout=60)
        assert result.returncode == 2 and f"port {port}" in result.stderr and "Traceback" not in result.stderr
        assert "played" not in result.stdout
        bridge = subprocess.run([str(REPO / "install/lib/wavedriver_sim/foxglove_bridge"), "--ros-args",
                                 "-p", f"port:={port}", "-p", "topics:=['/x:std_msgs/msg/String']"],
                                env=fresh_ros_env(), capture_output=True, text=True, timeout=60)
        assert bridge.returncode == 2 and f"port {port}" in bridge.stderr
    check_port_free("127.0.0.1", port)  # free again


def _fields(msgtype: str) -> dict[str, str]:
    """field name -> type of an installed .msg (comments stripped)."""
    pkg, _, name = msgtype.split("/")
    for prefix in os.environ["AMENT_PREFIX_PATH"].split(os.pathsep):
        path = Path(prefix) / "share" / pkg / "msg" / f"{name}.msg"
        if path.is_file():
            fields = {}
            for line in path.read_text().splitlines():
                parts = line.split("#")[0].split()
                if len(parts) >= 2 and "=" not in line.split("#")[0]:
                    fields[parts[1]] = parts[0]
            return fields
    raise AssertionError(f"{msgtype} not installed")


GRAPH_TYPES = {  # the graph's topics as the recorder records them
    "/telescope/residual": "wavedriver_msgs/msg/ModalCoefficients",
    "/telescope/disturbance": "wavedriver_msgs/msg/ModalCoefficients",
    "/telescope/m1_error": "wavedriver_msgs/msg/ModalCoefficients",
    "/telescope/ngs_residual": "wavedriver_msgs/msg/ModalCoefficients",
    "/lgs/state": "wavedriver_msgs/msg/LgsState",
    "/lgs_wfs/measurement": "wavedriver_msgs/msg/WfsMeasurement",
    "/pl_wfs/measurement": "wavedriver_msgs/msg/WfsMeasurement",
    "/m1/measurement": "wavedriver_msgs/msg/WfsMeasurement",
    "/hbdm/command": "wavedriver_msgs/msg/ActuatorCommand",
    "/m1/command": "wavedriver_msgs/msg/ActuatorCommand",
    "/hbdm/telemetry": "wavedriver_msgs/msg/LoopTelemetry",
    "/m1/telemetry": "wavedriver_msgs/msg/LoopTelemetry",
}


def test_shipped_layout_is_installed_and_names_real_fields():
    shipped = json.loads((REPO / "src/wavedriver_sim/config/foxglove_layout.json").read_text())
    assert shipped == layout()
    installed = REPO / "install/share/wavedriver_sim/config/foxglove_layout.json"
    assert json.loads(installed.read_text()) == shipped
    panels = shipped["configById"]
    tab = panels[shipped["layout"]]
    assert [t["title"] for t in tab["tabs"]] == ["Segment modes", "Tip/tilt/focus", "M1 loop", "Loop telemetry",
                                                  "HBDM stroke", "Run and diagnostics"]
    referenced = set(re.findall(r'"([A-Za-z]+![a-z_0-9]+)"', json.dumps(tab)))
    assert referenced == set(panels) - {shipped["layout"]}  # every panel is placed once
    kinds = {key.split("!")[0] for key in referenced}
    assert kinds == {"Plot", "StateTransitions", "DiagnosticSummary", "DiagnosticStatusPanel"}
    for key in referenced:
        config = panels[key]
        if key.startswith("Diagnostic"):
            assert config["topicToRender"] == "/diagnostics"
            continue
        for series in config["paths"]:
            if key.startswith("Plot!"):
                match = re.fullmatch(r"(/[a-z_0-9/]+)\.([a-z_]+)(?:\[(?:\d+|:)\])?", series["value"])
                assert match, series["value"]
                topic, field = match.groups()
                assert _fields(GRAPH_TYPES[topic])[field].startswith("float64"), series["value"]
            else:
                _check_transition_path(series["value"])
    stroke = {s["value"] for k in referenced if k.startswith("Plot!hbdm_stroke") for s in panels[k]["paths"]}
    assert "/hbdm/command.command[:]" in stroke  # every mode's command: the HBDM's stroke


def _check_transition_path(path: str) -> None:
    """A State Transitions series: run_status's state of one node, or one value of one node's diagnostics, as
    the nodes publish them (the names: graph/diagnostics.py and the loops' diagnose())."""
    status = re.fullmatch(r'/run_status\{node=="(/[a-z_]+)"\}\.([a-z_]+)', path)
    if status:
        node, field = status.groups()
        assert node in ("/telescope", "/recorder") and _fields("wavedriver_msgs/msg/RunStatus")[field] == "uint8"
        return
    value = re.fullmatch(r'/diagnostics\.status\[:\]\{name=="([a-z_0-9]+)"\}\.values\[:\]\{key=="([a-z_]+)"\}'
                         r'\.value', path)
    assert value, path
    node, key = value.groups()
    assert (node, key) in {("hbdm_loop", "diverging"), ("m1_metrology_loop", "diverging")}, path
    assert {"status"} <= set(_fields("diagnostic_msgs/msg/DiagnosticArray"))
    assert {"name", "values"} <= set(_fields("diagnostic_msgs/msg/DiagnosticStatus"))
    assert {"key", "value"} <= set(_fields("diagnostic_msgs/msg/KeyValue"))
