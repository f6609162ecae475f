"""The nodes' time source: a node's ROS clock follows /clock (or its remap) and use_sim_time, as with rclpy's."""
from __future__ import annotations

import time

import pytest

rclpy = pytest.importorskip("rclpy")

from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402

from conftest import fresh_ros_env  # noqa: E402
from wavedriver_sim.nodes import time_source  # noqa: E402


@pytest.fixture
def context():
    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=int(fresh_ros_env()["ROS_DOMAIN_ID"]))
    yield ctx
    rclpy.shutdown(context=ctx)


def _clock_subscriptions(node: Node) -> list:
    return [s for s in node.subscriptions if s.msg_type is Clock]


@pytest.mark.parametrize("remap", [None, "/sim2/clock"])
def test_node_clock_follows_the_clock_topic_and_use_sim_time(context, remap):
    cli_args = ["--ros-args", "-r", f"/clock:={remap}"] if remap else None
    node = Node("follower", context=context, cli_args=cli_args,
                parameter_overrides=[Parameter("use_sim_time", value=True)])
    source = Node("clock_source", context=context)
    executor = SingleThreadedExecutor(context=context)
    try:
        time_source.install(node)
        (sub,) = _clock_subscriptions(node)  # rclpy's own subscription is gone
        assert sub.raw and sub.topic_name == (remap or "/clock")
        pub = source.create_publisher(Clock, remap or "/clock", 1)
        executor.add_node(node)
        executor.add_node(source)
        for sec, nanosec in ((12, 345_678_901), (13, 5)):
            msg = Clock()
            msg.clock.sec, msg.clock.nanosec = sec, nanosec
            deadline = time.monotonic() + 20
            while node.get_clock().now().nanoseconds != sec * 10**9 + nanosec:
                assert time.monotonic() < deadline, f"clock at {node.get_clock().now()}, published {msg.clock}"
                pub.publish(msg)
                executor.spin_once(timeout_sec=0.05)
        node.set_parameters([Parameter("use_sim_time", value=False)])
        assert not _clock_subscriptions(node)
        assert abs(node.get_clock().now().nanoseconds - time.time_ns()) < 60 * 10**9
        node.set_parameters([Parameter("use_sim_time", value=True)])
        (sub,) = _clock_subscriptions(node)  # one subscription again: the replaced source stays detached
        assert sub.raw
    finally:
        executor.shutdown()
        node.destroy_node()
        source.destroy_node()
