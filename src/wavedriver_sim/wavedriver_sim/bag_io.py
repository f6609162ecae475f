"""rosbag2 (MCAP) input for WaveDriver bags, with no ROS runtime (``rosbags``; ``mcap`` for salvage).

- :func:`typestore` is the ROS 2 Jazzy typestore with the ``wavedriver_msgs`` interfaces
  registered from their ``.msg`` files (the installed ``share/wavedriver_msgs/msg`` when
  ``ament_index_python`` finds it, else ``src/wavedriver_msgs/msg`` of this repository).
- :func:`read_bag` reads the modal streams of a bag into numpy arrays ordered by frame index,
  plus the scenario JSON (bag custom metadata, else the ``/wavedriver/scenario`` topic).
  Problems with the bag (missing, corrupt) raise :class:`BagError`, an :class:`InputError`
  whose message names the file and the problem.  A bag readable only in part is read as far as
  it goes and the loss is listed in ``Bag.notes``: no metadata.yaml (the .mcap is read
  directly), an .mcap without footer because its writer was killed (:class:`StreamedMcap`
  recovers every complete record with the mcap stream reader; the chunk being written is lost),
  damaged messages (skipped), missing frames (the longest consecutive run is kept).

Units: coefficients in m rms (as on the wire), stamps in s of simulated time.
"""
from __future__ import annotations

import json
import struct
from collections import Counter
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np

from wavedriver_sim.errors import InputError

MSG_PACKAGE = "wavedriver_msgs"
SCENARIO_TYPE = "wavedriver_msgs/msg/Scenario"  # the run's parameters (topic "scenario" of the manifest)
SCENARIO_KEY = "wavedriver_scenario"  # key of the scenario JSON in the bag's custom_data
ROSBAG2_VERSION = 8  # metadata version of bags written with rosbags (Jazzy-layout bags: bag_writer, 9)

# msgtype -> (vector field, noiseless vector field or None)
VECTOR_FIELDS: dict[str, tuple[str, str | None]] = {
    f"{MSG_PACKAGE}/msg/ModalCoefficients": ("coefficients", None),
    f"{MSG_PACKAGE}/msg/WfsMeasurement": ("coefficients", "noiseless_coefficients"),
    f"{MSG_PACKAGE}/msg/ActuatorCommand": ("command", None),
    f"{MSG_PACKAGE}/msg/LgsState": ("tip_tilt_focus", None),
}


class BagError(InputError):
    """A bag that is missing, truncated or corrupt; the message names the file and the problem."""


def msg_directory() -> Path:
    """Directory holding the ``wavedriver_msgs`` ``.msg`` files (installed share, else source)."""
    try:
        from ament_index_python.packages import (
            PackageNotFoundError,
            get_package_share_directory,
        )
    except ImportError:
        pass
    else:
        try:
            installed = Path(get_package_share_directory(MSG_PACKAGE)) / "msg"
        except (PackageNotFoundError, ValueError):
            installed = None
        if installed is not None and any(installed.glob("*.msg")):
            return installed
    source = Path(__file__).resolve().parents[2] / MSG_PACKAGE / "msg"
    if not any(source.glob("*.msg")):
        raise BagError(f"cannot find the {MSG_PACKAGE} .msg files (not installed, and not in {source})")
    return source


@lru_cache(maxsize=1)
def typestore():
    """ROS 2 Jazzy typestore with the ``wavedriver_msgs`` message types registered."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    types = {}
    for path in sorted(msg_directory().glob("*.msg")):
        types.update(get_types_from_msg(path.read_text(), f"{MSG_PACKAGE}/msg/{path.stem}"))
    store.register(types)
    return store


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


@dataclass
class Bag:
    """What :func:`read_bag` found: streams by topic, scenario dict (or None), message counts and
    types of every topic in the bag's index (read or not), and notes on anything unreadable."""

    path: Path
    streams: dict[str, ModalStream]
    scenario: dict | None
    topic_counts: dict[str, int]
    topic_types: dict[str, str]
    notes: list[str] = field(default_factory=list)


def _storage_target(path: Path, notes: list[str]) -> Path:
    """The path to hand to rosbags' Reader: the bag directory, or its .mcap file if metadata.yaml is missing."""
    if not path.exists():
        raise BagError(f"bag {path} does not exist")
    if path.is_file():
        if path.suffix != ".mcap":
            raise BagError(f"{path} is neither a rosbag2 bag directory nor an .mcap file")
        return path
    if (path / "metadata.yaml").exists():
        return path
    mcaps = sorted(path.glob("*.mcap"))
    if not mcaps:
        raise BagError(f"{path} is not a rosbag2 bag: no metadata.yaml and no .mcap file in it")
    if len(mcaps) > 1:
        notes.append(f"metadata.yaml missing and {len(mcaps)} .mcap files found; read only {mcaps[0].name}")
    notes.append(f"metadata.yaml missing (bag not closed by its writer?); read {mcaps[0].name} directly, "
                 "without the bag's custom metadata")
    return mcaps[0]


def _custom_data(path: Path) -> dict:
    """custom_data of a bag directory's metadata.yaml ({} if absent)."""
    from ruamel.yaml import YAML

    try:
        info = YAML(typ="safe").load((path / "metadata.yaml").read_text()) or {}
        return (info.get("rosbag2_bagfile_information") or {}).get("custom_data") or {}
    except Exception:  # the Reader already rejected a metadata.yaml it could not parse
        return {}


def _describe(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__


def open_reader(path: str | Path, notes: list[str]):
    """An opened rosbags Reader on the bag (or its bare .mcap, noted); BagError if it cannot open."""
    from rosbags.rosbag2 import Reader

    target = _storage_target(Path(path), notes)
    try:
        reader = Reader(target)
        reader.open()
    except Exception as exc:  # rosbags raises several types for a corrupt file
        mcaps = [target] if target.suffix == ".mcap" else sorted(target.glob("*.mcap"))
        if "end magic" in str(exc) and len(mcaps) == 1:  # no footer: the writer never closed the file
            salvaged = StreamedMcap(mcaps[0])
            total = sum(c.msgcount for c in salvaged.connections)
            if total:
                notes.append(f"{mcaps[0].name} is truncated (its writer did not close it): recovered {total} "
                             f"messages from the complete records up to byte {salvaged.end} of "
                             f"{mcaps[0].stat().st_size}; the rest is lost")
                return salvaged
            raise BagError(f"cannot open bag {target}: the .mcap file is truncated (its writer did not close "
                           "it) and holds no complete message") from None
        raise BagError(f"cannot open bag {target}: {_describe(exc)}") from None
    return reader


class _Conn:
    """The parts of a rosbags Connection that the readers here use."""

    def __init__(self, cid: int, topic: str, msgtype: str):
        self.id, self.topic, self.msgtype, self.msgcount = cid, topic, msgtype, 0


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


class StreamedMcap:
    """The complete records of an MCAP file that has no footer or index (writer killed), read in
    file order with the mcap library's StreamReader; a record cut by the end of the file (a chunk
    being written) and everything after it is left out.  ``end``: byte offset past the last
    complete record; ``schemas``/``channels``: mcap records by id; ``start_ns``/``end_ns``: span
    of the messages' log times.  Offers the subset of the rosbags Reader interface used here."""

    def __init__(self, path: Path):
        self.path = path
        self.end = 0
        self.schemas: dict = {}
        self.channels: dict = {}
        self.start_ns, self.end_ns = 2**63 - 1, 0
        conns: dict[int, _Conn] = {}
        for record in self._records():
            kind = type(record).__name__
            if kind == "Schema":
                self.schemas[record.id] = record
            elif kind == "Channel":
                self.channels[record.id] = record
                schema = self.schemas.get(record.schema_id)
                conns[record.id] = _Conn(record.id, record.topic, schema.name if schema else "")
            elif kind == "Message" and record.channel_id in conns:
                conns[record.channel_id].msgcount += 1
                self.start_ns = min(self.start_ns, record.log_time)
                self.end_ns = max(self.end_ns, record.log_time)
        self.connections = list(conns.values())

    def _records(self):
        """Every complete record, chunks opened; sets self.end."""
        from mcap.exceptions import McapError
        from mcap.stream_reader import StreamReader

        with self.path.open("rb") as f:
            source = _WholeReads(f)
            reader = StreamReader(source, record_size_limit=self.path.stat().st_size)
            try:
                for record in reader.records:
                    self.end = source.pos
                    yield record
            except (EOFError, McapError, struct.error):
                return  # the first incomplete record: the writer was killed while writing it

    def messages(self, connections=()):
        wanted = {c.id: c for c in (connections or self.connections)}
        for record in self._records():
            if type(record).__name__ == "Message" and record.channel_id in wanted:
                yield wanted[record.channel_id], record.log_time, record.data

    def close(self) -> None:
        pass


# ---- playback: a bag as its MCAP channels describe it, messages in log-time order ----------

REORDER_WINDOW = 20_000  # messages held to restore log-time order when a bag has no index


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


def _qos_profiles(text: str | None, topic: str, notes: list[str]) -> list:
    if not text:
        return []
    from ruamel.yaml import YAML

    try:
        profiles = YAML(typ="safe").load(text)
    except Exception as exc:  # noqa: BLE001 - any YAML failure: play with default QoS, say so
        notes.append(f"{topic}: offered_qos_profiles unreadable ({_describe(exc)}); default QoS used")
        return []
    return [p for p in profiles if isinstance(p, dict)] if isinstance(profiles, list) else []


class McapBag:
    """A rosbag2 MCAP bag read with the mcap library (for playback and live views).

    ``topics``: name -> :class:`BagTopic`; ``start_ns``/``end_ns``: log-time span.
    :meth:`messages` yields (topic, log time ns, CDR bytes) in log-time order.  A file without
    footer (writer killed) is read as far as its complete records go, the loss noted in ``notes``.
    BagError, naming the file, for a missing or unreadable bag.
    """

    def __init__(self, path: str | Path, notes: list[str]):
        from mcap.exceptions import McapError
        from mcap.reader import make_reader

        self.notes = notes
        target = _storage_target(Path(path), notes)
        files = [target] if target.suffix == ".mcap" else sorted(target.glob("*.mcap"))
        if not files:
            raise BagError(f"bag {path} has a metadata.yaml but no .mcap file")
        self.file = files[0]
        self._streamed: StreamedMcap | None = None
        try:
            with self.file.open("rb") as f:
                summary = make_reader(f).get_summary()
        except (McapError, struct.error, EOFError, OSError) as exc:
            with self.file.open("rb") as f:
                if f.read(8) != b"\x89MCAP0\r\n":
                    raise BagError(f"cannot open bag {path}: {self.file.name} is not an MCAP file "
                                   f"({_describe(exc)})") from None
            summary = None
        if summary is None:
            self._streamed = streamed = StreamedMcap(self.file)
            total = sum(c.msgcount for c in streamed.connections)
            if not total:
                raise BagError(f"cannot open bag {path}: {self.file.name} is truncated (its writer did not "
                               "close it) and holds no complete message")
            notes.append(f"{self.file.name} is truncated (its writer did not close it): recovered {total} "
                         f"messages from the complete records up to byte {streamed.end} of "
                         f"{self.file.stat().st_size}; the rest is lost")
            schemas, channels = streamed.schemas, streamed.channels
            counts = {c.id: c.msgcount for c in streamed.connections}
            self.start_ns, self.end_ns = streamed.start_ns, streamed.end_ns
        else:
            schemas, channels = summary.schemas, summary.channels
            stats = summary.statistics
            counts = dict(stats.channel_message_counts) if stats else {}
            self.start_ns = stats.message_start_time if stats else 0
            self.end_ns = stats.message_end_time if stats else 0
        self.topics: dict[str, BagTopic] = {}
        for cid, channel in channels.items():
            schema = schemas.get(channel.schema_id)
            self.topics[channel.topic] = BagTopic(
                name=channel.topic, msgtype=schema.name if schema else "",
                schema_encoding=schema.encoding if schema else "",
                schema=schema.data.decode(errors="replace") if schema else "",
                offered_qos=_qos_profiles(channel.metadata.get("offered_qos_profiles"), channel.topic, notes),
                type_hash=channel.metadata.get("topic_type_hash", ""), count=int(counts.get(cid, 0)))

    def messages(self, topics: Iterable[str] | None = None) -> Iterator[tuple[str, int, bytes]]:
        """(topic, log time ns, CDR bytes) of ``topics`` (all if None), in log-time order."""
        wanted = set(self.topics) if topics is None else set(topics)
        if self._streamed is None:
            from mcap.reader import make_reader

            with self.file.open("rb") as f:
                for _, channel, msg in make_reader(f).iter_messages(topics=sorted(wanted), log_time_order=True):
                    yield channel.topic, msg.log_time, msg.data
            return
        import heapq

        heap: list = []
        names = {c.id: c.topic for c in self._streamed.connections if c.topic in wanted}
        for i, (conn, t, data) in enumerate(self._streamed.messages()):
            if conn.id in names:
                heapq.heappush(heap, (t, i, names[conn.id], data))
                if len(heap) > REORDER_WINDOW:
                    t0, _, topic, d = heapq.heappop(heap)
                    yield topic, t0, d
        while heap:
            t0, _, topic, d = heapq.heappop(heap)
            yield topic, t0, d


def _messages(reader, topics: Iterable[str] | None, notes: list[str] | None):
    wanted = None if topics is None else set(topics)
    conns = [c for c in reader.connections if wanted is None or c.topic in wanted]
    if not conns:
        return
    count = 0
    try:
        for conn, timestamp, data in reader.messages(connections=conns):
            count += 1
            yield conn.topic, conn.msgtype, timestamp, data
    except Exception as exc:
        msg = f"bag {reader.path} is corrupt after {count} messages: {_describe(exc)}; the rest is not read"
        if notes is None:
            raise BagError(msg) from None
        notes.append(msg)


def iter_raw(path: str | Path, topics: Iterable[str] | None = None,
             notes: list[str] | None = None) -> Iterator[tuple[str, str, int, bytes]]:
    """Yield (topic, msgtype, bag timestamp ns, CDR bytes) for ``topics`` (all if None).

    An error part-way through the file ends the iteration; the reason goes into ``notes``
    (or raises BagError when ``notes`` is None).
    """
    reader = open_reader(path, [] if notes is None else notes)
    try:
        yield from _messages(reader, topics, notes)
    finally:
        reader.close()


def _header_stamp(msg) -> float:
    stamp = msg.header.stamp
    return stamp.sec + 1e-9 * stamp.nanosec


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
    keep = np.ones(frames.size, dtype=bool)
    keep[1:] = np.diff(frames) != 0
    if not keep.all():
        notes.append(f"{topic}: {int((~keep).sum())} duplicate frame indices (kept the first)")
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


def read_bag(path: str | Path, topics: Iterable[str] | None = None) -> Bag:
    """Read a WaveDriver bag: modal streams (types in VECTOR_FIELDS) of ``topics`` (all if None),
    the scenario, and per-topic message counts.  Raises BagError if nothing can be read."""
    path = Path(path)
    notes: list[str] = []
    store = typestore()
    rows: dict[str, list] = {}
    scenario_text = None
    bad: Counter = Counter()
    read = 0
    reader = open_reader(path, notes)
    try:
        counts = {c.topic: c.msgcount for c in reader.connections}
        types = {c.topic: c.msgtype for c in reader.connections}
        scenario_topics = {t for t, ty in types.items() if ty == SCENARIO_TYPE}
        wanted = None if topics is None else set(topics) | scenario_topics
        for topic, msgtype, _, data in _messages(reader, wanted, notes):
            read += 1
            try:
                if topic in scenario_topics:
                    scenario_text = store.deserialize_cdr(data, msgtype).parameters_json
                elif msgtype in VECTOR_FIELDS:
                    rows.setdefault(topic, []).append(_row(store.deserialize_cdr(data, msgtype), msgtype))
            except Exception:  # a damaged message: skip it, count it
                bad[topic] += 1
    finally:
        reader.close()
    for topic, n in sorted(bad.items()):
        notes.append(f"{topic}: {n} messages could not be deserialised and were skipped")
    if not read:
        raise BagError(f"bag {path} holds no readable messages" + (f" ({'; '.join(notes)})" if notes else ""))

    scenario = None
    custom = _custom_data(path) if (path / "metadata.yaml").is_file() else {}
    sources = ((f"custom_data[{SCENARIO_KEY}]", custom.get(SCENARIO_KEY)), ("the scenario topic", scenario_text))
    for source, text in sources:
        if text is None:
            continue
        try:
            scenario = json.loads(text)
            break
        except json.JSONDecodeError as exc:
            notes.append(f"scenario in {source} is not valid JSON ({exc})")
    if scenario is None:
        notes.append(f"no scenario found (neither bag custom metadata nor a {SCENARIO_TYPE} topic)")

    streams = {}
    for topic, r in rows.items():
        s = _stream(topic, types[topic], r, notes)
        if s is not None:
            streams[topic] = s
    return Bag(path=path, streams=streams, scenario=scenario, topic_counts=counts, topic_types=types, notes=notes)


# ---- helpers for writers (recorder node, tests) -------------------------------------------

_STAMP = struct.Struct("<iI")
_STAMP_BE = struct.Struct(">iI")


def cdr_leading_stamp_ns(data: bytes | memoryview) -> int:
    """Time (ns) of the builtin_interfaces/Time that opens a CDR message (the header stamp of
    every wavedriver_msgs type, the clock of rosgraph_msgs/Clock), read without deserialising."""
    sec, nsec = (_STAMP if data[1] == 1 else _STAMP_BE).unpack_from(data, 4)
    return sec * 1_000_000_000 + nsec


def starts_with_stamp(msgtype: str) -> bool:
    """True if ``msgtype``'s first field is a std_msgs/Header or builtin_interfaces/Time."""
    store = typestore()
    fields = store.fielddefs[msgtype][1]
    if not fields:
        return False
    kind, ref = fields[0][1]
    return getattr(kind, "name", "") == "NAME" and ref in ("std_msgs/msg/Header", "builtin_interfaces/msg/Time")
