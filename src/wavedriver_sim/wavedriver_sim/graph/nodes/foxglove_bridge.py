"""Foxglove bridge node: serves the graph's topics, raw CDR, on a Foxglove WebSocket.

Parameters: ``topics`` ('name:pkg/msg/Type', names relative to the node's namespace), ``host``
(default 127.0.0.1), ``port`` (default 8765; a port in use is refused before anything starts).
Subscriptions are created once a topic has publishers, with QoS adapted to their offers as
``ros2 bag record`` does: transient-local reliable when every publisher latches, else best
effort (a viewer never holds back the lockstep).  Log time: the message's leading stamp
(simulated time for WaveDriver types), else the node's ROS time; the clients get the newest
log time as server time 10 times a second (wall).  Every ``GRAPH_PERIOD_S`` (wall) it publishes the
ROS connection graph (:func:`connection_graph`: each topic's publishers and subscribers, each
service's providers, by fully qualified node name) to the clients that asked for it, when it changed;
``wavedriver play --foxglove`` publishes its own with :class:`GraphWatch`.
"""
from __future__ import annotations

import sys
import threading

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
GRAPH_PERIOD_S = 1.0  # wall period of the connection-graph look-up, s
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


def _fqn(namespace: str, name: str) -> str:
    return f"{namespace.rstrip('/')}/{name}"


def connection_graph(node: Node) -> tuple[dict[str, list[str]], dict[str, list[str]], dict[str, list[str]]]:
    """The ROS graph as ``node`` sees it: topic -> publishing nodes, topic -> subscribing nodes, service ->
    providing nodes (fully qualified names)."""
    published: dict[str, list[str]] = {}
    subscribed: dict[str, list[str]] = {}
    for topic, _ in node.get_topic_names_and_types():
        pubs = sorted({_fqn(i.node_namespace, i.node_name) for i in node.get_publishers_info_by_topic(topic)})
        subs = sorted({_fqn(i.node_namespace, i.node_name) for i in node.get_subscriptions_info_by_topic(topic)})
        if pubs:
            published[topic] = pubs
        if subs:
            subscribed[topic] = subs
    services: dict[str, list[str]] = {}
    for name, namespace in node.get_node_names_and_namespaces():
        try:
            provided = node.get_service_names_and_types_by_node(name, namespace)
        except Exception:  # noqa: BLE001 - the node left between the two look-ups
            continue
        for service, _ in provided:
            services.setdefault(service, []).append(_fqn(namespace, name))
    return published, subscribed, services


class GraphWatch:
    """A thread publishing ``node``'s view of the connection graph on ``server`` every ``period_s`` (for a
    process whose node no executor spins: ``wavedriver play``)."""

    def __init__(self, node: Node, server: LiveServer, period_s: float = GRAPH_PERIOD_S):
        self.node, self.server, self.period_s = node, server, period_s
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="foxglove-graph", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                self.server.publish_graph(*connection_graph(self.node))
            except Exception:  # noqa: BLE001 - the context went down while stopping
                return
            self._stop.wait(self.period_s)

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(5.0)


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
        self.server = LiveServer(str(self.get_parameter("host").value), port, connection_graph=True)
        for topic, msgtype in self.pending.items():
            self.server.add_channel(topic, msgtype)
        self.subs = []
        self.newest_ns = 0
        wall = Clock(clock_type=ClockType.STEADY_TIME)
        self.create_timer(POLL_S, self._subscribe_ready, clock=wall)
        self.create_timer(TIME_PERIOD_S, self._broadcast_time, clock=wall)
        self.create_timer(GRAPH_PERIOD_S, self._publish_graph, clock=wall)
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

    def _publish_graph(self) -> None:
        self.server.publish_graph(*connection_graph(self))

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
