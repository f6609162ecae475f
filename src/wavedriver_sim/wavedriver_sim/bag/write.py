"""rosbag2 bag writer in ROS 2 Jazzy's layout (MCAP storage), with no ROS runtime.

A bag is a directory holding ``<name>_0.mcap`` and ``metadata.yaml`` (version 9,
``ros_distro: jazzy``), as ``ros2 bag record -s mcap`` writes it:

- MCAP header profile ``ros2``; chunks zstd-compressed by default (storage-level compression,
  so ``compression_format``/``compression_mode`` stay empty, as with rosbag2's MCAP storage
  presets); every completed chunk goes straight to the file, so a killed writer leaves all of
  them readable.  The chunk compression and size come from a preset (:data:`PRESETS`), named as
  rosbag2's MCAP storage presets are (``ros2 bag record -s mcap --storage-preset-profile``).
- One schema per type: the ``.msg`` file as installed (comments and units kept), encoding
  ``ros2msg``, each dependency appended after a line of 80 ``=`` and ``MSG: pkg/Type``, in the
  order rosbag2's local message-definition source appends them.
- One channel per topic, encoding ``cdr``, metadata ``offered_qos_profiles`` (the YAML rosbag2
  writes) and ``topic_type_hash`` (RIHS01).
- A ``rosbag2`` metadata record (the serialized metadata) at open and at close.
- The .mcap is an unbuffered file (:class:`_UnbufferedFile`): the mcap writer hands it a whole chunk per
  call and each reaches the OS at once, so a killed recorder leaves every completed chunk readable
  (``bag/read.py`` salvages them).

Timestamps: log time = publish time = the ns the caller passes (simulated time for WaveDriver);
``starting_time`` and ``duration`` span the messages' log times.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Self

import yaml

from wavedriver_sim.atomic_file import write_text_atomic
from wavedriver_sim.bag import mcap_ext
from wavedriver_sim.errors import InputError
from wavedriver_sim.graph.messages import MessageTypeError, message_definition, type_hash

ROSBAG2_VERSION = 9
ROS_DISTRO = "jazzy"
STORAGE_ID = "mcap"
SCHEMA_ENCODING = "ros2msg"
MESSAGE_ENCODING = "cdr"
DEFAULT_CHUNK_SIZE = 1024 * 1024  # bytes of uncompressed records per chunk


@dataclass(frozen=True)
class Preset:
    """How a bag's chunks are written: compression (``zstd`` or ``none``), zstd level (None: zstandard's default,
    3), uncompressed chunk size (bytes)."""

    name: str
    compression: str
    level: int | None
    chunk_size: int
    summary: str


# rosbag2 Jazzy's MCAP storage plugin (rosbag2_storage_mcap, mcap C++ 1.3.0): zstd_fast = Zstd at
# CompressionLevel::Fastest (zstd level -5), the mcap default chunk size (768 KiB), no chunk CRCs; zstd_small =
# Zstd at Slowest (level 19), 4 MiB chunks, chunk CRCs.  The mcap Python writer writes the chunk CRCs with the
# summary CRC (one switch), so every preset here keeps them.
PRESETS: dict[str, Preset] = {p.name: p for p in (
    Preset("zstd", "zstd", None, DEFAULT_CHUNK_SIZE,
           "the default: lossless zstd at level 3 (zstandard's default, what the mcap library writes), 1 MiB "
           "chunks; between rosbag2's two zstd presets"),
    Preset("zstd_fast", "zstd", -5, 768 * 1024,
           "rosbag2's zstd_fast: zstd level -5 (mcap's Fastest), 768 KiB chunks: the least CPU, larger bags"),
    Preset("zstd_small", "zstd", 19, 4 * 1024 * 1024,
           "rosbag2's zstd_small: zstd level 19 (mcap's Slowest), 4 MiB chunks: the smallest bags, the most CPU "
           "(and a killed recorder loses up to 4 MiB of records)"),
    Preset("none", "none", None, DEFAULT_CHUNK_SIZE, "no compression, 1 MiB chunks"),
)}
COMPRESSIONS = tuple(PRESETS)
DEFAULT_PRESET = "zstd"
INFINITE_NS = 2**63 - 1  # RMW_DURATION_INFINITE


class BagWriteError(InputError):
    """The bag cannot be created or a type cannot be resolved; the message names what."""


# ---- QoS ---------------------------------------------------------------------------------

@dataclass(frozen=True)
class Qos:
    """One offered QoS profile, as rosbag2 stores it (policies as rmw's lower-case names, times in ns)."""

    history: str = "keep_last"        # keep_last, keep_all, system_default, unknown
    depth: int = 10
    reliability: str = "reliable"     # reliable, best_effort, system_default, best_available, unknown
    durability: str = "volatile"      # volatile, transient_local, system_default, best_available, unknown
    deadline_ns: int = 0              # 0: unspecified (rmw default); INFINITE_NS: infinite
    lifespan_ns: int = 0
    liveliness: str = "automatic"     # automatic, manual_by_topic, system_default, best_available, unknown
    liveliness_lease_duration_ns: int = 0
    avoid_ros_namespace_conventions: bool = False

    @classmethod
    def of(cls, profile: Any) -> Qos:
        """A Qos from an rclpy ``QoSProfile``, a rosbags ``Qos`` or a Qos (read by attribute, no rclpy import)."""
        if isinstance(profile, Qos):
            return profile

        def policy(value) -> str:
            return str(getattr(value, "name", value)).lower()

        def ns(value) -> int:
            if hasattr(value, "nanoseconds"):  # rclpy Duration
                return int(value.nanoseconds)
            if hasattr(value, "sec"):  # rosbags QosTime
                return int(value.sec) * 1_000_000_000 + int(value.nsec)
            return int(value)

        return cls(history=policy(profile.history), depth=int(profile.depth),
                   reliability=policy(profile.reliability), durability=policy(profile.durability),
                   deadline_ns=ns(profile.deadline), lifespan_ns=ns(profile.lifespan),
                   liveliness=policy(profile.liveliness),
                   liveliness_lease_duration_ns=ns(profile.liveliness_lease_duration),
                   avoid_ros_namespace_conventions=bool(profile.avoid_ros_namespace_conventions))

    def as_dict(self) -> dict[str, Any]:
        """The profile as rosbag2 (metadata version 9) writes it."""
        def time(t_ns: int) -> dict[str, int]:
            sec, nsec = divmod(t_ns, 1_000_000_000)
            return {"sec": sec, "nsec": nsec}

        return {"history": self.history, "depth": self.depth, "reliability": self.reliability,
                "durability": self.durability, "deadline": time(self.deadline_ns),
                "lifespan": time(self.lifespan_ns), "liveliness": self.liveliness,
                "liveliness_lease_duration": time(self.liveliness_lease_duration_ns),
                "avoid_ros_namespace_conventions": self.avoid_ros_namespace_conventions}


def to_yaml(value: Any) -> str:
    """Block-style YAML of nested dicts, lists and scalars (PyYAML), as rosbag2's metadata is laid out."""
    return yaml.safe_dump(value, default_flow_style=False, sort_keys=False, allow_unicode=True).rstrip("\n")


def qos_yaml(profiles: list[Qos]) -> str:
    """``offered_qos_profiles`` as the MCAP channel metadata string rosbag2 writes."""
    return to_yaml([p.as_dict() for p in profiles])


def check_new_bag(path: Path) -> None:
    """BagWriteError unless ``path`` is free for a new bag."""
    if path.exists():
        raise BagWriteError(f"bag {path} exists already; refusing to overwrite it")


def connection_type(path: Path, topic: str, msgtype: str, registered) -> tuple[str, str]:
    """(schema text, RIHS01 hash) of a new topic of ``msgtype`` in bag ``path`` whose topics so far are
    ``registered``; BagWriteError if the topic is registered already or the type unknown."""
    if topic in registered:
        raise BagWriteError(f"bag {path}: topic {topic} added twice")
    try:
        return message_definition(msgtype), type_hash(msgtype)
    except MessageTypeError as exc:
        raise BagWriteError(f"bag {path}: {exc}") from None


def check_options(compression: str, chunk_size: int | None) -> tuple[Preset, int]:
    """(the preset, the chunk size in B) of a writer's ``compression`` and ``chunk_size`` (None: the preset's);
    BagWriteError naming a bad one."""
    if compression not in COMPRESSIONS:
        raise BagWriteError(f"bag compression {compression!r} is not one of {', '.join(COMPRESSIONS)}")
    preset = PRESETS[compression]
    size = preset.chunk_size if chunk_size is None else chunk_size
    if size < 1024:
        raise BagWriteError(f"bag chunk_size {size} B is below 1024 B")
    return preset, size


def check_custom_data(key: Any, value: Any) -> None:
    """BagWriteError unless a ``custom_data`` entry is str: str (what rosbag2's metadata holds)."""
    if not isinstance(key, str) or not isinstance(value, str):
        raise BagWriteError(f"bag custom data must be str: str, got {type(key).__name__}: {type(value).__name__}")


# ---- the writer ---------------------------------------------------------------------------

@dataclass
class Connection:
    """A topic in the bag: its MCAP channel id, type, offered QoS and the messages written so far."""

    id: int
    topic: str
    msgtype: str
    offered_qos_profiles: list[Qos]
    type_hash: str
    serialization_format: str = MESSAGE_ENCODING
    msgcount: int = 0


class _UnbufferedFile:
    """A write-only file whose every write reaches the OS at once.

    Why it exists: the mcap writer writes a whole chunk per call, then the chunk's small message-index
    records; a Python buffered file would keep those (and a small last chunk) in the process until its
    buffer fills, and a killed recorder would lose them.  Written straight through, a killed process
    leaves every completed chunk in the file."""

    def __init__(self, path: Path):
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        self._pos = 0

    def write(self, data) -> int:
        view = memoryview(data)
        while view:
            n = os.write(self._fd, view)
            view = view[n:]
            self._pos += n
        return len(data)

    def tell(self) -> int:
        return self._pos

    def flush(self) -> None:
        pass

    def close(self) -> None:
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1


@dataclass
class _Span:
    start: int = INFINITE_NS
    end: int = 0
    count: int = 0

    def add(self, t_ns: int) -> None:
        self.start = min(self.start, t_ns)
        self.end = max(self.end, t_ns)
        self.count += 1

    @property
    def duration(self) -> int:
        return self.end - self.start if self.count else 0


@dataclass
class BagWriter:
    """Writes a rosbag2 bag directory (Jazzy layout, MCAP).  Use as a context manager or
    ``open()`` ... ``close()``.

    path: bag directory to create (must not exist); compression: a preset of :data:`PRESETS` ("zstd", the
    default; "zstd_fast", "zstd_small", "none"); chunk_size: bytes of uncompressed records per chunk (default:
    the preset's).
    """

    path: Path
    compression: str = DEFAULT_PRESET
    chunk_size: int | None = None
    custom_data: dict[str, str] = field(default_factory=dict)
    connections: list[Connection] = field(default_factory=list, init=False)

    def __post_init__(self) -> None:
        self.path = Path(self.path)
        self.preset, self.chunk_size = check_options(self.compression, self.chunk_size)
        self._writer: Any = None  # mcap.writer.Writer while open
        self._file: _UnbufferedFile | None = None
        self._span = _Span()
        self._schemas: dict[str, int] = {}
        self._by_topic: dict[str, Connection] = {}
        self._compressor = mcap_ext.compressor(self.preset.level)

    @property
    def mcap_name(self) -> str:
        return f"{self.path.name}_0.mcap"

    def open(self) -> None:
        """Create the bag directory and its .mcap file (BagWriteError naming the path if it exists)."""
        from mcap.writer import LIBRARY_IDENTIFIER, CompressionType, Writer

        check_new_bag(self.path)
        try:
            self.path.mkdir(parents=True)
            self._file = _UnbufferedFile(self.path / self.mcap_name)
        except OSError as exc:
            raise BagWriteError(f"cannot create bag {self.path}: {exc.strerror or exc}") from None
        kind = CompressionType.ZSTD if self.preset.compression == "zstd" else CompressionType.NONE
        mcap_ext.install()
        self._writer = Writer(self._file, chunk_size=self.chunk_size, compression=kind)  # type: ignore[arg-type]
        self._writer.start(profile="ros2", library=f"wavedriver_sim bag_writer; {LIBRARY_IDENTIFIER}")
        self._write_metadata_record()

    def __enter__(self) -> Self:
        self.open()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def add_connection(self, topic: str, msgtype: str, *, offered_qos_profiles=(),
                       serialization_format: str = MESSAGE_ENCODING) -> Connection:
        """Register ``topic`` of ``msgtype`` ('pkg/msg/Type'); offered_qos_profiles: rclpy QoSProfiles,
        rosbags Qos or :class:`Qos`.  BagWriteError if the topic is registered already or the type unknown."""
        if self._writer is None:
            raise BagWriteError(f"bag {self.path} is not open")
        schema, digest = connection_type(self.path, topic, msgtype, self._by_topic)
        if msgtype not in self._schemas:
            self._schemas[msgtype] = self._writer.register_schema(name=msgtype, encoding=SCHEMA_ENCODING,
                                                                  data=schema.encode())
        profiles = [Qos.of(p) for p in offered_qos_profiles]
        cid = self._writer.register_channel(
            topic=topic, message_encoding=serialization_format, schema_id=self._schemas[msgtype],
            metadata={"offered_qos_profiles": qos_yaml(profiles), "topic_type_hash": digest})
        conn = Connection(cid, topic, msgtype, profiles, digest, serialization_format)
        self.connections.append(conn)
        self._by_topic[topic] = conn
        return conn

    def write(self, conn: Connection, timestamp: int, data: bytes | memoryview) -> None:
        """Append one serialized message; timestamp: ns, used as log and publish time.
        BagWriteError once writing the file has failed (disk full, say)."""
        if self._writer is None:
            raise BagWriteError(f"bag {self.path} is not open")
        mcap_ext.use(self._compressor)  # a chunk this message completes is compressed at the preset's level
        try:
            self._writer.add_message(conn.id, timestamp, data, timestamp)
        except OSError as exc:
            self._fail(exc)
        finally:
            mcap_ext.use(None)
        conn.msgcount += 1
        self._span.add(timestamp)

    def set_custom_data(self, key: str, value: str) -> None:
        """A ``custom_data`` entry of the metadata (strings only)."""
        check_custom_data(key, value)
        self.custom_data[key] = value

    def flush(self) -> None:
        """Nothing to do: every write is already with the mcap writer (bag.write_process batches until here)."""

    def close(self) -> None:
        """Finish the .mcap (summary, footer) and write metadata.yaml; idempotent."""
        if self._writer is None or self._file is None:
            return
        writer, self._writer = self._writer, None
        mcap_ext.use(self._compressor)  # the last chunk
        try:
            self._write_metadata_record(writer)
            writer.finish()
        except OSError as exc:
            self._fail(exc)
        finally:
            mcap_ext.use(None)
            self._file.close()
        write_text_atomic(self.path / "metadata.yaml", to_yaml({"rosbag2_bagfile_information": self.metadata()}) + "\n")

    def _fail(self, exc: OSError) -> None:
        self._writer = None
        raise BagWriteError(f"writing bag {self.path} failed: {getattr(exc, 'strerror', None) or exc}; "
                            "messages after the failure are lost") from exc

    def _write_metadata_record(self, writer=None) -> None:
        (writer or self._writer).add_metadata("rosbag2", {"serialized_metadata": to_yaml(self.metadata())})

    def metadata(self) -> dict[str, Any]:
        """The bag's metadata as rosbag2 (version 9) lays it out."""
        span = self._span
        start = span.start if span.count else INFINITE_NS
        return {
            "version": ROSBAG2_VERSION,
            "storage_identifier": STORAGE_ID,
            "duration": {"nanoseconds": span.duration},
            "starting_time": {"nanoseconds_since_epoch": start},
            "message_count": span.count,
            "topics_with_message_count": [
                {"topic_metadata": {"name": c.topic, "type": c.msgtype,
                                    "serialization_format": c.serialization_format,
                                    "offered_qos_profiles": [p.as_dict() for p in c.offered_qos_profiles],
                                    "type_description_hash": c.type_hash},
                 "message_count": c.msgcount}
                for c in self.connections],
            "compression_format": "",
            "compression_mode": "",
            "relative_file_paths": [self.mcap_name],
            "files": [{"path": self.mcap_name, "starting_time": {"nanoseconds_since_epoch": start},
                       "duration": {"nanoseconds": span.duration}, "message_count": span.count}],
            "custom_data": dict(self.custom_data) or None,
            "ros_distro": ROS_DISTRO,
        }
