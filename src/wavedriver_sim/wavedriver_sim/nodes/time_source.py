"""Simulated time for the graph's nodes: rclpy's TimeSource, reading /clock without building messages.

rclpy's TimeSource turns every /clock message into a rosgraph_msgs/Clock and then a Time in Python
before it sets the node clock's ROS-time override.  The telescope publishes /clock every frame, so
each node of a separate-process graph handles several hundred per wall second.
:class:`CdrTimeSource` keeps TimeSource's subscription (``/clock``, so a remap moves it; best
effort, depth 1) and its ``use_sim_time`` handling, and reads the time from the CDR bytes.
"""
from __future__ import annotations

from collections.abc import Sequence

from rclpy.clock import ClockType
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.time import Time
from rclpy.time_source import CLOCK_TOPIC, TimeSource
from rosgraph_msgs.msg import Clock

from wavedriver_sim.bag_io import cdr_leading_stamp_ns

CLOCK_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)  # rclpy TimeSource's


class CdrTimeSource(TimeSource):
    """rclpy's TimeSource with a raw (CDR) /clock subscription."""

    def _subscribe_to_clock_topic(self) -> None:
        node = self._get_node()
        if self._clock_sub is None and node is not None:
            self._clock_sub = node.create_subscription(Clock, CLOCK_TOPIC, self._on_clock, CLOCK_QOS, raw=True)

    def _on_clock(self, data: bytes) -> None:
        now = Time(nanoseconds=cdr_leading_stamp_ns(data), clock_type=ClockType.ROS_TIME)
        self._last_time_set = now
        for clock in self._associated_clocks:
            clock.set_ros_time_override(now)


def install(node: Node) -> None:
    """Give ``node`` a CdrTimeSource in place of the TimeSource rclpy made (same use_sim_time, same /clock)."""
    made = node._time_source  # rclpy keeps a node's TimeSource there; no public accessor
    made.detach_node()
    node.remove_on_set_parameters_callback(made._on_parameter_event)
    node._time_source = CdrTimeSource(node=node)
    node._time_source.attach_clock(node.get_clock())


def share(nodes: Sequence[Node]) -> None:
    """One /clock subscription for a process: every node's clock follows the first node's time source.

    Each rclpy node subscribes to /clock on its own; in one process that is one Python callback
    per node and frame for the same tick.  The nodes keep use_sim_time true; their clocks are
    attached to the first node's time source instead of their own (rclpy's attach_clock).
    """
    shared = nodes[0]._time_source
    for node in nodes[1:]:
        node._time_source.detach_node()
        shared.attach_clock(node.get_clock())
