"""In-process delivery for the composed mode: the rclpy counterpart of rclcpp's intra-process communication.

With every node of the graph in one process (``launch --composed``), a message from one node to another
need not cross DDS.  :class:`InProcessBus` hands the CDR bytes a graph publisher sends to the subscribers of
the same process directly, in publication order, and with them the message itself where the publisher gives it
(``GraphNode.send``): a subscriber that wants the decoded message then gets a copy with read-only arrays
(``messages.frozen``) instead of decoding the bytes, and the message is encoded only when something takes the
bytes (a polled reader of bytes, a raw subscriber, a durable topic or a reader outside; the recorder's queues
hold the message and it encodes each take's in one loop, 20 ms later):

- a topic whose producers all run in this process is *local*: its subscribers and polled readers in the
  process are bus endpoints (no DDS reader), its publishers keep their DDS writer;
- a local publisher publishes on DDS too whenever a reader outside the process is matched (a user's probe,
  Foxglove, the launcher's lifecycle manager), and always for a durable (latched) topic, so a late joiner
  outside still gets the newest sample from the writer's history; it asks its DDS writer for matched readers
  at most every ``MATCHED_RECHECK_S`` of steady time (a question costs about 3 us: asked at every message, it
  took 3.7 % of the lockstep), so a reader sees the samples from at most 10 ms after its match on;
- deliveries are queued and run by a steady timer of the node the bus is attached to, a time budget at a
  time, so the executor still serves timers, services and stop requests between them: a subscriber's
  callback never runs inside the publisher's ``publish``.

Separate processes (and a composed run with ``WAVEDRIVER_INPROC=0``) keep DDS for everything.  The bytes and
their order per topic are the same as over DDS, so the bag is the same (tests/test_graph.py).
"""
from __future__ import annotations

import os
import time
from collections import deque
from collections.abc import Callable, Iterable
from typing import Any

from wavedriver_sim.graph.messages import encode, frozen

INPROC_ENV = "WAVEDRIVER_INPROC"  # "0": composed runs deliver over DDS as separate processes do
# Steady time one drain may run before the executor gets its turn.  Each turn rebuilds rclpy's wait set over
# every node's services, timers and subscriptions (about 1 ms for the default graph): 10 ms drains spent 8 % of
# the composed graph's time there; 50 ms keeps services and stop requests answered within a twentieth of a second.
BUDGET_S = 0.05
MATCHED_RECHECK_S = 0.01  # steady time between two looks at the DDS readers matched outside the process


class LocalQueue:
    """A polled reader of a local topic (the recorder's, the clock's): samples wait here until taken.
    ``latest``: only the newest sample is kept (the clock, depth 1); ``messages``: a sample sent as a message is
    held as that message (a copy with read-only arrays) for the taker to encode, else samples are CDR bytes."""

    def __init__(self, bus: InProcessBus, topic: str, latest: bool = False, messages: bool = False):
        self.bus, self.topic_name, self.latest, self.messages = bus, topic, latest, messages
        self._samples: deque[Any] = deque(maxlen=1 if latest else None)

    def put(self, data: Any) -> None:
        self._samples.append(data)

    def take(self) -> Any:
        """The oldest sample held (the newest, for ``latest``), or None."""
        return self._samples.popleft() if self._samples else None

    def take_all(self) -> list[Any]:
        out = list(self._samples)
        self._samples.clear()
        return out

    def get_publisher_count(self) -> int:
        return self.bus.publisher_count(self.topic_name)

    def destroy(self) -> None:
        self.bus.remove(self)


class LocalSubscription:
    """A subscriber of a local topic: ``callback(cdr_bytes)`` runs from the bus's drain, in publication order;
    ``on_message(message)`` instead when the subscriber wants the decoded message and the publisher gave it."""

    def __init__(self, bus: InProcessBus, topic: str, callback: Callable[[bytes], None],
                 on_message: Callable[[Any], None] | None = None):
        self.bus, self.topic_name, self.callback, self.on_message = bus, topic, callback, on_message

    def get_publisher_count(self) -> int:
        return self.bus.publisher_count(self.topic_name)

    def destroy(self) -> None:
        self.bus.remove(self)


class LocalPublisher:
    """A graph node's publisher of a local topic: ``publish(cdr_bytes)`` delivers in the process and, where a
    reader outside is matched (or the topic is durable), on DDS; everything else is the DDS publisher's.  A
    lifecycle publisher sends nothing before activation; a plain one (the diagnostics) always sends."""

    def __init__(self, bus: InProcessBus, publisher: Any, durable: bool):
        self.bus, self.dds, self.durable = bus, publisher, durable
        self.topic_name: str = publisher.topic_name
        bus.publishers[self.topic_name] = bus.publishers.get(self.topic_name, 0) + 1
        self._matched, self._recheck_at = False, float("-inf")

    def publish(self, data: bytes) -> None:
        """Send CDR bytes ``data`` (every subscriber in the process gets the bytes)."""
        self._send(data, None)

    def send(self, message: Any) -> None:
        """Send rosbags message ``message`` (it must not change afterwards: see ``messages.frozen``), encoding it only
        when an endpoint takes the bytes now: a polled reader of bytes, a raw subscriber, the latch of a durable
        topic, a reader outside (the recorder's queues hold the message and it encodes them in its takes)."""
        self._send(None, message)

    def _send(self, data: bytes | None, message: Any) -> None:
        if not getattr(self.dds, "is_activated", True):  # as rclpy's LifecyclePublisher: nothing before activation
            return
        outside = self.durable or self._matched_outside()
        if data is None and (outside or self.bus.wants_bytes(self.topic_name)):
            data = encode(message)
        self.bus.deliver(self.topic_name, data, self.durable, message)
        if outside:
            self.dds.publish(data)

    def _matched_outside(self) -> bool:
        """Whether a DDS reader is matched (as of MATCHED_RECHECK_S ago at most)."""
        now = time.monotonic()
        if now >= self._recheck_at:
            self._matched, self._recheck_at = self.dds.get_subscription_count() > 0, now + MATCHED_RECHECK_S
        return self._matched

    def __getattr__(self, name: str) -> Any:
        return getattr(self.dds, name)


class InProcessBus:
    """The local topics of one process and their endpoints; ``local_nodes``: the graph nodes running in it."""

    def __init__(self, local_nodes: Iterable[str], clock_producers: Iterable[str] = ()):
        self.local_nodes = frozenset(local_nodes)
        self.clock_local = self.is_local(clock_producers)  # the time sources then read /clock from the bus
        self.subscribers: dict[str, list[LocalSubscription]] = {}
        self.queues: dict[str, list[LocalQueue]] = {}
        self.publishers: dict[str, int] = {}
        self.latched: dict[str, bytes] = {}
        self._wants_bytes: set[str] = set()  # topics with an endpoint taking CDR bytes (kept by _index)
        self._takes_messages: set[str] = set()  # topics with an endpoint taking messages
        self._pending: deque[tuple[Callable[[Any], None], Any]] = deque()
        self._timer: Any = None
        self._draining = False

    def is_local(self, producers: Iterable[str]) -> bool:
        """A topic is local when every one of its producers runs in this process."""
        producers = set(producers)
        return bool(producers) and producers <= self.local_nodes

    def attach(self, node: Any) -> None:
        """Run the deliveries from a steady timer of ``node`` (once, with the first node of the process)."""
        if self._timer is None:
            from rclpy.clock import Clock, ClockType

            self._timer = node.create_timer(0.0, self._drain, clock=Clock(clock_type=ClockType.STEADY_TIME))
            self._timer.cancel()

    # --- endpoints ------------------------------------------------------------------------------
    def subscribe(self, topic: str, callback: Callable[[bytes], None],
                  on_message: Callable[[Any], None] | None = None) -> LocalSubscription:
        sub = LocalSubscription(self, topic, callback, on_message)
        self.subscribers.setdefault(topic, []).append(sub)
        self._index(topic)
        if topic in self.latched:
            self._schedule(callback, self.latched[topic])
        return sub

    def queue(self, topic: str, latest: bool = False, messages: bool = False) -> LocalQueue:
        q = LocalQueue(self, topic, latest, messages)
        self.queues.setdefault(topic, []).append(q)
        self._index(topic)
        if topic in self.latched:
            q.put(self.latched[topic])
        return q

    def remove(self, endpoint: LocalSubscription | LocalQueue) -> None:
        table: dict = self.subscribers if isinstance(endpoint, LocalSubscription) else self.queues
        if endpoint in table.get(endpoint.topic_name, []):
            table[endpoint.topic_name].remove(endpoint)
            self._index(endpoint.topic_name)

    def _index(self, topic: str) -> None:
        """Note which kinds of sample ``topic``'s endpoints take (asked at every message, changed with them)."""
        takes = {q.messages for q in self.queues.get(topic, ())} | \
            {s.on_message is not None for s in self.subscribers.get(topic, ())}  # True: messages, False: bytes
        self._wants_bytes.discard(topic)
        self._takes_messages.discard(topic)
        if False in takes:
            self._wants_bytes.add(topic)
        if True in takes:
            self._takes_messages.add(topic)

    def publisher_count(self, topic: str) -> int:
        return self.publishers.get(topic, 0)

    def wants_bytes(self, topic: str) -> bool:
        """Whether an endpoint of ``topic`` in the process takes CDR bytes (a polled reader of bytes, a raw
        subscriber)."""
        return topic in self._wants_bytes

    def subscriber_count(self, topic: str) -> int:
        return len(self.subscribers.get(topic, ())) + len(self.queues.get(topic, ()))

    # --- delivery -------------------------------------------------------------------------------
    def deliver(self, topic: str, data: bytes | None, durable: bool = False, message: Any = None) -> None:
        """Queue ``data`` (and ``message``, the rosbags message it encodes, or None) for the topic's endpoints;
        ``data`` may be None only when no endpoint takes bytes (``wants_bytes``) and the topic is not durable."""
        if durable:
            assert data is not None, "a durable topic latches its bytes"
            self.latched[topic] = data
        queues, subscribers = self.queues.get(topic, ()), self.subscribers.get(topic, ())
        # one read-only copy of the message for every endpoint that takes messages
        copy = frozen(message) if message is not None and topic in self._takes_messages else None
        for q in queues:
            q.put(copy if copy is not None and q.messages else data)
        for sub in subscribers:
            if copy is not None and sub.on_message is not None:
                self._schedule(sub.on_message, copy)
            else:
                self._schedule(sub.callback, data)

    def _schedule(self, callback: Callable[[Any], None], data: Any) -> None:
        if not self._pending and not self._draining and self._timer is not None:
            self._timer.reset()
        self._pending.append((callback, data))

    def _drain(self) -> None:
        """Run the queued deliveries (and those they cause) for up to BUDGET_S, then leave the rest for the
        executor's next turn."""
        self._timer.cancel()
        pending, deadline = self._pending, time.monotonic() + BUDGET_S
        self._draining = True
        try:
            while pending:
                callback, data = pending.popleft()
                callback(data)
                if time.monotonic() > deadline:
                    break
        finally:
            self._draining = False
            if pending:
                self._timer.reset()


_BUS: InProcessBus | None = None


def enable(local_nodes: Iterable[str], clock_producers: Iterable[str] = ()) -> InProcessBus | None:
    """The process's bus for the graph nodes ``local_nodes`` (composed mode; ``clock_producers``: the nodes
    publishing the manifest's clock topic), unless WAVEDRIVER_INPROC=0."""
    global _BUS
    if os.environ.get(INPROC_ENV, "1") == "0":
        return None
    _BUS = InProcessBus(local_nodes, clock_producers)
    return _BUS


def bus() -> InProcessBus | None:
    """The process's bus, or None (separate processes, or in-process delivery switched off)."""
    return _BUS
