"""rclpy glue every WaveDriver node shares: the lifecycle base node, manifest-built endpoints, QoS, parameters.

:class:`GraphNode` is an rclpy ``LifecycleNode``.  Construction declares the parameters (start-up
ones read-only) and validates them; ``on_configure`` runs the node's set-up (calibration, caches,
the bag) and creates its publishers and subscriptions from the graph manifest; ``on_activate``
waits until every endpoint it owns is matched (so a lockstep message is never published into the
void) and starts the node; deactivate, cleanup and shutdown close everything.  A lifecycle manager
(``wavedriver launch``) drives the transitions through the standard lifecycle_msgs services.
"""
from __future__ import annotations

import contextlib
import faulthandler
import functools
import gc
import importlib
import os
import signal
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from typing import Any

import rclpy
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.duration import Duration
from rclpy.exceptions import InvalidParameterTypeException, InvalidParameterValueException
from rclpy.executors import ExternalShutdownException
from rclpy.experimental import EventsExecutor
from rclpy.lifecycle import LifecycleNode, LifecycleState, TransitionCallbackReturn
from rclpy.node import Node
from rclpy.publisher import Publisher
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    QoSCompatibility,
    QoSProfile,
    ReliabilityPolicy,
    qos_check_compatible,
)
from rclpy.signals import SignalHandlerOptions
from rclpy.task import Future

from wavedriver_sim.errors import InputError
from wavedriver_sim.graph import dds_env, diagnostics, inproc, messages, rclpy_ext
from wavedriver_sim.graph import manifest as graph_manifest
from wavedriver_sim.graph.exit_deadline import TEARDOWN_TIMEOUT_S, exit_deadline
from wavedriver_sim.graph.params import Param, help_text, validate
from wavedriver_sim.graph.rclpy_ext import PolledSubscription
from wavedriver_sim.graph.scenario import SHARED, rates

PUBLISHER_DEPTH = 1000  # samples a VOLATILE publisher keeps for a reliable reader that lags (10 s of 100 Hz frames)
WIRING_POLL_S = 0.005
# The executor returns to Python this often (s) when nothing completes, to see rclpy.ok().
SPIN_SLICE_S = 0.5
STOP_POLL_S = 0.05  # steady time between two looks at the stop request while spinning
ACK_TIMEOUT_S = 2.0  # steady time a stopping node waits for its readers to acknowledge what it published
# ... and at the cleanup transition: the launcher cleans up once the recorder holds every message, so this
# wait only matters for a user's own lifecycle calls; short, as the nodes of a composed process clean up in turn
CLEANUP_ACK_TIMEOUT_S = 0.5
SUCCESS, FAILURE = TransitionCallbackReturn.SUCCESS, TransitionCallbackReturn.FAILURE


def qos_profile(qos: graph_manifest.QosClass) -> QoSProfile:
    """The rclpy profile of a manifest QoS class: KEEP_LAST of its depth, its reliability and durability."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=qos.depth,
                      reliability=ReliabilityPolicy[qos.reliability.upper()],
                      durability=DurabilityPolicy[qos.durability.upper()])


def offered(qos: QoSProfile) -> QoSProfile:
    """What a graph publisher of class ``qos`` offers: a VOLATILE class keeps at least PUBLISHER_DEPTH samples,
    so a recorder running behind on a busy machine finds none overwritten (the ROS default depth 10 lost
    telemetry so); readers keep the class's own profile."""
    if qos.durability != DurabilityPolicy.VOLATILE or qos.depth >= PUBLISHER_DEPTH:
        return qos
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=PUBLISHER_DEPTH, reliability=qos.reliability,
                      durability=qos.durability)


def keep_all(qos: QoSProfile) -> QoSProfile:
    """``qos`` with KEEP_ALL history: a reader (the recorder, a manager) that must lose nothing queued."""
    return QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=qos.reliability, durability=qos.durability)


class StopRequest:
    """The first SIGINT/SIGTERM a node process receives; a steady timer of :func:`spin_until` sees it
    and ends the spin.

    The handler only records the signal, so a stop never lands inside a callback (a frame, a bag
    write), and rclpy's context stays valid while the node stops: it still waits for its readers'
    acknowledgements and closes its files.  (rclpy's own handler would shut the context down at once,
    and the messages still in a DDS writer would die with it.)  The one exception is a block marked
    :meth:`interruptible`: long set-up (a calibration, a beam propagation) that a stop ends at once.
    """

    def __init__(self) -> None:
        self.signal_name: str | None = None
        self._interruptible = 0

    def install(self) -> None:
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self._record)

    @contextlib.contextmanager
    def interruptible(self) -> Iterator[None]:
        """A block that a stop request ends with KeyboardInterrupt, at once or at its start if one came
        before: for set-up whose files are written atomically (wavedriver_sim.atomic_file)."""
        if self.signal_name is not None:
            raise KeyboardInterrupt
        self._interruptible += 1
        try:
            yield
        finally:
            self._interruptible -= 1

    def _record(self, signum, _frame) -> None:
        self.signal_name = self.signal_name or signal.Signals(signum).name
        if self._interruptible:
            raise KeyboardInterrupt


STOP = StopRequest()


def init_process(args: Sequence[str]) -> None:
    """rclpy for a process of graph nodes: stop signals go to :data:`STOP`, not to rclpy's handler."""
    faulthandler.enable()  # a fatal error in a node (e.g. at interpreter exit) prints every thread's Python stack
    rclpy.init(args=list(args), signal_handler_options=SignalHandlerOptions.NO)
    STOP.install()


def await_acknowledgements(publishers: Sequence[Publisher], timeout_s: float) -> list[str]:
    """Wait (steady time, ``timeout_s`` in all) until every matched reliable reader has acknowledged what
    ``publishers`` sent; the topics still unacknowledged.  A DDS writer's unacknowledged samples are lost
    when it is destroyed, so a stopping node calls this first."""
    deadline = time.monotonic() + timeout_s
    late = []
    for pub in publishers:
        if not pub.wait_for_all_acked(Duration(nanoseconds=int(1e9 * max(0.0, deadline - time.monotonic())))):
            late.append(pub.topic_name)
    return late


def _decoded(callback: Callable, msgtype: str, data: bytes) -> None:
    callback(messages.decode(data, msgtype))


def steady_clock() -> Clock:
    """A steady clock for watchdog timers: they must tick whether or not simulated time moves."""
    return Clock(clock_type=ClockType.STEADY_TIME)


def message_class(msgtype: str):
    """pkg/msg/Type -> the generated Python class."""
    pkg, _, name = msgtype.split("/")
    return getattr(importlib.import_module(f"{pkg}.msg"), name)


def _descriptor(p: Param, read_only: bool) -> ParameterDescriptor:
    desc = ParameterDescriptor(description=p.description, read_only=read_only)
    if isinstance(p.default, float) and (p.min is not None or p.max is not None):
        desc.floating_point_range = [FloatingPointRange(
            from_value=float(p.min if p.min is not None else -1e308),
            to_value=float(p.max if p.max is not None else 1e308))]
    elif isinstance(p.default, int) and not isinstance(p.default, bool) and p.min is not None:
        desc.integer_range = [IntegerRange(from_value=int(p.min), to_value=int(p.max if p.max is not None
                                                                                 else 2**62))]
    if p.choices:
        desc.additional_constraints = "one of: " + ", ".join(p.choices)
    return desc


def declare(node, table: Sequence[Param], runtime: Sequence[str] = ()) -> dict[str, Any]:
    """Declare SHARED + ``table`` on ``node`` (read-only unless named in ``runtime``); return validated values."""
    values = {}
    for p in (*SHARED, *table):
        # list defaults must be non-empty (the parameter is typed by its element)
        try:
            node.declare_parameter(p.name, p.default, _descriptor(p, read_only=p.name not in runtime))
        except (InvalidParameterValueException, InvalidParameterTypeException) as exc:
            raise InputError(f"{node.get_name()}.{p.name}: {exc}") from None
        values[p.name] = node.get_parameter(p.name).value
    if not node.get_parameter("use_sim_time").value:
        raise InputError(f"{node.get_name()}: use_sim_time must be true (the telescope's /clock is the graph's time)")
    shared = validate(SHARED, {p.name: values[p.name] for p in SHARED}, node.get_name())
    own = validate(table, {p.name: values[p.name] for p in table}, node.get_name())
    return {**shared, **own}


class SimTimeLogger:
    """The node's rcutils logger, each line prefixed with the node's simulated time.

    ROS 2 stamps log records with the system clock whatever the node's clock; the prefix puts
    the simulated time (``[sim 12.340 s]``) in the text itself.
    """

    def __init__(self, node: LifecycleNode):
        self._node, self._logger = node, LifecycleNode.get_logger(node)

    def _text(self, message: str) -> str:
        return f"[sim {self._node.get_clock().now().nanoseconds * 1e-9:.3f} s] {message}"

    def debug(self, message: str) -> None:
        self._logger.debug(self._text(message))

    def info(self, message: str) -> None:
        self._logger.info(self._text(message))

    def warning(self, message: str) -> None:
        self._logger.warning(self._text(message))

    def error(self, message: str) -> None:
        self._logger.error(self._text(message))

    def fatal(self, message: str) -> None:
        self._logger.fatal(self._text(message))

    def __getattr__(self, name: str):  # the rest of rcutils' logger API (severity, children, ...)
        return getattr(self._logger, name)


class GraphNode(rclpy_ext.ClockOnDemand, LifecycleNode):
    """Base of every WaveDriver node: lifecycle, parameters, endpoints from the graph manifest.

    Subclasses set NAME, SUMMARY, TABLE (and RUNTIME: parameters that may change while running)
    and implement :meth:`configure` (create endpoints with :meth:`publisher` / :meth:`subscribe`,
    heavy set-up), optionally :meth:`activate`, :meth:`on_runtime_parameters` and :meth:`close`.

    Diagnostics (:mod:`wavedriver_sim.graph.diagnostics`): from configure on, every ``diagnostics_period_s``
    of steady time the node publishes its DiagnosticArray on the manifest's ``diagnostics`` topic (if the
    manifest has one and names the node among its producers).  A node marks each frame it handles with
    ``self.progress.handled(frame, stamp_ns)`` and adds its own figures in :meth:`diagnose` (and, for more
    statuses than its own, :meth:`extra_statuses`); per-frame figures are kept only while ``self.reporting``.
    """

    NAME = ""
    SUMMARY = ""
    TABLE: tuple[Param, ...] = ()
    RUNTIME: tuple[str, ...] = ()

    def __init__(self, **kwargs):
        kwargs.setdefault("parameter_overrides", [])
        super().__init__(self.NAME, **kwargs)
        rclpy_ext.install(self)
        self.p = declare(self, self.TABLE, self.RUNTIME)
        self.rates = rates(self.p)
        self.manifest = graph_manifest.load(self.p["graph_manifest"] or None)
        self.done = Future()  # completes at the shutdown transition; the process then exits
        self._sim_logger = SimTimeLogger(self)
        self._endpoints: list[tuple[Any, int]] = []  # (publisher or (polled) subscription, minimum matches)
        self._configured = False
        self.progress = diagnostics.Progress()
        self._diagnostics: tuple[Any, Any, diagnostics.RateWindow] | None = None  # publisher, timer, window
        self._diagnostics_failed = False
        self.reporting = False  # True while the node reports: per-frame figures are then kept until the next report
        if self.RUNTIME:
            self.add_on_set_parameters_callback(self._on_set_parameters)

    def get_logger(self):
        """The node's logger; lines carry the simulated time (see :class:`SimTimeLogger`)."""
        return getattr(self, "_sim_logger", None) or super().get_logger()

    def destroy_node(self) -> None:
        rclpy_ext.detach_time_source(self)  # its /clock subscription goes before the node
        self._destroy_endpoints()  # rclpy's destroy_node does not know the polled subscriptions
        super().destroy_node()

    def flush(self, timeout_s: float = ACK_TIMEOUT_S) -> None:
        """Wait until the node's readers have what it published (a warning names the topics they have not)."""
        if not self.context.ok():
            return
        publishers = [ep for ep, _ in self._endpoints if isinstance(ep, Publisher)]
        late = await_acknowledgements(publishers, timeout_s)
        if late:
            self.get_logger().warning(f"stopping with messages not acknowledged within {timeout_s:.3g} s on "
                                      f"{', '.join(late)}: a reader may miss them")

    def _destroy_endpoints(self) -> None:
        for ep, _ in self._endpoints:
            if isinstance(ep, Publisher):
                self.destroy_lifecycle_publisher(ep)
            elif isinstance(ep, (PolledSubscription, inproc.LocalSubscription, inproc.LocalQueue)):
                ep.destroy()
            else:
                self.destroy_subscription(ep)
        self._endpoints = []

    # --- endpoints from the manifest -------------------------------------------------------
    def qos(self, topic: graph_manifest.TopicEntry) -> QoSProfile:
        """The rclpy profile of ``topic``'s manifest QoS class (what its readers ask for)."""
        return qos_profile(self.manifest.qos[topic.qos])

    def _local(self, topic: graph_manifest.TopicEntry) -> inproc.InProcessBus | None:
        """The process's in-process bus if ``topic`` is local to it (composed mode), else None (DDS)."""
        bus = inproc.bus()
        return bus if bus is not None and bus.is_local(topic.producers) else None

    def publisher(self, name: str):
        """Lifecycle publisher of manifest topic ``name`` (its type and QoS class); in a composed process, for a
        topic local to it, an :class:`~wavedriver_sim.graph.inproc.LocalPublisher` over it."""
        topic = self.manifest.topic(name)
        pub = self.create_lifecycle_publisher(message_class(topic.msgtype), topic.name, offered(self.qos(topic)))
        readers = len(self.manifest.consumers_running(topic, self.rates)) + (topic.name in self.p["recorded_topics"])
        self._endpoints.append((pub, readers))
        bus = self._local(topic)
        if bus is not None:
            return inproc.LocalPublisher(bus, pub, durable=self.manifest.qos[topic.qos].durability != "volatile")
        return pub

    @staticmethod
    def send(pub, msg: Any) -> None:
        """Publish rosbags message ``msg`` on ``pub`` (one of :meth:`publisher`'s) as CDR bytes; a publisher of the
        in-process bus hands ``msg`` to the subscribers in the process instead and encodes it only for the endpoints
        that take bytes (``msg`` must not change afterwards)."""
        if isinstance(pub, inproc.LocalPublisher):
            pub.send(msg)
        else:
            pub.publish(messages.encode(msg))

    def subscribe(self, name: str, callback: Callable, raw: bool = False):
        """Subscription to manifest topic ``name``: the callback gets its :mod:`~wavedriver_sim.graph.messages` message,
        or with ``raw`` the CDR bytes (from the in-process bus for a topic local to a composed process)."""
        topic = self.manifest.topic(name)
        on_bytes = callback if raw else functools.partial(_decoded, callback, topic.msgtype)
        bus = self._local(topic)
        if bus is not None:
            local = bus.subscribe(self.resolve_topic_name(topic.name), on_bytes,
                                  on_message=None if raw else callback)
            self._endpoints.append((local, 1))
            return local
        sub = self.create_subscription(message_class(topic.msgtype), topic.name, on_bytes, self.qos(topic), raw=True)
        self._endpoints.append((sub, 1))
        return sub

    def polled_subscription(self, name: str, event_callbacks=None, minimum: int = 1,
                            messages: bool = False) -> PolledSubscription | inproc.LocalQueue:
        """KEEP_ALL subscription to manifest topic ``name`` that the node takes from (raw CDR): its samples wait
        in the reader, none dropped, until :meth:`PolledSubscription.take_all` (in the in-process bus's queue for
        a topic local to a composed process; with ``messages`` that queue holds what was sent as a message as
        the message, for the node to encode).  Activation waits for ``minimum`` publishers (and every compatible
        one on the graph)."""
        topic = self.manifest.topic(name)
        bus = self._local(topic)
        if bus is not None:
            queue = bus.queue(self.resolve_topic_name(topic.name), messages=messages)
            self._endpoints.append((queue, minimum))
            return queue
        sub = PolledSubscription(self, message_class(topic.msgtype), topic.name, keep_all(self.qos(topic)),
                                 event_callbacks=event_callbacks)
        self._endpoints.append((sub, minimum))
        return sub

    def unmatched(self) -> list[str]:
        """Endpoints still short of their matches: the manifest's minimum, or every compatible one on the graph."""
        out = []
        bus = inproc.bus()
        for ep, minimum in self._endpoints:
            if isinstance(ep, (inproc.LocalSubscription, inproc.LocalQueue)):
                have, want, kind = ep.get_publisher_count(), minimum, "in-process publisher"
                if have < want:
                    out.append(f"{ep.topic_name} ({have} of {want} {kind}s)")
                continue
            if isinstance(ep, Publisher):
                peers = self.get_subscriptions_info_by_topic(ep.topic_name)
                compatible = sum(qos_check_compatible(ep.qos_profile, i.qos_profile)[0] == QoSCompatibility.OK
                                 for i in peers)
                have, kind = ep.get_subscription_count(), "subscriber"
                if bus is not None:  # readers in this process are on the bus, not on DDS
                    local = bus.subscriber_count(ep.topic_name)
                    have, compatible = have + local, compatible + local
            else:
                peers = self.get_publishers_info_by_topic(ep.topic_name)
                compatible = sum(qos_check_compatible(i.qos_profile, ep.qos_profile)[0] == QoSCompatibility.OK
                                 for i in peers)
                have, kind = ep.get_publisher_count(), "publisher"
            want = max(minimum, compatible)
            if have < want:
                out.append(f"{ep.topic_name} ({have} of {want} {kind}s matched)")
        return out

    # --- lifecycle ---------------------------------------------------------------------------
    def on_configure(self, state: LifecycleState) -> TransitionCallbackReturn:
        try:
            self.configure()
        except InputError as exc:
            self.get_logger().error(f"configure failed: {exc}")
            return FAILURE
        except KeyboardInterrupt:  # a stop request inside a STOP.interruptible() block of configure
            self.get_logger().info(f"{STOP.signal_name} during configure: not configured")
            return FAILURE
        except Exception as exc:
            if STOP.signal_name is None:
                raise
            # the stop's KeyboardInterrupt re-raised by a C/C++ layer as another exception (pybind11 makes it a
            # RuntimeError): still a stop during configure, not a failure of the node
            self.get_logger().info(f"{STOP.signal_name} during configure: not configured "
                                   f"({type(exc).__name__}: {exc})")
            return FAILURE
        self._configured = True
        self._start_diagnostics()
        return SUCCESS

    def on_activate(self, state: LifecycleState) -> TransitionCallbackReturn:
        deadline = time.monotonic() + self.p["startup_timeout_s"]
        while (missing := self.unmatched()) and time.monotonic() < deadline and STOP.signal_name is None:
            time.sleep(WIRING_POLL_S)
        if missing and STOP.signal_name is not None:
            self.get_logger().info(f"{STOP.signal_name} while waiting for {', '.join(missing)}: not activated")
            return FAILURE
        if missing:
            self.get_logger().error(f"not wired after {self.p['startup_timeout_s']:g} s: {', '.join(missing)}")
            return FAILURE
        ret = super().on_activate(state)  # enables the lifecycle publishers
        if ret == SUCCESS:
            # What configure built (calibrations, matrices, imported modules) leaves the cyclic
            # collector's scans: the lockstep's per-frame garbage has no cycles, and full collections
            # re-traversing the start-up heap slowed every frame (README, Speed).
            gc.freeze()
            self.activate()
        return ret

    def on_cleanup(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.flush(CLEANUP_ACK_TIMEOUT_S)
        self.close()
        self._stop_diagnostics()
        self._destroy_endpoints()
        self._configured = False
        return SUCCESS

    def on_shutdown(self, state: LifecycleState) -> TransitionCallbackReturn:
        self.close()
        self._stop_diagnostics()
        if not self.done.done():
            self.done.set_result(0)
        return SUCCESS

    def configure(self) -> None:
        """Heavy set-up and endpoints (raise InputError for a clear configure failure)."""

    def activate(self) -> None:
        """Called once the node's endpoints are matched and its publishers enabled."""

    def close(self) -> None:
        """Release what configure opened (idempotent)."""

    # --- diagnostics ------------------------------------------------------------------------
    def diagnose(self) -> tuple[int, str, list[tuple[str, Any]]]:
        """The node's own figures for its next report: (level, one-line message or '' for the default, values
        after the common ones).  Called once per report (so a node may close its own windows here)."""
        return diagnostics.OK, "", []

    def report_time_ns(self) -> int:
        """Simulated time of a report (its stamp, and the telescope's newest frame for the lag): the node's clock."""
        return self.get_clock().now().nanoseconds

    def extra_statuses(self) -> list[diagnostics.Status]:
        """Statuses the node reports after its own (the recorder: one per recorded topic)."""
        return []

    def _start_diagnostics(self) -> None:
        topic = self.manifest.role_topic("diagnostics")
        period = self.p["diagnostics_period_s"]
        if topic is None or not period or self.NAME not in topic.producers or self._diagnostics is not None:
            return
        # a plain publisher, not a lifecycle one: the node reports while inactive too
        pub = self.create_publisher(message_class(topic.msgtype), topic.name, offered(self.qos(topic)))
        self._endpoints.append((pub, int(topic.name in self.p["recorded_topics"])))
        bus = self._local(topic)
        if bus is not None:  # the recorder in this process reads it from the bus
            pub = inproc.LocalPublisher(bus, pub, durable=self.manifest.qos[topic.qos].durability != "volatile")
        timer = self.create_timer(period, self._report_diagnostics, clock=steady_clock())
        self._diagnostics = (pub, timer, diagnostics.RateWindow(time.monotonic()))
        self.reporting = True

    def _stop_diagnostics(self) -> None:
        if self._diagnostics is not None:
            self.destroy_timer(self._diagnostics[1])
            self._diagnostics = None  # the publisher goes with the other endpoints
        self.reporting = False

    def _report_diagnostics(self) -> None:
        if self._diagnostics is None or not self.context.ok():
            return
        pub, _, window = self._diagnostics
        try:
            clock_ns = self.report_time_ns()
            rates = window.close(time.monotonic(), self.progress)
            state = rclpy_ext.lifecycle_state(self)
            level, message, own = self.diagnose()
            values = diagnostics.common_values(state, self.progress, rates, clock_ns, self.rates.base_rate_hz)
            message = message or (f"{state}, frame {self.progress.frame}, {rates['real_time_factor']:.1f}x real time"
                                  if self.progress.frame >= 0 else state)
            status = diagnostics.Status(self.get_name(), self.get_namespace(), level, message, values + own)
            pub.publish(diagnostics.encode(clock_ns, [status, *self.extra_statuses()]))
        except Exception as exc:  # noqa: BLE001 - a report must never stop the node's lockstep work
            if not self._diagnostics_failed:
                self._diagnostics_failed = True
                self.get_logger().error(f"diagnostics report failed ({type(exc).__name__}: {exc}); the node "
                                        "goes on (a later failure is not logged)")

    # --- run-time parameters -------------------------------------------------------------
    def _on_set_parameters(self, params) -> SetParametersResult:
        table = {p.name: p for p in self.TABLE}
        try:
            values = {p.name: table[p.name].check(p.value, self.get_name()) for p in params if p.name in self.RUNTIME}
            if values and self._configured:
                self.on_runtime_parameters(values)
        except InputError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        self.p.update(values)
        return SetParametersResult(successful=True)

    def on_runtime_parameters(self, values: dict[str, Any]) -> None:
        """Apply RUNTIME parameter changes (already validated)."""


def spin_until(executor, future: Future, node: Node) -> None:
    """Spin ``executor`` (which services ``node``) until ``future`` completes, a stop signal comes
    (:data:`STOP`) or rclpy shuts down."""
    stopped = Future()

    def watch() -> None:  # a timer, not the spin's timeout: a busy EventsExecutor does not return at it
        if STOP.signal_name is not None and not stopped.done():
            stopped.set_result(STOP.signal_name)

    timer = node.create_timer(STOP_POLL_S, watch, clock=steady_clock())
    try:
        either = wait_any([future, stopped])
        while rclpy.ok() and not either.done():
            executor.spin_until_future_complete(either, timeout_sec=SPIN_SLICE_S)
    finally:
        node.destroy_timer(timer)


def wait_any(futures: Sequence[Future]) -> Future:
    """A future that completes when one of ``futures`` has."""
    return _completes_when(any, futures)


def wait_all(futures: Sequence[Future]) -> Future:
    """A future that completes when every one of ``futures`` has."""
    return _completes_when(all, futures)


def _completes_when(quantifier: Callable[[Any], bool], futures: Sequence[Future]) -> Future:
    out = Future()

    def check(_=None) -> None:
        if quantifier(f.done() for f in futures) and not out.done():
            out.set_result(None)

    for f in futures:
        f.add_done_callback(check)
    check()
    return out


def run(node_cls: type[GraphNode], argv: Sequence[str] | None = None) -> int:
    """Entry point of every node executable: --help, init, spin until the shutdown transition."""
    argv = list(sys.argv if argv is None else argv)
    user_args = argv[1:argv.index("--ros-args")] if "--ros-args" in argv else argv[1:]
    if "-h" in user_args or "--help" in user_args:
        print(help_text(node_cls.NAME, node_cls.SUMMARY, (*SHARED, *node_cls.TABLE)))
        print("\nA lifecycle node: it starts unconfigured; a lifecycle manager (wavedriver launch, or\n"
              "'ros2 lifecycle set <node> configure' then 'activate') drives it.")
        return 0
    dds_env.apply_defaults(os.environ)
    init_process(argv)
    try:
        node = node_cls()
    except InputError as exc:
        print(f"{node_cls.NAME}: error: {exc}", file=sys.stderr)
        rclpy.try_shutdown()
        return 2
    executor = EventsExecutor()
    executor.add_node(node)
    try:
        spin_until(executor, node.done, node)
    except ExternalShutdownException:
        pass
    finally:
        shutdown([node])
    return 0


def shutdown(nodes: Sequence[GraphNode], status: int = 0) -> None:
    """Wait for the readers of what ``nodes`` published, close them (e.g. the recorder's bag, which so holds
    what the others in this process sent), then destroy them in reverse start order (destroy_nodes).  The
    wait is ACK_TIMEOUT_S for all of them, well inside the launcher's grace before it kills the process."""
    deadline = time.monotonic() + ACK_TIMEOUT_S
    for node in nodes:
        node.flush(max(0.0, deadline - time.monotonic()))
    for node in reversed(list(nodes)):
        node.close()
    destroy_nodes(list(nodes)[::-1], status)


def destroy_nodes(nodes: Sequence[Node | None], status: int, context=None) -> None:
    """Destroy ``nodes`` (None entries: never created) and shut rclpy (``context``) down, the last DDS work of
    a process: if DDS deadlocks there, the process exits with ``status`` after TEARDOWN_TIMEOUT_S (exit_deadline)."""
    with exit_deadline(TEARDOWN_TIMEOUT_S, status):
        for node in nodes:
            if node is not None:
                node.destroy_node()
        rclpy.try_shutdown(context=context)
