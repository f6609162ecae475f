"""The nodes' time source: a node's ROS clock follows /clock (or its remap) and use_sim_time, as with rclpy's,
read from the newest /clock sample whenever the node's clock is read."""
from __future__ import annotations

import time

import pytest

rclpy = pytest.importorskip("rclpy")

from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402

from wavedriver_sim.graph import rclpy_ext  # noqa: E402

pytestmark = pytest.mark.graph


class Follower(rclpy_ext.ClockOnDemand, Node):
    pass


def _clock_topics(node: Node) -> list[str]:
    """The node's Clock subscriptions as the ROS graph lists them (what ``ros2 node info`` shows)."""
    return [name for name, types in node.get_subscriber_names_and_types_by_node(node.get_name(), "/")
            if "rosgraph_msgs/msg/Clock" in types]


def _wait_for(predicate, what: str, timeout_s: float = 20.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        assert time.monotonic() < deadline, what
        time.sleep(0.02)


@pytest.mark.parametrize("remap", [None, "/sim2/clock"])
def test_node_clock_follows_the_clock_topic_and_use_sim_time(ros_context, remap):
    topic = remap or "/clock"
    cli_args = ["--ros-args", "-r", f"/clock:={remap}"] if remap else None
    node = Follower("follower", context=ros_context, cli_args=cli_args,
                    parameter_overrides=[Parameter("use_sim_time", value=True)])
    source = Node("clock_source", context=ros_context)
    executor = SingleThreadedExecutor(context=ros_context)
    try:
        rclpy_ext.install(node)
        assert not [s for s in node.subscriptions if s.msg_type is Clock]  # rclpy's own subscription is gone
        _wait_for(lambda: _clock_topics(node) == [topic], f"follower subscribed to {topic}")
        pub = source.create_publisher(Clock, topic, 1)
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
        # on demand: the clock object moves only when the node's clock is read again
        clock = node.get_clock()
        msg.clock.sec = 14
        pub.publish(msg)
        for _ in range(10):
            executor.spin_once(timeout_sec=0.05)
        assert clock.now().nanoseconds == 13 * 10**9 + 5
        _wait_for(lambda: node.get_clock().now().nanoseconds == 14 * 10**9 + 5, "the clock read at 14 s")
        node.set_parameters([Parameter("use_sim_time", value=False)])
        _wait_for(lambda: not _clock_topics(node), "the clock subscription gone")
        assert abs(node.get_clock().now().nanoseconds - time.time_ns()) < 60 * 10**9
        node.set_parameters([Parameter("use_sim_time", value=True)])
        # one subscription again: the replaced source stays detached
        _wait_for(lambda: _clock_topics(node) == [topic], f"follower subscribed to {topic} again")
    finally:
        executor.shutdown()
        node.destroy_node()
        source.destroy_node()
