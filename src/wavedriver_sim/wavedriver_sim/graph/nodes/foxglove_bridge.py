"""Foxglove bridge node: serves the graph's topics, raw CDR, on a Foxglove WebSocket.

Parameters: ``topics`` ('name:pkg/msg/Type', names relative to the node's namespace), ``host``
(default 127.0.0.1), ``port`` (default 8765; a port in use is refused before anything starts).
Subscriptions are created once a topic has publishers, with QoS adapted to their offers as
``ros2 bag record`` does: transient-local reliable when every publisher latches, else best
effort (a viewer never holds back the lockstep).  Log time: the message's leading stamp
(simulated time for WaveDriver types), else the node's ROS time; the clients get the newest
log time as server time 10 times a second (wall).
"""
from __future__ import annotations

import sys

import rclpy
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.clock import Clock, ClockType
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from wavedriver_sim.errors import InputError
from wavedriver_sim.graph import messages
from wavedriver_sim.graph.foxglove import DEFAULT_HOST, DEFAULT_PORT, LiveServer
from wavedriver_sim.graph.node import destroy_nodes

NAME = "foxglove_bridge"
POLL_S = 0.5       # wall period of the publisher discovery and time broadcast, s
TIME_PERIOD_S = 0.1
LATCHED = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
STREAM = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100, reliability=ReliabilityPolicy.BEST_EFFORT,
                    durability=DurabilityPolicy.VOLATILE)


def parse_topics(entries) -> list[tuple[str, str]]:
    """'name:pkg/msg/Type' strings -> [(name, type)]; InputError naming a bad entry."""
    out = []
    for entry in entries:
        name, sep, msgtype = str(entry).partition(":")
        if not (sep and name and msgtype.count("/") == 2):
            raise InputError(f"{NAME}.topics entry {entry!r} must be 'topic:pkg/msg/Type'")
        out.append((name, msgtype))
    return out


def _message_class(msgtype: str):
    import importlib
    pkg, _, name = msgtype.split("/")
    return getattr(importlib.import_module(f"{pkg}.msg"), name)


class FoxgloveBridge(Node):
    def __init__(self, **kwargs):
        super().__init__(NAME, **kwargs)
        self.declare_parameter("topics", [""], ParameterDescriptor(
            description="topics to serve, 'name:pkg/msg/Type' (relative names resolve in the node's namespace)",
            read_only=True))
        self.declare_parameter("host", DEFAULT_HOST, ParameterDescriptor(
            description="address the Foxglove WebSocket binds", read_only=True))
        self.declare_parameter("port", DEFAULT_PORT, ParameterDescriptor(
            description="Foxglove WebSocket port (1..65535)", read_only=True))
        entries = [e for e in self.get_parameter("topics").value if e]
        if not entries:
            raise InputError(f"{NAME}.topics is empty: name the topics to serve as 'topic:pkg/msg/Type'")
        self.pending = {self.resolve_topic_name(name): msgtype for name, msgtype in parse_topics(entries)}
        port = int(self.get_parameter("port").value)
        if not 1 <= port <= 65535:
            raise InputError(f"{NAME}.port {port} is outside 1..65535")
        self.server = LiveServer(str(self.get_parameter("host").value), port)
        for topic, msgtype in self.pending.items():
            self.server.add_channel(topic, msgtype)
        self.subs = []
        self.newest_ns = 0
        wall = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(POLL_S, self._subscribe_ready, clock=wall)
        self.create_timer(TIME_PERIOD_S, self._broadcast_time, clock=wall)
        self._subscribe_ready()
        self.get_logger().info(f"serving {len(self.pending)} topics on Foxglove WebSocket {self.server.url}")

    def _subscribe_ready(self) -> None:
        """Subscribe to every pending topic that has publishers, with QoS matching their offers."""
        for topic, msgtype in list(self.pending.items()):
            offers = self.get_publishers_info_by_topic(topic)
            if not offers:
                continue
            latched = all(o.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL
                          and o.qos_profile.reliability == ReliabilityPolicy.RELIABLE for o in offers)
            self.subs.append(self.create_subscription(
                _message_class(msgtype), topic, self._forward(topic, messages.starts_with_stamp(msgtype)),
                LATCHED if latched else STREAM, raw=True))
            del self.pending[topic]

    def _forward(self, topic: str, stamped: bool):
        def forward(data: bytes) -> None:
            t_ns = messages.cdr_leading_stamp_ns(data) if stamped else self.get_clock().now().nanoseconds
            self.newest_ns = max(self.newest_ns, t_ns)
            self.server.log(topic, data, t_ns)
        return forward

    def _broadcast_time(self) -> None:
        if self.newest_ns:
            self.server.broadcast_time(self.newest_ns)

    def close(self) -> None:
        self.server.stop()


def main(argv=None) -> int:
    rclpy.init(args=argv)
    node = None
    code = 0
    try:
        node = FoxgloveBridge()
        rclpy.spin(node)
    except InputError as exc:
        print(f"{NAME}: error: {exc}", file=sys.stderr)
        code = 2
    except KeyboardInterrupt:
        pass
    finally:
        if node is not None:
            node.close()
        destroy_nodes([node], code)
    sys.exit(code)


if __name__ == "__main__":
    main()
