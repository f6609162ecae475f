"""PolledSubscription beside rclpy's EventsExecutor: a namespaced subscription of the node that the executor
does not service, its samples kept in order until taken, its QoS events serviced as rclpy's."""
from __future__ import annotations

import time

import pytest

rclpy = pytest.importorskip("rclpy")

from rclpy.event_handler import SubscriptionEventCallbacks  # noqa: E402
from rclpy.experimental import EventsExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from rclpy.serialization import deserialize_message  # noqa: E402
from std_msgs.msg import Int64  # noqa: E402

from wavedriver_sim.graph.rclpy_ext import PolledSubscription  # noqa: E402

pytestmark = pytest.mark.graph

KEEP_ALL = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE)



def _spin_until(executor, predicate, what: str, timeout_s: float = 20.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        assert time.monotonic() < deadline, what
        executor.spin_once(timeout_sec=0.02)


def _subscribed(node: Node) -> list[str]:
    return [name for name, _ in node.get_subscriber_names_and_types_by_node(node.get_name(), node.get_namespace())]


def test_samples_wait_for_the_take_in_order(ros_context):
    node = Node("reader", namespace="/ns", context=ros_context)
    source = Node("writer", context=ros_context)
    executor = EventsExecutor(context=ros_context)
    try:
        sub = PolledSubscription(node, Int64, "data", KEEP_ALL)
        assert sub.topic_name == "/ns/data"
        pub = source.create_publisher(Int64, "/ns/data", QoSProfile(depth=100))
        executor.add_node(node)
        executor.add_node(source)
        _spin_until(executor, lambda: sub.get_publisher_count() == 1 and pub.get_subscription_count() == 1,
                    "publisher and polled subscription matched")
        assert "/ns/data" in _subscribed(node)  # a subscription of the node, as ros2 node info lists it
        assert sub.take() is None
        for k in range(50):
            pub.publish(Int64(data=k))
        end = time.monotonic() + 0.5  # the executor spins meanwhile; it must not consume the samples
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.02)
        taken = sub.take_all()
        assert [deserialize_message(data, Int64).data for data in taken] == list(range(50))
        assert sub.take_all() == []
        sub.destroy()
        sub.destroy()  # idempotent
        _spin_until(executor, lambda: "/ns/data" not in _subscribed(node), "the subscription left the graph")
    finally:
        executor.shutdown()
        node.destroy_node()
        source.destroy_node()


def test_incompatible_publisher_is_reported_through_the_executor(ros_context):
    node = Node("reader", context=ros_context)
    source = Node("writer", context=ros_context)
    executor = EventsExecutor(context=ros_context)
    events = []
    try:
        sub = PolledSubscription(node, Int64, "data", KEEP_ALL,
                                 event_callbacks=SubscriptionEventCallbacks(incompatible_qos=events.append))
        source.create_publisher(Int64, "data", QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT))
        executor.add_node(node)
        executor.add_node(source)
        _spin_until(executor, lambda: events, "incompatible QoS event")
        assert events[0].total_count >= 1 and sub.get_publisher_count() == 0
        sub.destroy()
    finally:
        executor.shutdown()
        node.destroy_node()
        source.destroy_node()
