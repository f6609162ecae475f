"""Bag playback, ROS-free: which topics to republish under which names, with which QoS, when (wall time) each
message is due, and the player that walks the bag (:class:`Player`: pause, seek, speed, loop, a start offset
and a playback duration, as ``ros2 bag play``).  The ``play`` subcommand (:mod:`wavedriver_sim.cli.play`) does
the publishing with rclpy, and its Foxglove server drives the player's controls.
"""
from __future__ import annotations

import re
import threading
import time
from collections.abc import Callable, Iterable, Sequence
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
    """Wall-clock deadlines for bag log times: message at t is due rate-scaled after the first (or after the
    bag time of the last :meth:`anchor`).

    rate: playback speed (1 = real time); 0 = as fast as possible (never waits).
    """

    def __init__(self, rate: float, sleep=time.sleep, clock=time.monotonic):
        if rate < 0:
            raise InputError(f"--rate {rate:g} must be >= 0 (0: as fast as possible)")
        self.rate = rate
        self._sleep, self._clock = sleep, clock
        self._t0: int | None = None
        self._w0 = 0.0

    def anchor(self, t_ns: int, rate: float | None = None) -> None:
        """From now on, bag time ``t_ns`` is due now (after a pause, a seek; ``rate``: a new speed)."""
        if rate is not None:
            self.rate = rate
        self._t0, self._w0 = t_ns, self._clock()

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


PLAYING, PAUSED, ENDED = "playing", "paused", "ended"


@dataclass(frozen=True)
class PlayState:
    """What the player reports: ``status`` (PLAYING, PAUSED, ENDED), the bag time it is at (the last message
    played, or the time it seeked to), its speed, whether this report follows a seek."""

    status: str
    time_ns: int
    speed: float
    did_seek: bool = False


class Player:
    """Plays ``tracks`` of ``bag`` in log-time order on the wall clock, from ``start_offset_s`` after the bag's
    first message for ``duration_s`` of bag time (None: to its end), again from the start when ``loop``.

    :meth:`run` calls ``emit(topic, t_ns, data)`` for each message when it is due, ``on_jump(t_ns)`` when the
    bag time jumps (a seek, a new loop), ``on_state(state)`` when the player changes state by itself (the end
    of the bag).  :meth:`request` (pause or play, speed, seek: the Foxglove playback controls) and :meth:`stop`
    may be called from other threads.  A seek outside [start, end] is clamped to it.
    """

    def __init__(self, bag: BagReader, tracks: Sequence[Track], rate: float, *, start_offset_s: float = 0.0,
                 duration_s: float | None = None, loop: bool = False, clock=time.monotonic):
        if start_offset_s < 0:
            raise InputError(f"--start-offset {start_offset_s:g} s must be >= 0")
        if duration_s is not None and duration_s <= 0:
            raise InputError(f"--playback-duration {duration_s:g} s must be > 0 (default: to the end of the bag)")
        span_s = (bag.end_ns - bag.start_ns) * 1e-9
        if start_offset_s > span_s:
            raise InputError(f"--start-offset {start_offset_s:g} s is past the end of the bag ({span_s:.6g} s of "
                             "bag time)")
        self.bag, self.topics = bag, [t.topic.name for t in tracks]
        self.start_ns = bag.start_ns + round(start_offset_s * 1e9)
        self.end_ns = bag.end_ns if duration_s is None else min(bag.end_ns, self.start_ns + round(duration_s * 1e9))
        self.loop = loop
        self.pacer = Pacer(rate, clock=clock)
        self._clock = clock
        self._cond = threading.Condition()
        self._paused = self._stopped = False
        self._seek: int | None = None
        self.time_ns = self.start_ns
        self.status = PLAYING
        self.played = 0
        self.loops = 0

    @property
    def time_range(self) -> tuple[int, int]:
        """The bag time the player can be at: [start, end] ns."""
        return self.start_ns, self.end_ns

    def state(self, did_seek: bool = False) -> PlayState:
        return PlayState(self.status, self.time_ns, self.pacer.rate, did_seek)

    def request(self, play: bool | None = None, speed: float | None = None, seek_ns: int | None = None) -> PlayState:
        """Pause (``play`` False) or play (True), set the speed (> 0) and/or seek; the state after it."""
        with self._cond:
            if seek_ns is not None:
                seek_ns = min(max(int(seek_ns), self.start_ns), self.end_ns)
                self._seek, self.time_ns = seek_ns, seek_ns
                if self.status == ENDED:
                    self.status = PAUSED if self._paused else PLAYING
            if speed is not None and speed > 0 and speed != self.pacer.rate:
                self.pacer.anchor(self.time_ns, speed)
            if play is not None and play == self._paused:  # a change
                self._paused = not play
                if play:
                    self.pacer.anchor(self.time_ns)
            if self.status != ENDED:
                self.status = PAUSED if self._paused else PLAYING
            self._cond.notify_all()
            return self.state(did_seek=seek_ns is not None)

    def stop(self) -> None:
        with self._cond:
            self._stopped = True
            self._cond.notify_all()

    def _wait(self, t_ns: int) -> str:
        """Wait (under the lock) until the message at ``t_ns`` is due: 'emit', 'seek' or 'stop'."""
        while True:
            if self._stopped:
                return "stop"
            if self._seek is not None:
                return "seek"
            if self._paused:
                self._cond.wait()
                continue
            delay = self.pacer.due(t_ns) - self._clock() if self.pacer.rate else 0.0
            if delay <= 0:
                return "emit"
            self._cond.wait(timeout=delay)

    def run(self, emit: Callable[[str, int, bytes], None], on_jump: Callable[[int], None] = lambda t: None,
            on_state: Callable[[PlayState], None] = lambda s: None) -> int:
        """Play until the end of the window (for ever with ``loop``) or :meth:`stop`; the messages played."""
        position = self.start_ns
        with self._cond:
            self.pacer.anchor(position)
        while True:
            jumped: int | None = None
            for topic, _, t_ns, data in self.bag.messages(self.topics, start_ns=position, end_ns=self.end_ns):
                with self._cond:
                    verdict = self._wait(t_ns)
                    if verdict == "stop":
                        return self.played
                    if verdict == "seek" and self._seek is not None:
                        jumped, self._seek = self._seek, None
                        self.pacer.anchor(jumped)
                        break
                    self.time_ns = t_ns
                emit(topic, t_ns, data)
                self.played += 1
            if jumped is None:  # the end of the window
                with self._cond:
                    if self._stopped:
                        return self.played
                    if self._seek is not None:
                        jumped, self._seek = self._seek, None
                    elif self.loop:
                        jumped = self.start_ns
                        self.loops += 1
                    else:
                        self.status = ENDED
                        self.time_ns = self.end_ns
                    if jumped is not None:
                        self.time_ns = jumped
                        self.pacer.anchor(jumped)
                if jumped is None:
                    on_state(self.state())
                    return self.played
            position = jumped
            on_jump(jumped)
