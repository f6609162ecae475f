"""A stopping node waits for its readers' acknowledgements (ros_common.await_acknowledgements): what a DDS
writer still holds unacknowledged dies with it, so without the wait a lagging recorder loses the last frames."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest

rclpy = pytest.importorskip("rclpy")

from rclpy.node import Node  # noqa: E402
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from std_msgs.msg import UInt32  # noqa: E402

from conftest import fresh_ros_env  # noqa: E402
from wavedriver_sim.graph.node import await_acknowledgements  # noqa: E402

pytestmark = pytest.mark.graph

N = 50
# A plain rclpy reader in its own process: reports its match, then, once the writer has gone, what it got.
READER = textwrap.dedent("""
    import rclpy
    from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import UInt32
    rclpy.init()
    node = rclpy.create_node("ack_reader")
    got = []
    sub = node.create_subscription(UInt32, "acked", lambda m: got.append(m.data),
                                   QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE))
    while sub.get_publisher_count() == 0:
        rclpy.spin_once(node, timeout_sec=0.05)
    print("matched", flush=True)
    while sub.get_publisher_count() > 0:
        rclpy.spin_once(node, timeout_sec=0.05)
    for _ in range(200):  # what the reader's history holds
        rclpy.spin_once(node, timeout_sec=0.01)
    print("got", got == list(range(len(got))) and len(got), flush=True)
""")


def test_the_wait_returns_once_the_reader_has_every_sample(ros_context):
    env = {**fresh_ros_env(), "ROS_DOMAIN_ID": str(ros_context.get_domain_id())}
    reader = subprocess.Popen([sys.executable, "-c", READER], env=env, stdout=subprocess.PIPE, text=True)
    node = Node("ack_writer", context=ros_context)
    try:
        pub = node.create_publisher(UInt32, "acked", QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                                                                reliability=ReliabilityPolicy.RELIABLE))
        deadline = time.monotonic() + 30
        while pub.get_subscription_count() == 0:
            assert time.monotonic() < deadline, "the reader never matched"
            time.sleep(0.05)
        assert reader.stdout.readline().strip() == "matched"
        os.kill(reader.pid, signal.SIGSTOP)  # a reader that cannot acknowledge (its DDS threads stopped)
        for i in range(N):
            pub.publish(UInt32(data=i))
        t0 = time.monotonic()
        assert await_acknowledgements([pub], 0.5) == ["/acked"]
        assert time.monotonic() - t0 >= 0.45  # it waited its timeout
        os.kill(reader.pid, signal.SIGCONT)
        assert await_acknowledgements([pub], 20.0) == []
        node.destroy_publisher(pub)  # right after the wait: nothing is left for the writer to resend
        out, _ = reader.communicate(timeout=30)
        assert out.split() == ["got", str(N)]
    finally:
        if reader.poll() is None:
            os.kill(reader.pid, signal.SIGCONT)
            reader.kill()
            reader.communicate()
        node.destroy_node()
