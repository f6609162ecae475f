"""Bag playback planning, ROS-free: which topics to republish under which names, with which QoS,
and when (wall time) each message is due.  The ``play`` subcommand (:mod:`wavedriver_sim.cli.play`)
does the publishing with rclpy.
"""
from __future__ import annotations

import re
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

from wavedriver_sim.bag.read import BagReader, BagTopic
from wavedriver_sim.errors import InputError

CLOCK_TOPIC = "/clock"
DEFAULT_DEPTH = 10  # rosbag2's default history depth when a recorded profile gives none
_NAMESPACE = re.compile(r"^/?[A-Za-z_][A-Za-z0-9_]*(/[A-Za-z_][A-Za-z0-9_]*)*/?$")


@dataclass(frozen=True)
class QosSpec:
    """The QoS to offer on a replayed topic, from the bag's first recorded profile (rmw policy names)."""

    history: str = "keep_last"
    depth: int = DEFAULT_DEPTH
    reliability: str = "reliable"
    durability: str = "volatile"

    @classmethod
    def from_recorded(cls, profiles: Sequence[dict]) -> QosSpec:
        if not profiles:
            return cls()
        p = profiles[0]
        history = "keep_all" if p.get("history") == "keep_all" else "keep_last"
        depth = int(p.get("depth") or 0) or DEFAULT_DEPTH
        reliability = str(p.get("reliability")) if p.get("reliability") in ("reliable", "best_effort") else "reliable"
        durability = str(p.get("durability")) if p.get("durability") in ("volatile", "transient_local") else "volatile"
        return cls(history, depth, reliability, durability)


@dataclass(frozen=True)
class Track:
    """One replayed topic: the bag's topic and the name it is published under."""

    topic: BagTopic
    name: str
    qos: QosSpec


def namespaced(name: str, namespace: str) -> str:
    """``name`` (absolute) under ``namespace``: ('/telescope/residual', 'run1') -> '/run1/telescope/residual'."""
    ns = namespace.strip("/")
    return f"/{ns}{name}" if ns else name


def check_namespace(namespace: str) -> None:
    if namespace and not _NAMESPACE.match(namespace):
        raise InputError(f"--namespace {namespace!r} is not a ROS namespace (letters, digits, '_', separated by '/')")


def plan(bag: BagReader, topics: Iterable[str] | None = None, namespace: str = "") -> list[Track]:
    """The tracks to replay: ``topics`` (all if None or empty) but the recorded /clock (play makes its own).

    InputError naming unknown topics (and listing the bag's) or topics without a usable schema.
    """
    check_namespace(namespace)
    chosen = list(topics or [])
    unknown = [t for t in chosen if t not in bag.topics]
    if unknown:
        raise InputError(f"--topics: {', '.join(unknown)} not in bag {bag.file.parent} (it has "
                         f"{', '.join(sorted(bag.topics))})")
    names = chosen or sorted(bag.topics)
    tracks = []
    for name in names:
        topic = bag.topics[name]
        if name == CLOCK_TOPIC:
            continue
        if not topic.msgtype:
            raise InputError(f"bag {bag.file}: topic {name} has no schema, so no message type to publish")
        tracks.append(Track(topic, namespaced(name, namespace), QosSpec.from_recorded(topic.offered_qos)))
    return tracks


class Pacer:
    """Wall-clock deadlines for bag log times: message at t is due rate-scaled after the first.

    rate: playback speed (1 = real time); 0 = as fast as possible (never waits).
    """

    def __init__(self, rate: float, sleep=time.sleep, clock=time.monotonic):
        if rate < 0:
            raise InputError(f"--rate {rate:g} must be >= 0 (0: as fast as possible)")
        self.rate = rate
        self._sleep, self._clock = sleep, clock
        self._t0: int | None = None
        self._w0 = 0.0

    def due(self, t_ns: int) -> float:
        """Wall time (clock units, s) at which the message logged at ``t_ns`` is due."""
        if self._t0 is None:
            self._t0, self._w0 = t_ns, self._clock()
        return self._w0 + (t_ns - self._t0) * 1e-9 / self.rate if self.rate else self._w0

    def wait(self, t_ns: int) -> None:
        """Sleep until the message logged at ``t_ns`` is due (at once if late or rate 0)."""
        delay = self.due(t_ns) - self._clock()
        if self.rate and delay > 0:
            self._sleep(delay)
