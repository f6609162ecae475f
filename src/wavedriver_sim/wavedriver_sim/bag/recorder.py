"""Recorder node: writes the graph's topics to a rosbag2 bag (Jazzy layout, MCAP storage).

Configure opens the bag and subscribes (raw: the CDR bytes from DDS go into the bag unchanged)
to the manifest topics it records, with each topic's QoS and KEEP_ALL history.  The subscriptions
are polled (:class:`~wavedriver_sim.graph.rclpy_ext.PolledSubscription`): from its activation on, every
``DRAIN_PERIOD_S`` of steady time the recorder takes what they hold and writes it in simulated-time
order, so no message wakes it.  The writing (MCAP records, chunk compression, file writes) runs in a child
process by default (``bag_writer: process``, :mod:`wavedriver_sim.bag.write_process`), on the other core; the
node starts that process when it is created and waits for it only when it activates (a bag the child cannot
create fails the activation), so its start overlaps the graph's start-up.
Every message is logged at its own simulated time: the header stamp (every graph type opens with one;
rosgraph_msgs/Clock with its time), else the node's simulated ROS time, so the bag has one simulated
timeline.  The scenario also goes into the bag's custom metadata (``wavedriver_scenario``).  Once the telescope reports
COMPLETE on ``run_status`` and every recorded topic holds the count the manifest gives for the run
(or ``done_timeout_s`` of steady time later, with an error naming the short topics), the bag is
closed and the recorder reports COMPLETE (FAILED, naming them, if messages are missing: the
launcher then exits 1).  SIGINT/SIGTERM close the bag cleanly too, after writing what the
subscriptions hold: the process stops between callbacks (ros_common.StopRequest), never inside a write.

Diagnostics: its own status (the bag, its compression, messages and bytes written; ERROR once the run ended
short of messages) and one status per recorded topic, ``recorder: <topic>``: messages and bytes written, the
count the manifest expects for the whole run and by the telescope's newest frame (``none`` for a topic with no
fixed count, ``per: none``: run_status, diagnostics), and how many it is behind that.
"""
from __future__ import annotations

import sys
import time
from dataclasses import dataclass
from operator import itemgetter
from pathlib import Path

from rclpy.event_handler import SubscriptionEventCallbacks

from wavedriver_sim.bag import write_process
from wavedriver_sim.bag.read import CODE_VERSION_KEY, MANIFEST_KEY, SCENARIO_KEY
from wavedriver_sim.bag.write import COMPRESSIONS, DEFAULT_PRESET, PRESETS, BagWriteError, BagWriter
from wavedriver_sim.bag.write_process import BagWriterProcess
from wavedriver_sim.code_version import code_version
from wavedriver_sim.errors import require
from wavedriver_sim.graph import diagnostics, messages
from wavedriver_sim.graph.manifest import RECORD_AUTO, expected_count
from wavedriver_sim.graph.node import (
    FAILURE,
    STOP,
    GraphNode,
    run,
    steady_clock,
)
from wavedriver_sim.graph.params import Param
from wavedriver_sim.graph.rclpy_ext import PolledSubscription
from wavedriver_sim.graph.scenario import n_frames

RunStatus = messages.MessageType("wavedriver_msgs/msg/RunStatus")
DRAIN_PERIOD_S = 0.02  # steady time between two takes of everything the subscriptions hold
TABLE = (
    Param("bag_path", "", "directory of the rosbag2 bag to create (must not exist yet)"),
    Param("topics", [RECORD_AUTO], "manifest topics to record (relative names, e.g. 'telescope/residual'); "
          f"'{RECORD_AUTO}' stands for the manifest's recorded-by-default topics of this run"),
    Param("compression", DEFAULT_PRESET, "MCAP chunk compression preset, named as rosbag2's MCAP storage presets: "
          + "; ".join(f"{p.name}: {p.summary}" for p in PRESETS.values()), choices=COMPRESSIONS),
    Param("bag_writer", "process", "where the MCAP encoding, chunk compression and file writes run: process (a "
          "child process, on another core) or inline (the recorder's thread)", choices=("process", "inline")),
    Param("done_timeout_s", 5.0, "after the telescope's COMPLETE, steady time to wait for the expected messages, s",
          0.0, 3600.0),
)


class RecorderNode(GraphNode):
    NAME = "recorder"
    SUMMARY = "record the graph's topics (raw CDR) into a rosbag2 MCAP bag"
    TABLE = TABLE

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        require(bool(self.p["bag_path"]), "recorder.bag_path is required (directory of the bag to create)")
        self.bag_path = Path(self.p["bag_path"]).expanduser().resolve()
        require(not self.bag_path.exists(),
                f"recorder.bag_path {self.bag_path} exists already; refusing to overwrite it")
        self.topics = self.manifest.recording(self.rates, list(self.p["topics"]))
        self.writer: BagWriter | BagWriterProcess | None = None
        self.drain_timer = None
        self.completed = False
        # the writer's child process (not a worker thread: the thread's GIL hand-offs cost more than it saved,
        # docs/decisions.md), started now: it gets ready while the other nodes start, and configure gives it the bag
        self.writer_child = write_process.spawn() if self.p["bag_writer"] == "process" else None

    def configure(self) -> None:
        frames = n_frames(self.p)
        self.expected = {}
        if self.p["bag_writer"] == "process":  # the child started with the node (None after a cleanup)
            child, self.writer_child = self.writer_child, None
            self.writer = BagWriterProcess(self.bag_path, compression=self.p["compression"], child=child)
        else:
            self.writer = BagWriter(self.bag_path, compression=self.p["compression"])
        self.writer.set_custom_data("wavedriver_bag_timestamps", "log time = publish time = simulated time")
        self.writer.set_custom_data("wavedriver_namespace", self.get_namespace())
        self.writer.set_custom_data("wavedriver_bag_compression", self.p["compression"])
        self.writer.set_custom_data(MANIFEST_KEY, self.manifest.text)  # the analysis reads its topic table here
        self.writer.set_custom_data(CODE_VERSION_KEY, code_version())  # the code that ran (the run's report)
        self.writer.open()
        self.counts: dict[str, int] = {}
        self.bytes: dict[str, int] = {}
        self.sources: list[_Source] = []
        for topic in self.topics:
            qos, name = self.qos(topic), self.resolve_topic_name(topic.name)
            conn = self.writer.add_connection(name, topic.msgtype, offered_qos_profiles=[qos])
            # with diagnostics_period_s 0 no node reports: the diagnostics topic then has no publisher to wait for
            silent = topic.role == "diagnostics" and not self.p["diagnostics_period_s"]
            sub = self.polled_subscription(
                topic.name, SubscriptionEventCallbacks(incompatible_qos=self._incompatible_for(name)),
                minimum=0 if silent else 1, messages=True)
            self.sources.append(_Source(sub, name, conn, topic.name, messages.starts_with_stamp(topic.msgtype)))
            self.counts[name] = self.bytes[name] = 0
            count = expected_count(topic, frames, self.rates, self.p)
            if count is not None:
                self.expected[name] = count
        self.status_topic = self.manifest.status_topic().name  # the end of the run is read from it
        closed_loop = self.manifest.role_topic("closed_loop")  # its frames are the recorder's progress
        self.progress_topic = closed_loop.name if closed_loop is not None else None
        scenario = self.manifest.role_topic("scenario")
        self.scenario_topic = scenario.name if scenario is not None else None
        if self.status_topic not in {t.name for t in self.topics}:
            self.subscribe(self.status_topic, self._on_status)
        self.pub_status = self.publisher(self.status_topic)
        self.telescope_done_at: float | None = None
        self.final_state: int | None = None  # RunStatus COMPLETE / FAILED once the bag is closed
        self.get_logger().info(f"recording {len(self.topics)} topics to {self.bag_path}")

    def on_activate(self, state):
        if isinstance(self.writer, BagWriterProcess):  # the child has created the bag and registered its topics
            try:
                self.writer.sync()
            except BagWriteError as exc:
                self.get_logger().error(f"activate failed: {exc}")
                return FAILURE
        return super().on_activate(state)

    def activate(self) -> None:
        if self.drain_timer is None:  # the takes start here: nothing is published before the recorder is active
            self.drain_timer = self.create_timer(DRAIN_PERIOD_S, self._tick, clock=steady_clock())

    # --- recording ------------------------------------------------------------------------
    def _drain(self) -> None:
        """Write every message the subscriptions hold, in simulated-time order (each topic's own order kept)."""
        writer = self.writer
        if writer is None:
            return
        batch: list[tuple[int, int, bytes]] = []
        for i, source in enumerate(self.sources):
            samples = source.sub.take_all()
            if not samples:
                continue
            # in a composed process, what was sent as a message: encoded here, a take's in one loop (the same code
            # over and over: about half the time an encoding takes between the frames' other work)
            samples = [s if isinstance(s, bytes) else messages.encode(s) for s in samples]
            if source.stamped:
                batch += [(messages.cdr_leading_stamp_ns(data), i, data) for data in samples]
            else:
                now = self.get_clock().now().nanoseconds
                batch += [(now, i, data) for data in samples]
        batch.sort(key=itemgetter(0))  # stable: equal stamps stay in topic, then arrival, order
        for ts, i, data in batch:
            source = self.sources[i]
            writer.write(source.conn, ts, data)
            self.bytes[source.name] += len(data)
            count = self.counts[source.name] = self.counts[source.name] + 1
            if source.topic == self.scenario_topic and count == 1:
                self._store_scenario(data)
            elif source.topic == self.status_topic:
                self._on_status(messages.decode(data, RunStatus.__msgtype__))
        writer.flush()
        # progress: the newest frame of the closed-loop topic written (the LGS states run ahead of the telescope)
        newest = max((ts for ts, i, _ in batch if self.sources[i].topic == self.progress_topic), default=None)
        if newest is not None:
            self.progress.handled(round(newest * self.rates.base_rate_hz / 1e9) - 1, newest)

    def _store_scenario(self, data: bytes) -> None:
        msg = messages.decode(data, "wavedriver_msgs/msg/Scenario")
        self.writer.set_custom_data(SCENARIO_KEY, msg.parameters_json)

    def _incompatible_for(self, topic: str):
        def report(status) -> None:
            self.get_logger().error(f"{topic}: a publisher's QoS is incompatible with the recorder's "
                                    f"(policy id {status.last_policy_kind}); its messages are not recorded")
        return report

    # --- the end of the run ----------------------------------------------------------------
    def _on_status(self, msg) -> None:
        if msg.node.rsplit("/", 1)[-1] != self.get_name() and msg.state == RunStatus.COMPLETE \
                and self.telescope_done_at is None:
            self.telescope_done_at = time.monotonic()

    def _short(self) -> dict[str, tuple[int, int]]:
        return {t: (self.counts[t], n) for t, n in self.expected.items() if self.counts[t] < n}

    def _tick(self) -> None:
        self._drain()
        if self.completed or self.telescope_done_at is None:
            return
        short = self._short()
        if short and time.monotonic() < self.telescope_done_at + self.p["done_timeout_s"]:
            return
        state, message = RunStatus.COMPLETE, "every expected message recorded"
        if short:  # the bag is closed and readable, but the run failed: messages were lost
            state = RunStatus.FAILED
            message = (f"run done but after {self.p['done_timeout_s']:g} s still short: "
                       + ", ".join(f"{t} {got}/{n}" for t, (got, n) in sorted(short.items())))
            self.get_logger().error(message)
        self.close()
        self.completed = True
        self.final_state = state
        status = RunStatus(header=messages.header(self.get_clock().now().nanoseconds),
                           node=self.get_fully_qualified_name(), state=state, frame=0, n_frames=0, duration=0.0,
                           message=message)
        self.send(self.pub_status, status)

    def close(self) -> None:
        """Write what the subscriptions hold and close the bag (idempotent); end an unused writer process."""
        if self.writer_child is not None:  # never configured
            self.writer_child, child = None, self.writer_child
            write_process.discard(child)
        if self.writer is None:
            return
        if STOP.signal_name:
            self.get_logger().info(f"{STOP.signal_name}: closing the bag")
        self._drain()
        writer, self.writer = self.writer, None
        writer.close()
        total = sum(self.counts.values())
        self.get_logger().info(f"bag closed: {self.bag_path} ({total} messages: "
                               + ", ".join(f"{t} {n}" for t, n in self.counts.items() if n) + ")")

    # --- diagnostics -------------------------------------------------------------------------
    def diagnose(self):
        state = {None: "recording" if self.writer is not None else "closed", RunStatus.COMPLETE: "complete",
                 RunStatus.FAILED: "failed: messages missing"}[self.final_state]
        level = diagnostics.ERROR if self.final_state == RunStatus.FAILED else diagnostics.OK
        return level, "", [("bag", str(self.bag_path)), ("compression", self.p["compression"]),
                           ("bag_state", state), ("messages", sum(self.counts.values())),
                           ("bytes", sum(self.bytes.values())), ("topics", len(self.sources))]

    def extra_statuses(self) -> list[diagnostics.Status]:
        """One status per recorded topic: written against the manifest's expected counts."""
        clock_frames = round(self.get_clock().now().nanoseconds * self.rates.base_rate_hz / 1e9)
        by_name = {s.name: s for s in self.sources}
        out = []
        for name, written in self.counts.items():
            topic = self.manifest.topic(by_name[name].topic)
            in_run = self.expected.get(name)
            values: list[tuple[str, object]] = [("messages", written), ("bytes", self.bytes[name])]
            level = diagnostics.OK
            if in_run is None:
                values += [("expected", "none"), ("expected_now", "none"), ("behind", "none")]
                message = f"{written} messages (no fixed count)"
            else:
                now = min(in_run, expected_count(topic, clock_frames, self.rates, self.p) or 0)
                values += [("expected", in_run), ("expected_now", now), ("behind", max(0, now - written))]
                message = f"{written} of {in_run} messages"
                if self.final_state is not None and written < in_run:
                    level, message = diagnostics.ERROR, f"{message}: short at the end of the run"
            out.append(diagnostics.Status(f"{self.get_name()}: {name}", self.get_namespace(), level, message,
                                          values))
        return out


@dataclass(frozen=True)
class _Source:
    """One recorded topic: its subscription, resolved name, bag connection, manifest name, stamp in the CDR."""

    sub: PolledSubscription
    name: str
    conn: object
    topic: str
    stamped: bool


def main(argv=None) -> int:
    sys.exit(run(RecorderNode, argv))


if __name__ == "__main__":
    main()
