"""rclpy glue every WaveDriver node shares: parameters, QoS, readiness, the main() wrapper."""
from __future__ import annotations

import array
import os
import sys
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import rclpy
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.clock import Clock, ClockType
from rclpy.executors import ExternalShutdownException
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.task import Future
from std_msgs.msg import String

from wavedriver_sim.errors import InputError
from wavedriver_sim.params import Param, help_text, validate
from wavedriver_sim.scenario import SHARED

# Lockstep never drops: reliable, deep history, and late-matching subscribers get early samples.
DATA_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)
LATCHED_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=50, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
# /clock: volatile (the usual), but reliable and deep so a busy recorder keeps every tick.
CLOCK_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE)
READY_TOPIC = "/wavedriver/ready"
DONE_TOPIC = "/wavedriver/done"
SCENARIO_TOPIC = "/wavedriver/scenario"


def float64_field(values) -> array.array:
    """A float64[] message field from an array-like: the array.array rclpy keeps as is (no per-item copy)."""
    return array.array("d", np.ascontiguousarray(values, dtype=float).tobytes())


def steady_clock() -> Clock:
    """A wall (steady) clock for watchdog timers: they must tick before /clock exists."""
    return Clock(clock_type=ClockType.STEADY_TIME)


# The executor returns to Python this often (s) when nothing completes, to see rclpy.ok().
SPIN_SLICE_S = 0.5


class Finishing:
    """Mixin of nodes that end the run themselves (telescope, recorder): ``finish(code)``, first call wins.

    ``done`` is an rclpy Future the executor spins until (in C++, no Python loop per event); its
    result is the node's exit code.
    """

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.done = Future()

    @property
    def finished(self) -> bool:
        return self.done.done()

    @property
    def exit_code(self) -> int:
        return self.done.result() if self.done.done() else 0

    def finish(self, code: int = 0) -> None:
        if not self.done.done():
            self.done.set_result(code)


def spin_until(executor, future: Future) -> None:
    """Spin ``executor`` until ``future`` completes or rclpy shuts down (Ctrl-C, SIGTERM)."""
    while rclpy.ok() and not future.done():
        executor.spin_until_future_complete(future, timeout_sec=SPIN_SLICE_S)


def declare(node: Node, table: Sequence[Param]) -> dict[str, Any]:
    """Declare SHARED + ``table`` on ``node`` with descriptors; return validated values."""
    values = {}
    for p in (*SHARED, *table):
        desc = ParameterDescriptor(description=p.description)
        if isinstance(p.default, float) and (p.min is not None or p.max is not None):
            desc.floating_point_range = [FloatingPointRange(
                from_value=float(p.min if p.min is not None else -1e308),
                to_value=float(p.max if p.max is not None else 1e308))]
        elif isinstance(p.default, int) and not isinstance(p.default, bool) and p.min is not None:
            desc.integer_range = [IntegerRange(from_value=int(p.min), to_value=int(p.max if p.max is not None
                                                                                     else 2**62))]
        if p.choices:
            desc.additional_constraints = "one of: " + ", ".join(p.choices)
        node.declare_parameter(p.name, p.default, desc)  # list defaults must be non-empty (typed by element)
        values[p.name] = node.get_parameter(p.name).value
    shared = validate(SHARED, {p.name: values[p.name] for p in SHARED}, node.get_name())
    own = validate(table, {p.name: values[p.name] for p in table}, node.get_name())
    return {**shared, **own}


class ReadyAnnouncer:
    """Publishes the node's name on /wavedriver/ready once every subscription has a publisher."""

    def __init__(self, node: Node, subscriptions: Sequence[Any]):
        self._node, self._subs = node, list(subscriptions)
        self._pub = node.create_publisher(String, READY_TOPIC, LATCHED_QOS)
        self._timer = node.create_timer(0.05, self._check, clock=steady_clock())

    def _check(self) -> None:
        if all(s.get_publisher_count() > 0 for s in self._subs):
            self._pub.publish(String(data=self._node.get_name()))
            self._node.destroy_timer(self._timer)


def run(make_node: Callable[[], Node], name: str, summary: str, table: Sequence[Param],
        argv: Sequence[str] | None = None) -> int:
    """Entry point body shared by every node: --help, init, spin until finished, clean shutdown."""
    argv = list(sys.argv if argv is None else argv)
    user_args = argv[1:argv.index("--ros-args")] if "--ros-args" in argv else argv[1:]
    if "-h" in user_args or "--help" in user_args:
        print(help_text(name, summary, (*SHARED, *table)))
        return 0
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    rclpy.init(args=argv)
    code = 0
    try:
        node = make_node()
    except InputError as exc:
        print(f"{name}: error: {exc}", file=sys.stderr)
        rclpy.try_shutdown()
        return 2
    executor = EventsExecutor()
    executor.add_node(node)
    try:
        spin_until(executor, node.done if isinstance(node, Finishing) else Future())
        code = int(getattr(node, "exit_code", 0))
    except (KeyboardInterrupt, ExternalShutdownException):
        code = 0
    finally:
        shutdown([node])
    return code


def shutdown(nodes: Sequence[Node]) -> None:
    """Close (e.g. the recorder's bag) and destroy ``nodes`` in reverse start order, then rclpy."""
    for node in reversed(list(nodes)):
        close = getattr(node, "close", None)
        if close is not None:
            close()
        node.destroy_node()
    rclpy.try_shutdown()
