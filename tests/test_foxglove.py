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


async def _subscribe(port: int, topic: str, n: int, timeout: float = 40.0) -> tuple[dict, list[tuple[int, bytes]]]:
    """Connect (retrying while the server starts), subscribe to ``topic`` once advertised, collect
    ``n`` messages (log time, payload); returns the advertised channel and the messages."""
    deadline = time.monotonic() + timeout
    while True:
        try:
            ws = await websockets.connect(f"ws://127.0.0.1:{port}", subprotocols=[SUBPROTOCOL], max_size=None)
            break
        except OSError:
            assert time.monotonic() < deadline, "server never came up"
            await asyncio.sleep(0.1)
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
    finally:
        for proc in (bridge, pub):
            proc.terminate()
        out, _ = bridge.communicate(timeout=20)
        pub.communicate(timeout=20)
    msgs = _decode(channel, [p for _, p in got])
    assert [m.coefficients[0] for m in msgs] == [float(m.frame) for m in msgs]
    assert [log for log, _ in got] == [m.frame * 1_000_000 for m in msgs]  # the header stamp
    assert f"on Foxglove WebSocket ws://127.0.0.1:{port}" in out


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
    assert [t["title"] for t in tab["tabs"]] == ["Segment modes", "Tip/tilt/focus", "M1 loop", "Loop telemetry"]
    referenced = set(re.findall(r'"(Plot![a-z_0-9]+)"', json.dumps(tab)))
    assert referenced == {k for k in panels if k.startswith("Plot!")}  # every plot is placed once
    for config in (panels[k] for k in referenced):
        for series in config["paths"]:
            match = re.fullmatch(r"(/[a-z_0-9/]+)\.([a-z_]+)(?:\[\d+\])?", series["value"])
            assert match, series["value"]
            topic, field = match.groups()
            kind = _fields(GRAPH_TYPES[topic])[field]
            assert kind.startswith("float64"), series["value"]
