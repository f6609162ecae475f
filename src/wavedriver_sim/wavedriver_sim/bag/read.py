"""rosbag2 (MCAP) input for WaveDriver bags, with no ROS runtime: one reader, one salvage path.

- :class:`BagReader` opens a bag directory (or a bare ``.mcap``) with the ``mcap`` library: its topics
  as the MCAP channels describe them (type, schema, offered QoS, type hash, count), the bag's
  ``custom_data`` and the messages in log-time order.  ``analyze``, ``play``, the sweep and the tests
  all read through it.
- A bag readable only in part is read as far as it goes and the loss is listed in the reader's
  ``notes``: no metadata.yaml (the .mcap is read directly, without the bag's custom metadata), an .mcap
  without footer because its writer was killed (every complete record is recovered with the mcap
  library's stream reader; the chunk being written is lost), a chunk that fails to decode (the
  messages before it are kept).  Problems that leave nothing to read (missing, not MCAP) raise
  :class:`BagError`, an :class:`InputError` whose message names the file and the problem.
- :func:`read_bag` reads the modal streams of a bag into numpy arrays ordered by frame index, plus the
  scenario JSON (bag custom metadata, else the scenario topic); damaged messages are skipped and
  counted, missing frames leave the longest consecutive run; and the loops' telemetry
  (``LoopTelemetry``: each window's controller, rate, gains and leaks, :class:`Telemetry`).

Units: coefficients in m rms (as on the wire), stamps in s of simulated time.
"""
from __future__ import annotations

import heapq
import json
import struct
from collections import Counter
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from wavedriver_sim.errors import InputError
from wavedriver_sim.graph.messages import MSG_PACKAGE, typestore

SCENARIO_TYPE = f"{MSG_PACKAGE}/msg/Scenario"  # the run's parameters (topic "scenario" of the manifest)
SCENARIO_KEY = "wavedriver_scenario"  # key of the scenario JSON in the bag's custom_data
MANIFEST_KEY = "wavedriver_manifest"  # key of the run's graph manifest (YAML text) in the bag's custom_data
CODE_VERSION_KEY = "wavedriver_code_version"  # the recorder's wavedriver_sim.code_version (bags from now on)
REORDER_WINDOW = 20_000  # messages held to restore log-time order when a bag has no index
MCAP_MAGIC = b"\x89MCAP0\r\n"

# msgtype -> (vector field, noiseless vector field or None)
VECTOR_FIELDS: dict[str, tuple[str, str | None]] = {
    f"{MSG_PACKAGE}/msg/ModalCoefficients": ("coefficients", None),
    f"{MSG_PACKAGE}/msg/WfsMeasurement": ("coefficients", "noiseless_coefficients"),
    f"{MSG_PACKAGE}/msg/ActuatorCommand": ("command", None),
    f"{MSG_PACKAGE}/msg/LgsState": ("tip_tilt_focus", None),
}
TELEMETRY_TYPE = f"{MSG_PACKAGE}/msg/LoopTelemetry"


class BagError(InputError):
    """A bag that is missing, truncated or corrupt; the message names the file and the problem."""


def _describe(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__


@dataclass(frozen=True)
class BagTopic:
    """A topic of a bag as its MCAP channel describes it.

    schema: the schema text (``ros2msg``: the .msg text with its dependencies appended);
    offered_qos: the recorded ``offered_qos_profiles`` (dicts as rosbag2 writes them; [] if none);
    count: messages on the topic.
    """

    name: str
    msgtype: str
    schema_encoding: str
    schema: str
    offered_qos: list
    type_hash: str
    count: int


def _mcap_file(path: Path, notes: list[str]) -> tuple[Path, dict[str, str]]:
    """The .mcap file of a bag directory (or the file itself) and the bag's custom_data ({} if none)."""
    if not path.exists():
        raise BagError(f"bag {path} does not exist")
    if path.is_file():
        if path.suffix != ".mcap":
            raise BagError(f"{path} is neither a rosbag2 bag directory nor an .mcap file")
        return path, {}
    mcaps = sorted(path.glob("*.mcap"))
    if (path / "metadata.yaml").exists():
        if not mcaps:
            raise BagError(f"bag {path} has a metadata.yaml but no .mcap file")
        return mcaps[0], _custom_data(path / "metadata.yaml")
    if not mcaps:
        raise BagError(f"{path} is not a rosbag2 bag: no metadata.yaml and no .mcap file in it")
    if len(mcaps) > 1:
        notes.append(f"metadata.yaml missing and {len(mcaps)} .mcap files found; read only {mcaps[0].name}")
    notes.append(f"metadata.yaml missing (bag not closed by its writer?); read {mcaps[0].name} directly, "
                 "without the bag's custom metadata")
    return mcaps[0], {}


def _custom_data(metadata: Path) -> dict[str, str]:
    """custom_data of a bag's metadata.yaml; BagError naming the file if it is not rosbag2 metadata."""
    try:
        info = yaml.safe_load(metadata.read_text())
        bag = info["rosbag2_bagfile_information"]
        custom = bag.get("custom_data") or {}
    except (OSError, yaml.YAMLError, KeyError, TypeError, AttributeError) as exc:
        raise BagError(f"cannot open bag {metadata.parent}: {metadata.name} is not rosbag2 metadata "
                       f"({_describe(exc)})") from None
    return {str(k): str(v) for k, v in custom.items()} if isinstance(custom, dict) else {}


def _qos_profiles(text: str | None, topic: str, notes: list[str]) -> list:
    if not text:
        return []
    try:
        profiles = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        notes.append(f"{topic}: offered_qos_profiles unreadable ({_describe(exc)}); default QoS used")
        return []
    return [p for p in profiles if isinstance(p, dict)] if isinstance(profiles, list) else []


class _WholeReads:
    """A binary file whose reads return all the bytes asked for or raise EOFError (a cut record)."""

    def __init__(self, f):
        self._f, self.pos = f, 0

    def read(self, n: int = -1) -> bytes:
        data = self._f.read(n)
        if n is not None and n >= 0 and len(data) < n:
            raise EOFError(f"file ends {n - len(data)} bytes into a record")
        self.pos += len(data)
        return data


def complete_records(path: Path) -> Iterator[tuple[int, Any]]:
    """(byte offset past the record, record) of every complete record of an MCAP file, chunks opened, in file
    order (the mcap library's StreamReader); ends at the first record cut by the end of the file (a writer
    killed while writing it) or that fails to decode."""
    from mcap.exceptions import McapError
    from mcap.stream_reader import StreamReader

    with path.open("rb") as f:
        source = _WholeReads(f)
        try:
            # StreamReader reads with read(n) only; _WholeReads turns a short read into EOFError
            records = StreamReader(source, record_size_limit=path.stat().st_size).records  # type: ignore[arg-type]
            for record in records:
                yield source.pos, record
        except (EOFError, McapError, struct.error):
            return


class BagReader:
    """A rosbag2 MCAP bag read with the mcap library.

    ``topics``: name -> :class:`BagTopic`; ``start_ns``/``end_ns``: log-time span of the messages;
    ``custom_data``: the bag's metadata custom_data; ``notes``: what could not be read (shared with the
    caller's list).  :meth:`messages` yields (topic, msgtype, log time ns, CDR bytes) in log-time order.
    A file without footer (writer killed) is read as far as its complete records go, the loss noted.
    """

    def __init__(self, path: str | Path, notes: list[str] | None = None):
        from mcap.exceptions import McapError
        from mcap.reader import make_reader

        self.path = Path(path)
        self.notes = [] if notes is None else notes
        self.file, self.custom_data = _mcap_file(self.path, self.notes)
        self.salvaged = False
        try:
            with self.file.open("rb") as f:
                summary = make_reader(f).get_summary()
        except (McapError, struct.error, EOFError, OSError, ValueError) as exc:
            with self.file.open("rb") as f:
                if f.read(8) != MCAP_MAGIC:
                    raise BagError(f"cannot open bag {self.path}: {self.file.name} is not an MCAP file "
                                   f"({_describe(exc)})") from None
            summary = None
        if summary is None:
            schemas, channels, counts = self._salvage()
        else:
            schemas, channels = summary.schemas, summary.channels
            stats = summary.statistics
            counts = dict(stats.channel_message_counts) if stats else {}
            self.start_ns = stats.message_start_time if stats else 0
            self.end_ns = stats.message_end_time if stats else 0
        self._topic_of = {cid: channel.topic for cid, channel in channels.items()}
        self.topics: dict[str, BagTopic] = {}
        for cid, channel in channels.items():
            schema = schemas.get(channel.schema_id)
            self.topics[channel.topic] = BagTopic(
                name=channel.topic, msgtype=schema.name if schema else "",
                schema_encoding=schema.encoding if schema else "",
                schema=schema.data.decode(errors="replace") if schema else "",
                offered_qos=_qos_profiles(channel.metadata.get("offered_qos_profiles"), channel.topic, self.notes),
                type_hash=channel.metadata.get("topic_type_hash", ""), count=int(counts.get(cid, 0)))

    def _salvage(self) -> tuple[dict, dict, dict]:
        """Schemas, channels and message counts of a file without footer, from its complete records."""
        schemas: dict = {}
        channels: dict = {}
        counts: Counter = Counter()
        end = 0
        self.start_ns, self.end_ns = 2**63 - 1, 0
        for end, record in complete_records(self.file):
            kind = type(record).__name__
            if kind == "Schema":
                schemas[record.id] = record
            elif kind == "Channel":
                channels[record.id] = record
            elif kind == "Message" and record.channel_id in channels:
                counts[record.channel_id] += 1
                self.start_ns = min(self.start_ns, record.log_time)
                self.end_ns = max(self.end_ns, record.log_time)
        total = sum(counts.values())
        if not total:
            raise BagError(f"cannot open bag {self.path}: {self.file.name} is truncated (its writer did not "
                           "close it) and holds no complete message")
        self.salvaged = True
        self.notes.append(f"{self.file.name} is truncated (its writer did not close it): recovered {total} "
                          f"messages from the complete records up to byte {end} of "
                          f"{self.file.stat().st_size}; the rest is lost")
        return schemas, channels, counts

    def messages(self, topics: Iterable[str] | None = None, start_ns: int | None = None,
                 end_ns: int | None = None) -> Iterator[tuple[str, str, int, bytes]]:
        """(topic, msgtype, log time ns, CDR bytes) of ``topics`` (all if None), in log-time order, those logged
        in [``start_ns``, ``end_ns``] if given.  A chunk that fails to decode ends the iteration, noted in
        ``notes``."""
        wanted = set(self.topics) if topics is None else set(topics) & set(self.topics)
        if not wanted:
            return
        types = {name: t.msgtype for name, t in self.topics.items()}
        count = 0
        lo = -1 if start_ns is None else start_ns
        hi = 2**63 if end_ns is None else end_ns
        try:
            for topic, t_ns, data in (self._salvaged_messages(wanted) if self.salvaged
                                      else self._indexed(wanted, start_ns, end_ns)):
                if t_ns < lo:
                    continue
                if t_ns > hi:
                    break
                count += 1
                yield topic, types[topic], t_ns, data
        except Exception as exc:  # noqa: BLE001 - the mcap library raises several types for a damaged chunk
            self.notes.append(f"bag {self.path} is corrupt after {count} messages: {_describe(exc)}; "
                              "the rest is not read")

    def _indexed(self, wanted: set[str], start_ns: int | None = None,
                 end_ns: int | None = None) -> Iterator[tuple[str, int, bytes]]:
        from mcap.reader import make_reader

        with self.file.open("rb") as f:  # the chunk index skips the chunks outside [start_ns, end_ns]
            for _, channel, msg in make_reader(f).iter_messages(
                    topics=sorted(wanted), log_time_order=True, starting_at=start_ns, ending_at=end_ns):
                yield channel.topic, msg.log_time, msg.data

    def _salvaged_messages(self, wanted: set[str]) -> Iterator[tuple[str, int, bytes]]:
        """File order, restored to log-time order within REORDER_WINDOW messages."""
        heap: list = []
        for i, (_, record) in enumerate(complete_records(self.file)):
            if type(record).__name__ != "Message":
                continue
            topic = self._topic_of.get(record.channel_id)
            if topic in wanted:
                heapq.heappush(heap, (record.log_time, i, topic, record.data))
                if len(heap) > REORDER_WINDOW:
                    t0, _, name, data = heapq.heappop(heap)
                    yield name, t0, data
        while heap:
            t0, _, name, data = heapq.heappop(heap)
            yield name, t0, data


def iter_raw(path: str | Path, topics: Iterable[str] | None = None,
             notes: list[str] | None = None) -> Iterator[tuple[str, str, int, bytes]]:
    """(topic, msgtype, log time ns, CDR bytes) of ``topics`` (all if None) in log-time order.

    An error part-way through the file ends the iteration; the reason goes into ``notes``
    (or raises BagError when ``notes`` is None).
    """
    own: list[str] = []
    reader = BagReader(path, own if notes is None else notes)
    yield from reader.messages(topics)
    if notes is None and any("corrupt" in n for n in own):
        raise BagError(next(n for n in own if "corrupt" in n))


@dataclass(frozen=True)
class ModalStream:
    """One topic's vectors ordered by frame index.

    frame: (n,) int frame indices; stamp: (n,) s simulated time (header stamp);
    values: (n, n_modes) m; noiseless: (n, n_modes) m or None (WFS topics only, when published);
    basis, first_mode: as in the messages (of the first message).
    """

    topic: str
    msgtype: str
    frame: np.ndarray
    stamp: np.ndarray
    values: np.ndarray
    noiseless: np.ndarray | None
    basis: str
    first_mode: int

    @property
    def n_frames(self) -> int:
        return int(self.frame.size)

    @property
    def n_modes(self) -> int:
        return int(self.values.shape[1])


@dataclass(frozen=True)
class Telemetry:
    """One loop's telemetry windows in stamp order (``LoopTelemetry``): stamp (n,) s, frame (n,) the last loop
    frame of each window, and per window its controller type, rate (Hz) and per-mode gains and leaks (the
    vectors as published: every sub-loop's concatenated, empty where not applicable)."""

    topic: str
    loop_id: str
    stamp: np.ndarray
    frame: np.ndarray
    controller: tuple[str, ...]
    rate_hz: np.ndarray
    gain: tuple[np.ndarray, ...]
    leak: tuple[np.ndarray, ...]

    @property
    def n_windows(self) -> int:
        return int(self.stamp.size)


@dataclass
class Bag:
    """What :func:`read_bag` found: streams by topic, scenario dict (or None), message counts and
    types of every topic in the bag's index (read or not), and notes on anything unreadable;
    telemetry by topic (the ``LoopTelemetry`` topics read)."""

    path: Path
    streams: dict[str, ModalStream]
    scenario: dict | None
    topic_counts: dict[str, int]
    topic_types: dict[str, str]
    notes: list[str] = field(default_factory=list)
    custom_data: dict[str, str] = field(default_factory=dict)
    telemetry: dict[str, Telemetry] = field(default_factory=dict)



def _header_stamp(msg) -> float:
    stamp = msg.header.stamp
    return stamp.sec + 1e-9 * stamp.nanosec


def first_of_each_frame(frames: np.ndarray, topic: str, notes: list[str]) -> np.ndarray:
    """Mask of sorted ``frames`` keeping the first message of each frame index; a note names the duplicates."""
    keep = np.ones(frames.size, dtype=bool)
    keep[1:] = np.diff(frames) != 0
    if not keep.all():
        notes.append(f"{topic}: {int((~keep).sum())} duplicate frame indices (kept the first)")
    return keep


def _stream(topic: str, msgtype: str, rows: list[tuple[int, float, np.ndarray, np.ndarray | None, str, int]],
            notes: list[str]) -> ModalStream | None:
    """Assemble rows (frame, stamp, values, noiseless, basis, first_mode) into a ModalStream."""
    lengths = Counter(r[2].size for r in rows)
    n_modes, _ = lengths.most_common(1)[0]
    if len(lengths) > 1:
        notes.append(f"{topic}: {sum(lengths.values()) - lengths[n_modes]} messages with a vector length "
                     f"other than {n_modes} dropped")
        rows = [r for r in rows if r[2].size == n_modes]
    rows.sort(key=lambda r: r[0])
    frames = np.array([r[0] for r in rows], dtype=np.int64)
    keep = first_of_each_frame(frames, topic, notes)
    rows = [r for r, k in zip(rows, keep) if k]
    frames = frames[keep]
    gaps = int(frames[-1] - frames[0] + 1 - frames.size)
    if gaps:  # a PSD needs uniform sampling: keep the longest run of consecutive frames
        breaks = np.flatnonzero(np.diff(frames) != 1) + 1
        starts, ends = np.r_[0, breaks], np.r_[breaks, frames.size]
        i = int(np.argmax(ends - starts))
        notes.append(f"{topic}: {gaps} frames missing between frame {frames[0]} and {frames[-1]}; using the "
                     f"longest run of consecutive frames, {frames[starts[i]]}..{frames[ends[i] - 1]}")
        rows, frames = rows[starts[i]:ends[i]], frames[starts[i]:ends[i]]
    has_noiseless = all(r[3] is not None and r[3].size == n_modes for r in rows)
    if not has_noiseless and any(r[3] is not None and r[3].size for r in rows):
        notes.append(f"{topic}: noiseless coefficients present on only some frames; ignored")
    return ModalStream(
        topic=topic, msgtype=msgtype, frame=frames,
        stamp=np.array([r[1] for r in rows]),
        values=np.array([r[2] for r in rows], dtype=float).reshape(len(rows), n_modes),
        noiseless=(np.array([r[3] for r in rows], dtype=float).reshape(len(rows), n_modes)
                   if has_noiseless else None),
        basis=rows[0][4], first_mode=rows[0][5])


def _row(msg, msgtype: str) -> tuple:
    field_, noiseless_field = VECTOR_FIELDS[msgtype]
    values = np.asarray(getattr(msg, field_), dtype=float)
    noiseless = None if noiseless_field is None else np.asarray(getattr(msg, noiseless_field), dtype=float)
    return (int(msg.frame), _header_stamp(msg), values, noiseless, str(getattr(msg, "basis", "")),
            int(getattr(msg, "first_mode", 0)))


def _telemetry(topic: str, msgs: list) -> Telemetry:
    msgs = sorted(msgs, key=_header_stamp)
    return Telemetry(topic=topic, loop_id=str(msgs[0].loop_id) if msgs else "",
                     stamp=np.array([_header_stamp(m) for m in msgs]), frame=np.array([int(m.frame) for m in msgs]),
                     controller=tuple(str(m.controller_type) for m in msgs),
                     rate_hz=np.array([float(m.rate_hz) for m in msgs]),
                     gain=tuple(np.array(m.gain, dtype=float) for m in msgs),
                     leak=tuple(np.array(m.leak, dtype=float) for m in msgs))


def scenario_of(custom_data: dict[str, str], scenario_text: str | None, notes: list[str]) -> dict | None:
    """The run's scenario: the bag's custom metadata, else the text of its scenario topic's message
    (``scenario_text``, None if none was read); None (noted) when neither is there or valid JSON."""
    sources = ((f"custom_data[{SCENARIO_KEY}]", custom_data.get(SCENARIO_KEY)), ("the scenario topic", scenario_text))
    for source, text in sources:
        if text is None:
            continue
        try:
            return json.loads(text)
        except json.JSONDecodeError as exc:
            notes.append(f"scenario in {source} is not valid JSON ({exc})")
    notes.append(f"no scenario found (neither bag custom metadata nor a {SCENARIO_TYPE} topic)")
    return None


def read_bag(path: str | Path, topics: Iterable[str] | None = None) -> Bag:
    """Read a WaveDriver bag: modal streams (types in VECTOR_FIELDS) and loop telemetry (TELEMETRY_TYPE) of
    ``topics`` (all if None), the scenario, and per-topic message counts.  Raises BagError if nothing can be
    read."""
    path = Path(path)
    notes: list[str] = []
    store = typestore()
    rows: dict[str, list] = {}
    telemetry: dict[str, list] = {}
    scenario_text = None
    bad: Counter = Counter()
    read = 0
    reader = BagReader(path, notes)
    counts = {name: t.count for name, t in reader.topics.items()}
    types = {name: t.msgtype for name, t in reader.topics.items()}
    scenario_topics = {t for t, ty in types.items() if ty == SCENARIO_TYPE}
    wanted = None if topics is None else set(topics) | scenario_topics
    for topic, msgtype, _, data in reader.messages(wanted):
        read += 1
        try:
            if topic in scenario_topics:
                scenario_text = store.deserialize_cdr(data, msgtype).parameters_json
            elif msgtype in VECTOR_FIELDS:
                rows.setdefault(topic, []).append(_row(store.deserialize_cdr(data, msgtype), msgtype))
            elif msgtype == TELEMETRY_TYPE:
                telemetry.setdefault(topic, []).append(store.deserialize_cdr(data, msgtype))
        except Exception:  # a damaged message: skip it, count it
            bad[topic] += 1
    for topic, n in sorted(bad.items()):
        notes.append(f"{topic}: {n} messages could not be deserialised and were skipped")
    if not read:
        raise BagError(f"bag {path} holds no readable messages" + (f" ({'; '.join(notes)})" if notes else ""))

    custom = reader.custom_data
    scenario = scenario_of(custom, scenario_text, notes)
    streams = {}
    for topic, r in rows.items():
        s = _stream(topic, types[topic], r, notes)
        if s is not None:
            streams[topic] = s
    return Bag(path=path, streams=streams, scenario=scenario, topic_counts=counts, topic_types=types, notes=notes,
               custom_data=custom, telemetry={t: _telemetry(t, m) for t, m in telemetry.items() if m})


