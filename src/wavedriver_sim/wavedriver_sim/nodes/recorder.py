"""Recorder node: writes the graph's topics to a rosbag2 bag (MCAP storage) through ``rosbags``.

Subscriptions are raw: the CDR bytes from DDS go into the bag unchanged (no re-encoding).
Bag timestamps: for every message type that opens with a header (all wavedriver_msgs) or a
builtin_interfaces/Time (rosgraph_msgs/Clock), the message's own stamp, read from the CDR bytes
-- i.e. simulated time, so the bag timeline is the simulation's.  Other types (std_msgs/String
on the control topics) get the node's ROS time (simulated with use_sim_time, wall otherwise).
The analysis orders data by frame index, not by bag timestamp.

The scenario JSON (first message on /wavedriver/scenario) also goes into the bag's custom
metadata under ``wavedriver_scenario``.  Once every data subscription has a publisher the node
publishes "recorder" on /wavedriver/ready.  On /wavedriver/done (JSON {"expected": {topic:
count}}) it records until each listed topic has its count (or ``done_timeout_s`` of wall time,
then warns naming the short topics), closes the bag and exits 0.  SIGINT/SIGTERM close the bag
cleanly too: they stop the process like Ctrl-C (KeyboardInterrupt, so a composed process stops
as well), but a signal that lands during a write takes effect only once the write is whole.
"""
from __future__ import annotations

import importlib
import json
import signal
import time
from pathlib import Path

from rclpy.node import Node
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.qos import QoSProfile
from rclpy.serialization import deserialize_message
from std_msgs.msg import String

from wavedriver_sim import bag_io
from wavedriver_sim.errors import require
from wavedriver_sim.nodes.ros_common import (CLOCK_QOS, DATA_QOS, DONE_TOPIC, LATCHED_QOS, READY_TOPIC, SCENARIO_TOPIC,
                                             Finishing, ReadyAnnouncer, declare, run, steady_clock)
from wavedriver_sim.params import Param

NAME = "recorder"
SUMMARY = "record the graph's topics (raw CDR) into a rosbag2 MCAP bag"
_W = "wavedriver_msgs/msg/"
# /clock is not among them: every bag timestamp is already simulated time (``ros2 bag play
# --clock`` regenerates it); add "/clock:rosgraph_msgs/msg/Clock" to ``topics`` to record it.
M1_TOPICS = (
    f"{SCENARIO_TOPIC}:std_msgs/msg/String",
    f"{READY_TOPIC}:std_msgs/msg/String",
    f"{DONE_TOPIC}:std_msgs/msg/String",
    f"/telescope/disturbance:{_W}ModalCoefficients",
    f"/telescope/residual:{_W}ModalCoefficients",
    f"/telescope/m1_error:{_W}ModalCoefficients",
    f"/m1/command:{_W}ActuatorCommand",
    f"/m1/telemetry:{_W}LoopTelemetry",
    f"/m1/measurement:{_W}WfsMeasurement",
)
WAVEDRIVER_TOPICS = (
    f"/telescope/ngs_residual:{_W}ModalCoefficients",
    f"/lgs/state:{_W}LgsState",
    f"/lgs_wfs/measurement:{_W}WfsMeasurement",
    f"/pl_wfs/measurement:{_W}WfsMeasurement",
    f"/hbdm/command:{_W}ActuatorCommand",
    f"/hbdm/telemetry:{_W}LoopTelemetry",
)
CONTROL_TOPICS = {READY_TOPIC, DONE_TOPIC}  # recorded, but readiness does not wait for them
AUTO = "auto"

TABLE = (
    Param("bag_path", "", "directory of the rosbag2 bag to create (must not exist yet)"),
    Param("topics", [AUTO], "topics to record as 'name:type' (e.g. '/telescope/residual:wavedriver_msgs/msg/"
          f"ModalCoefficients'); ['{AUTO}'] = the graph's topics for this scenario (hbdm_rate_hz 0: M1 loop only)"),
    Param("done_timeout_s", 5.0, "after /wavedriver/done, wall time to wait for the expected messages, s",
          0.0, 3600.0),
)


def default_topics(hbdm: bool) -> list[str]:
    """The graph's topics as 'name:type' (with or without the WaveDriver/HBDM loop)."""
    return list(M1_TOPICS) + (list(WAVEDRIVER_TOPICS) if hbdm else [])


def parse_topics(entries: list[str]) -> list[tuple[str, str]]:
    """'name:type' strings -> [(name, type)]; InputError naming a bad or unknown entry."""
    store = bag_io.typestore()
    out: list[tuple[str, str]] = []
    for entry in entries:
        name, sep, msgtype = str(entry).partition(":")
        require(bool(sep and name.startswith("/") and msgtype.count("/") == 2),
                f"recorder.topics entry {entry!r} must be '/topic:pkg/msg/Type'")
        require(msgtype in store.fielddefs, f"recorder.topics entry {entry!r}: unknown message type {msgtype}")
        require(name not in {n for n, _ in out}, f"recorder.topics lists {name} twice")
        out.append((name, msgtype))
    return out


def _message_class(msgtype: str):
    pkg, _, name = msgtype.split("/")
    return getattr(importlib.import_module(f"{pkg}.msg"), name)


def _qos_for(topic: str) -> QoSProfile:
    if topic == "/clock":
        return CLOCK_QOS
    if topic in CONTROL_TOPICS or topic == SCENARIO_TOPIC:
        return LATCHED_QOS
    return DATA_QOS


def _bag_qos(qos: QoSProfile):
    """rosbags Qos record of an rclpy profile (stored as the connection's offered QoS)."""
    from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime

    zero = QosTime(0, 0)
    return Qos(history=QosHistory[qos.history.name], depth=qos.depth,
               reliability=QosReliability[qos.reliability.name], durability=QosDurability[qos.durability.name],
               deadline=zero, lifespan=zero, liveliness=QosLiveliness.AUTOMATIC, liveliness_lease_duration=zero,
               avoid_ros_namespace_conventions=False)


class RecorderNode(Finishing, Node):
    def __init__(self, **kwargs):
        super().__init__(NAME, **kwargs)
        p = declare(self, TABLE)
        require(bool(p["bag_path"]), "recorder.bag_path is required (directory of the bag to create)")
        self.bag_path = Path(p["bag_path"]).expanduser().resolve()
        require(not self.bag_path.exists(),
                f"recorder.bag_path {self.bag_path} exists already; refusing to overwrite it")
        entries = list(p["topics"])
        topics = parse_topics(default_topics(p["hbdm_rate_hz"] > 0) if entries in ([], [AUTO]) else entries)
        if SCENARIO_TOPIC not in {name for name, _ in topics}:  # the scenario is always recorded
            topics.append((SCENARIO_TOPIC, "std_msgs/msg/String"))
        self.done_timeout_s = p["done_timeout_s"]
        self.interrupted: str | None = None
        self._writing = False
        self.expected: dict[str, int] | None = None
        self.done_deadline = 0.0
        self.counts = {name: 0 for name, _ in topics}

        from rosbags.rosbag2 import StoragePlugin, Writer

        self.writer = Writer(self.bag_path, version=bag_io.ROSBAG2_VERSION, storage_plugin=StoragePlugin.MCAP)
        self.writer.set_custom_data("wavedriver_bag_timestamps",
                                    "header stamp (simulated time) where the type has one, else recorder ROS time")
        self.writer.open()
        store = bag_io.typestore()
        data_subs = []
        for name, msgtype in topics:
            qos = _qos_for(name)
            conn = self.writer.add_connection(name, msgtype, typestore=store, offered_qos_profiles=[_bag_qos(qos)])
            sub = self.create_subscription(
                _message_class(msgtype), name, self._recorder_for(name, conn, bag_io.starts_with_stamp(msgtype)),
                qos, raw=True,
                event_callbacks=SubscriptionEventCallbacks(incompatible_qos=self._incompatible_for(name)))
            if name not in CONTROL_TOPICS:
                data_subs.append(sub)
        self.data_subs = data_subs
        self.create_subscription(String, DONE_TOPIC, self._on_done, LATCHED_QOS)
        self.ready = ReadyAnnouncer(self, data_subs)
        self.started_wait = time.monotonic()
        self.create_timer(0.05, self._tick, clock=steady_clock())
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self._on_signal)
        self.get_logger().info(f"recording {len(topics)} topics to {self.bag_path}")

    # --- recording ------------------------------------------------------------------------
    def _recorder_for(self, topic: str, conn, stamped: bool):
        counts = self.counts

        def record(data: bytes) -> None:
            writer = self.writer
            if writer is None:  # closed: late callbacks of the shutdown are dropped
                return
            ts = bag_io.cdr_leading_stamp_ns(data) if stamped else self.get_clock().now().nanoseconds
            self._writing = True
            try:
                writer.write(conn, ts, data)
                counts[topic] += 1
                if topic == SCENARIO_TOPIC and counts[topic] == 1:
                    self._store_scenario(data)
            finally:
                self._writing = False
            if self.interrupted:  # a signal came during the write: interrupt now that it is whole
                raise KeyboardInterrupt

        return record

    def _store_scenario(self, data: bytes) -> None:
        text = deserialize_message(data, String).data
        try:
            json.loads(text)
        except json.JSONDecodeError as exc:
            self.get_logger().warning(f"{SCENARIO_TOPIC} is not JSON ({exc}); recorded on the topic only")
            return
        self.writer.set_custom_data(bag_io.SCENARIO_KEY, text)

    def _incompatible_for(self, topic: str):
        def report(status) -> None:
            self.get_logger().error(f"{topic}: a publisher's QoS is incompatible with the recorder's "
                                    f"(policy id {status.last_policy_kind}); its messages are not recorded")
        return report

    # --- readiness and stopping ------------------------------------------------------------
    def _on_done(self, msg: String) -> None:
        try:
            expected = json.loads(msg.data).get("expected", {})
            self.expected = {str(k): int(v) for k, v in expected.items()}
        except (json.JSONDecodeError, AttributeError, TypeError, ValueError) as exc:
            self.get_logger().warning(f"{DONE_TOPIC}: cannot read expected counts ({exc}); closing the bag now")
            self.expected = {}
        unknown = sorted(set(self.expected) - set(self.counts))
        if unknown:
            self.get_logger().warning(f"{DONE_TOPIC} expects topics that are not recorded: {', '.join(unknown)}")
        self.done_deadline = time.monotonic() + self.done_timeout_s

    def _short(self) -> dict[str, tuple[int, int]]:
        assert self.expected is not None
        return {t: (self.counts[t], n) for t, n in self.expected.items() if t in self.counts and self.counts[t] < n}

    def _tick(self) -> None:
        if self.finished:
            return
        if self.expected is None:
            self._report_waiting()
            return
        short = self._short()
        if not short:
            self.finish(0)
        elif time.monotonic() > self.done_deadline:
            self.get_logger().warning(
                f"run done but after {self.done_timeout_s:g} s still short: "
                + ", ".join(f"{t} {got}/{n}" for t, (got, n) in sorted(short.items())))
            self.finish(0)

    def _report_waiting(self) -> None:
        if self.started_wait is None or time.monotonic() - self.started_wait < 5.0:
            return
        missing = [s.topic_name for s in self.data_subs if s.get_publisher_count() == 0]
        if missing:
            self.get_logger().info(f"not ready yet: no publisher on {', '.join(missing)}")
            self.started_wait = time.monotonic()
        else:
            self.started_wait = None  # ready (announced by ReadyAnnouncer); stop reporting

    def _on_signal(self, signum, _frame) -> None:
        """SIGINT/SIGTERM: stop like Ctrl-C (KeyboardInterrupt), but never in the middle of a write."""
        self.interrupted = signal.Signals(signum).name
        if not self._writing:
            raise KeyboardInterrupt

    def close(self) -> None:
        """Close the bag (idempotent); called by ros_common.run on every way out."""
        writer, self.writer = self.writer, None
        if writer is None:
            return
        if self.interrupted:
            self.get_logger().info(f"{self.interrupted}: closing the bag")
        writer.close()
        total = sum(self.counts.values())
        self.get_logger().info(f"bag closed: {self.bag_path} ({total} messages: "
                               + ", ".join(f"{t} {n}" for t, n in self.counts.items() if n) + ")")


def main(argv=None) -> int:
    import sys
    sys.exit(run(RecorderNode, NAME, SUMMARY, TABLE, argv))


if __name__ == "__main__":
    main()
