"""What WaveDriver takes from rclpy beyond its public API, in one place.

rclpy has no public ``take()`` and no way to read ``/clock`` on demand, so this module uses a few of
its internals (listed in :data:`INTERNALS`; :func:`missing_internals` checks them, and
``tests/test_rclpy_ext.py`` fails with their names when an rclpy release drops one):

- :class:`PolledSubscription`: a subscription of a node that no executor services; its owner takes the
  samples when it chooses.  An rclpy subscription wakes the node's executor for every sample and runs a
  Python callback for it.  A polled one is the same rcl subscription of the node (remapped and namespaced
  as any other, listed by ``ros2 node info``, its QoS events serviced as rclpy's), but its samples wait in
  the DDS reader's history until :meth:`PolledSubscription.take` or :meth:`PolledSubscription.take_all`.
  With a KEEP_ALL reader nothing is dropped in between, so a reader that only needs its samples in
  batches (the recorder) or the newest one (the on-demand clock) costs no wake-up per sample.
- Simulated time read when the clock is read: rclpy's TimeSource runs a callback for every /clock message
  (the executor wakes, builds a rosgraph_msgs/Clock and a Time in Python, and sets the node clock's
  ROS-time override).  The telescope publishes /clock every frame, so each node of a separate-process
  graph would wake several hundred extra times per wall second for a time it reads a few times a second.
  :class:`OnDemandTimeSource` keeps TimeSource's ``use_sim_time`` handling and its subscription
  (``/clock`` on the node itself, so a remap moves it and ``ros2 node info`` lists it; best effort,
  depth 1), but as a :class:`PolledSubscription`: :meth:`OnDemandTimeSource.refresh` takes its newest
  sample, and :class:`ClockOnDemand` nodes call it whenever their ``get_clock()`` is read.  rclpy
  internals that read the node's clock object directly (the stamps of /parameter_events) see the time
  of the last read.
- :func:`lifecycle_state`: a lifecycle node's current state, which rclpy keeps in the node's state machine and
  serves only through the node's own get_state service (the diagnostics report it).
"""
from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from rclpy.clock import ClockType
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.time import Time
from rclpy.time_source import CLOCK_TOPIC, TimeSource
from rclpy.type_support import check_is_valid_msg_type
from rosgraph_msgs.msg import Clock

from wavedriver_sim.graph import inproc
from wavedriver_sim.graph.messages import cdr_leading_stamp_ns

#: (owner, attribute) of rclpy that this module uses beyond its public API.  An owner is ``module:object``
#: (an attribute path inside the module); ``()`` at its end: an instance made with no arguments.
INTERNALS: tuple[tuple[str, str], ...] = (
    ("rclpy.impl.implementation_singleton:rclpy_implementation.Subscription", "take_message"),
    ("rclpy.impl.implementation_singleton:rclpy_implementation.Subscription", "get_topic_name"),
    ("rclpy.impl.implementation_singleton:rclpy_implementation.Subscription", "get_publisher_count"),
    ("rclpy.impl.implementation_singleton:rclpy_implementation.Subscription", "destroy_when_not_in_use"),
    ("rclpy.qos:QoSProfile", "get_c_qos_profile"),
    ("rclpy.event_handler:SubscriptionEventCallbacks", "create_event_handlers"),
    ("rclpy.node:Node", "handle"),
    ("rclpy.time_source:TimeSource", "_subscribe_to_clock_topic"),
    ("rclpy.time_source:TimeSource", "_get_node"),
    ("rclpy.time_source:TimeSource", "_on_parameter_event"),
    ("rclpy.time_source:TimeSource", "ros_time_is_active"),
    ("rclpy.time_source:TimeSource()", "_clock_sub"),
    ("rclpy.time_source:TimeSource()", "_associated_clocks"),
    ("rclpy.time_source:TimeSource()", "_last_time_set"),
)
NODE_INTERNALS = ("_time_source",)  # attributes of a live rclpy Node (where rclpy keeps its TimeSource)
LIFECYCLE_NODE_INTERNALS = ("_state_machine",)  # ... and of a live LifecycleNode (its state machine)


def _owner(path: str) -> Any:
    import importlib

    module, _, attributes = path.partition(":")
    obj: Any = importlib.import_module(module)
    for name in attributes.removesuffix("()").split("."):
        obj = getattr(obj, name, None)
        if obj is None:
            return None
    return obj() if attributes.endswith("()") else obj


def missing_internals(node: Node | None = None) -> list[str]:
    """The entries of :data:`INTERNALS` (and, given a live ``node``, :data:`NODE_INTERNALS`) that the installed
    rclpy lacks, as ``owner.attribute``; [] when everything this module relies on is there."""
    owners = {path: _owner(path) for path in dict.fromkeys(p for p, _ in INTERNALS)}
    missing = [f"{path}.{attribute}" for path, attribute in INTERNALS
               if owners[path] is None or not hasattr(owners[path], attribute)]
    if node is not None:
        missing += [f"rclpy.node:Node.{a}" for a in NODE_INTERNALS if not hasattr(node, a)]
        from rclpy.lifecycle import LifecycleNode
        if isinstance(node, LifecycleNode):
            missing += [f"rclpy.lifecycle:LifecycleNode.{a}" for a in LIFECYCLE_NODE_INTERNALS if not hasattr(node, a)]
    return missing


class PolledSubscription:
    """Subscription of ``node`` to ``topic`` (relative names resolve as rclpy's) read by take/take_all.

    ``raw``: samples are the CDR bytes; else messages of ``msg_type``.  ``event_callbacks``: QoS
    event callbacks, run by the node's executor as for an rclpy subscription.
    """

    def __init__(self, node: Node, msg_type: Any, topic: str, qos: QoSProfile, *, raw: bool = True,
                 event_callbacks: SubscriptionEventCallbacks | None = None):
        check_is_valid_msg_type(msg_type)  # loads the type support
        with node.handle:
            self.handle = _rclpy.Subscription(node.handle, msg_type, topic, qos.get_c_qos_profile())
        self.msg_type, self.qos_profile, self.raw = msg_type, qos, raw
        with self.handle:
            self.topic_name: str = self.handle.get_topic_name()
        self._node, self._destroyed = node, False
        self.event_handlers = [] if event_callbacks is None else event_callbacks.create_event_handlers(
            node.default_callback_group, self.handle, self.topic_name)
        for handler in self.event_handlers:
            node.add_waitable(handler)

    def get_publisher_count(self) -> int:
        """Publishers matched to this subscription."""
        with self.handle:
            return self.handle.get_publisher_count()

    def take(self) -> Any:
        """The oldest sample held, or None."""
        with self.handle:
            taken = self.handle.take_message(self.msg_type, self.raw)
        return None if taken is None else taken[0]

    def take_all(self) -> list[Any]:
        """Every sample held, oldest first."""
        out = []
        with self.handle:
            while (taken := self.handle.take_message(self.msg_type, self.raw)) is not None:
                out.append(taken[0])
        return out

    def destroy(self) -> None:
        """Leave the graph (idempotent)."""
        for handler in self.event_handlers:
            self._node.remove_waitable(handler)
            handler.destroy()
        self.event_handlers = []
        if not self._destroyed:
            self._destroyed = True
            self.handle.destroy_when_not_in_use()




CLOCK_QOS = QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT)  # rclpy TimeSource's


class OnDemandTimeSource(TimeSource):
    """rclpy's TimeSource whose /clock subscription is read by :meth:`refresh`, not by an executor."""

    def _subscribe_to_clock_topic(self) -> None:
        node = self._get_node()
        if self._clock_sub is None and node is not None:
            bus = inproc.bus()
            if bus is not None and bus.clock_local:  # composed: the clock's producer is in this process
                self._clock_sub = bus.queue(node.resolve_topic_name(CLOCK_TOPIC), latest=True)
            else:
                self._clock_sub = PolledSubscription(node, Clock, CLOCK_TOPIC, CLOCK_QOS)

    def _unsubscribe(self) -> None:
        if self._clock_sub is not None:
            self._clock_sub.destroy()
            self._clock_sub = None

    @TimeSource.ros_time_is_active.setter  # type: ignore[attr-defined]
    def ros_time_is_active(self, enabled: bool) -> None:
        if not enabled:
            self._unsubscribe()  # TimeSource's own teardown handles only rclpy Subscriptions
        TimeSource.ros_time_is_active.fset(self, enabled)  # type: ignore[attr-defined]

    def detach_node(self) -> None:
        self._unsubscribe()
        super().detach_node()

    def refresh(self) -> None:
        """Set the attached clocks to the newest /clock sample received since the last refresh, if any."""
        sub = self._clock_sub
        if sub is None:
            return
        taken = sub.take()  # depth 1: the newest sample or None
        if taken is None:
            return
        now = Time(nanoseconds=cdr_leading_stamp_ns(taken), clock_type=ClockType.ROS_TIME)
        self._last_time_set = now
        for clock in self._associated_clocks:
            clock.set_ros_time_override(now)


class ClockOnDemand:
    """Node mixin (before rclpy's Node in the bases): ``get_clock()`` first refreshes the node's time source."""

    _time_source: TimeSource

    def get_clock(self):
        source = self._time_source
        if isinstance(source, OnDemandTimeSource):
            source.refresh()
        return super().get_clock()  # type: ignore[misc]


def lifecycle_state(node: Node) -> str:
    """The label of a lifecycle node's current state (unconfigured, inactive, active, ..., or a transition's)."""
    return str(node._state_machine.current_state[1])  # type: ignore[attr-defined]


def detach_time_source(node: Node) -> None:
    """Take ``node``'s /clock subscription away before the node is destroyed (its own TimeSource's or the
    shared one's attachment to it)."""
    node._time_source.detach_node()


def install(node: Node) -> None:
    """Give ``node`` an OnDemandTimeSource in place of the TimeSource rclpy made (same use_sim_time, same /clock).

    ``node`` should be a :class:`ClockOnDemand` node, so that reading its clock refreshes it.
    """
    made = node._time_source  # rclpy keeps a node's TimeSource there; no public accessor
    made.detach_node()
    node.remove_on_set_parameters_callback(made._on_parameter_event)
    node._time_source = OnDemandTimeSource(node=node)
    node._time_source.attach_clock(node.get_clock())


def share(nodes: Sequence[Node]) -> None:
    """One /clock subscription for a process: every node's clock follows the first node's time source.

    The nodes keep use_sim_time true; their clocks are attached to the first node's time source
    (rclpy's attach_clock) and their own sources leave /clock, so reading any node's clock
    refreshes them all.
    """
    shared = nodes[0]._time_source
    for node in nodes[1:]:
        node._time_source.detach_node()
        node._time_source = shared
        shared.attach_clock(node.get_clock())
