"""A subscription of a node that no executor services: its owner takes the samples when it chooses.

An rclpy subscription wakes the node's executor for every sample and runs a Python callback
for it.  A :class:`PolledSubscription` is the same rcl subscription of the node (remapped and
namespaced as any other, listed by ``ros2 node info``, its QoS events serviced as rclpy's), but
its samples wait in the DDS reader's history until :meth:`PolledSubscription.take` or
:meth:`PolledSubscription.take_all` takes them.  With a KEEP_ALL reader nothing is dropped
in between, so a reader that only needs its samples in batches (the recorder) or the newest one
(the on-demand clock) costs no wake-up per sample.
"""
from __future__ import annotations

from typing import Any

from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.qos import QoSProfile
from rclpy.type_support import check_is_valid_msg_type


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
