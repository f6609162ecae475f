"""rosbag2 bag writer in ROS 2 Jazzy's layout (MCAP storage), with no ROS runtime.

A bag is a directory holding ``<name>_0.mcap`` and ``metadata.yaml`` (version 9,
``ros_distro: jazzy``), as ``ros2 bag record -s mcap`` writes it:

- MCAP header profile ``ros2``; chunks zstd-compressed by default (storage-level compression,
  so ``compression_format``/``compression_mode`` stay empty, as with rosbag2's ``zstd_fast``
  preset); every completed chunk goes straight to the file, so a killed writer leaves all of
  them readable.
- One schema per type: the ``.msg`` file as installed (comments and units kept), encoding
  ``ros2msg``, each dependency appended after a line of 80 ``=`` and ``MSG: pkg/Type``, in the
  order rosbag2's local message-definition source appends them.
- One channel per topic, encoding ``cdr``, metadata ``offered_qos_profiles`` (the YAML rosbag2
  writes) and ``topic_type_hash`` (RIHS01, from the type-description ``.json`` rosidl installs).
- A ``rosbag2`` metadata record (the serialized metadata) at open and at close.
- By default a worker thread feeds the mcap writer (same bytes as inline), so a caller's
  ``write()`` does not wait for chunk compression.

Timestamps: log time = publish time = the ns the caller passes (simulated time for WaveDriver);
``starting_time`` and ``duration`` span the messages' log times.
"""
from __future__ import annotations

import json
import os
import queue
import re
import sys
import threading
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from typing import Any, Self

from wavedriver_sim.atomic_file import write_text_atomic
from wavedriver_sim.errors import InputError

ROSBAG2_VERSION = 9
ROS_DISTRO = "jazzy"
STORAGE_ID = "mcap"
SCHEMA_ENCODING = "ros2msg"
MESSAGE_ENCODING = "cdr"
COMPRESSIONS = ("zstd", "none")
DEFAULT_CHUNK_SIZE = 1024 * 1024  # bytes of uncompressed records per chunk
INFINITE_NS = 2**63 - 1  # RMW_DURATION_INFINITE
_SEPARATOR = "=" * 80 + "\n"
_PRIMITIVES = {"bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16", "int32",
               "uint32", "int64", "uint64", "string", "wstring"}
_FIELD_TYPE = re.compile(r"(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+")
_TYPE_NAME = re.compile(r"^([a-zA-Z0-9_]+)/(?:msg/)?([a-zA-Z0-9_]+)$")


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


# ---- YAML in yaml-cpp's block style (what rosbag2 emits) ----------------------------------

_PLAIN = re.compile(r"^[A-Za-z0-9_./][A-Za-z0-9_./ :-]*$")
_NOT_PLAIN = {"true", "false", "yes", "no", "on", "off", "null", "~", "y", "n"}


def _scalar(value: Any) -> str:
    if value is None:
        return "~"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    text = str(value)
    if (text and _PLAIN.match(text) and not text.endswith((" ", ":")) and ": " not in text
            and text.lower() not in _NOT_PLAIN and not re.match(r"^[-+]?[0-9.]", text)):
        return text
    return json.dumps(text)  # a YAML double-quoted scalar


def to_yaml(value: Any, indent: int = 0) -> str:
    """Block-style YAML of nested dicts/lists/scalars, laid out as yaml-cpp's ``YAML::Dump`` does."""
    pad = " " * indent
    if isinstance(value, dict):
        if not value:
            return "{}"
        lines = []
        for key, item in value.items():
            if isinstance(item, (dict, list)) and item:
                lines.append(f"{pad}{_scalar(key)}:\n{to_yaml(item, indent + 2)}")
            else:
                lines.append(f"{pad}{_scalar(key)}: {to_yaml(item)}")
        return "\n".join(lines)
    if isinstance(value, list):
        if not value:
            return "[]"
        lines = []
        for item in value:
            if isinstance(item, (dict, list)) and item:
                body = to_yaml(item, indent + 2)
                lines.append(f"{pad}- {body[indent + 2:]}")
            else:
                lines.append(f"{pad}- {to_yaml(item)}")
        return "\n".join(lines)
    return pad + _scalar(value)


def qos_yaml(profiles: list[Qos]) -> str:
    """``offered_qos_profiles`` as the MCAP channel metadata string rosbag2 writes."""
    return to_yaml([p.as_dict() for p in profiles])


# ---- type definitions: .msg text, dependencies, type hashes --------------------------------

def _share_prefixes() -> list[Path]:
    prefixes = [Path(p) for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    return prefixes + [Path(sys.prefix)]


def _msg_file(package: str, name: str) -> Path:
    """The installed ``share/<package>/msg/<name>.msg`` (wavedriver_msgs: bag_io.msg_directory())."""
    if package == "wavedriver_msgs":
        from wavedriver_sim.bag_io import msg_directory
        candidates = [msg_directory() / f"{name}.msg"]
    else:
        candidates = [prefix / "share" / package / "msg" / f"{name}.msg" for prefix in _share_prefixes()]
    for path in candidates:
        if path.is_file():
            return path
    raise BagWriteError(f"no .msg definition for {package}/msg/{name} (looked in "
                        f"{', '.join(str(c.parent) for c in candidates)})")


def _split(msgtype: str) -> tuple[str, str]:
    match = _TYPE_NAME.match(msgtype)
    if not match:
        raise BagWriteError(f"message type {msgtype!r} is not 'pkg/msg/Type'")
    return match.group(1), match.group(2)


def _dependencies(text: str, package: str) -> list[str]:
    """Non-primitive field types of a .msg text, sorted, as ``pkg/Type`` (rosbag2's rule)."""
    deps = set()
    for match in _FIELD_TYPE.finditer(text):
        kind = match.group(1)
        if kind in _PRIMITIVES:
            continue
        deps.add(kind if "/" in kind else f"{package}/{kind}")
    return sorted(deps)


@cache
def message_definition(msgtype: str) -> str:
    """Full ``ros2msg`` schema text of ``msgtype``: its .msg file, then each dependency once."""
    seen: set[str] = set()

    def append(type_name: str, depth: int) -> str:
        if depth <= 0:
            raise BagWriteError(f"dependencies of {msgtype} nest too deeply")
        package, name = _split(type_name)
        text = _msg_file(package, name).read_text()
        for dep in _dependencies(text, package):
            if dep not in seen:
                seen.add(dep)
                text += "\n" + _SEPARATOR + f"MSG: {dep}\n" + append(dep, depth - 1)
        return text

    return append(msgtype, 50)


@cache
def type_hash(msgtype: str) -> str:
    """RIHS01 type hash of ``msgtype`` from the type-description .json installed beside its .msg ('' if none)."""
    package, name = _split(msgtype)
    path = _msg_file(package, name).with_suffix(".json")
    if not path.is_file():
        return ""
    full = f"{package}/msg/{name}"
    for entry in json.loads(path.read_text()).get("type_hashes", []):
        if entry.get("type_name") == full:
            return str(entry["hash_string"])
    return ""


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
    """A write-only file whose every write reaches the OS at once (the mcap writer writes a whole
    chunk per call), so a killed process leaves every completed chunk in the file."""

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


class _Background:
    """Runs the mcap writer's add_message calls on a worker thread, in call order, so the chunks'
    zstd compression (which releases the GIL) overlaps the caller; the first failure is kept in
    ``error`` and later messages are dropped."""

    def __init__(self, writer):
        self._queue: queue.SimpleQueue = queue.SimpleQueue()
        self.error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, args=(writer,), name="bag_writer", daemon=True)
        self._thread.start()

    def _run(self, writer) -> None:
        get, add = self._queue.get, writer.add_message
        while (item := get()) is not None:
            if isinstance(item, threading.Event):
                item.set()
            elif self.error is None:
                try:
                    add(item[0], item[1], item[2], item[1])
                except Exception as exc:  # noqa: BLE001 - handed to the caller by BagWriter
                    self.error = exc

    def put(self, channel_id: int, t_ns: int, data: bytes) -> None:
        self._queue.put((channel_id, t_ns, data))

    def drain(self) -> None:
        """Return once every message put so far is in the mcap writer."""
        done = threading.Event()
        self._queue.put(done)
        done.wait()

    def stop(self) -> None:
        self._queue.put(None)
        self._thread.join()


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

    path: bag directory to create (must not exist); compression: "zstd" (default) or "none";
    chunk_size: bytes of uncompressed records per chunk; background: hand messages to a worker
    thread (same file, byte for byte; the caller does not wait for chunk compression).
    """

    path: Path
    compression: str = "zstd"
    chunk_size: int = DEFAULT_CHUNK_SIZE
    background: bool = True
    custom_data: dict[str, str] = field(default_factory=dict)
    connections: list[Connection] = field(default_factory=list, init=False)

    def __post_init__(self) -> None:
        self.path = Path(self.path)
        if self.compression not in COMPRESSIONS:
            raise BagWriteError(f"bag compression {self.compression!r} is not one of {', '.join(COMPRESSIONS)}")
        if self.chunk_size < 1024:
            raise BagWriteError(f"bag chunk_size {self.chunk_size} B is below 1024 B")
        self._writer: Any = None  # mcap.writer.Writer while open
        self._background: _Background | None = None
        self._file: _UnbufferedFile | None = None
        self._span = _Span()
        self._schemas: dict[str, int] = {}
        self._by_topic: dict[str, Connection] = {}

    @property
    def mcap_name(self) -> str:
        return f"{self.path.name}_0.mcap"

    def open(self) -> None:
        """Create the bag directory and its .mcap file (BagWriteError naming the path if it exists)."""
        from mcap.writer import LIBRARY_IDENTIFIER, CompressionType, Writer

        if self.path.exists():
            raise BagWriteError(f"bag {self.path} exists already; refusing to overwrite it")
        try:
            self.path.mkdir(parents=True)
            self._file = _UnbufferedFile(self.path / self.mcap_name)
        except OSError as exc:
            raise BagWriteError(f"cannot create bag {self.path}: {exc.strerror or exc}") from None
        kind = CompressionType.ZSTD if self.compression == "zstd" else CompressionType.NONE
        self._writer = Writer(self._file, chunk_size=self.chunk_size, compression=kind)  # type: ignore[arg-type]
        self._writer.start(profile="ros2", library=f"wavedriver_sim bag_writer; {LIBRARY_IDENTIFIER}")
        self._write_metadata_record()
        if self.background:
            self._background = _Background(self._writer)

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
        if topic in self._by_topic:
            raise BagWriteError(f"bag {self.path}: topic {topic} added twice")
        if self._background is not None:
            self._background.drain()  # the worker is idle while the channel is registered
        if msgtype not in self._schemas:
            self._schemas[msgtype] = self._writer.register_schema(
                name=msgtype, encoding=SCHEMA_ENCODING, data=message_definition(msgtype).encode())
        profiles = [Qos.of(p) for p in offered_qos_profiles]
        digest = type_hash(msgtype)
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
        if self._background is None:
            self._writer.add_message(conn.id, timestamp, data, timestamp)
        else:
            if self._background.error is not None:
                self._raise_background_error(self._background.error)
            self._background.put(conn.id, timestamp, data if isinstance(data, bytes) else bytes(data))
        conn.msgcount += 1
        self._span.add(timestamp)

    def set_custom_data(self, key: str, value: str) -> None:
        """A ``custom_data`` entry of the metadata (strings only)."""
        if not isinstance(key, str) or not isinstance(value, str):
            raise BagWriteError(f"bag custom data must be str: str, got {type(key).__name__}: {type(value).__name__}")
        self.custom_data[key] = value

    def close(self) -> None:
        """Finish the .mcap (summary, footer) and write metadata.yaml; idempotent."""
        if self._writer is None or self._file is None:
            return
        writer, self._writer = self._writer, None
        if self._background is not None:
            self._background.stop()
            if self._background.error is not None:
                self._file.close()
                self._raise_background_error(self._background.error)
        self._write_metadata_record(writer)
        writer.finish()
        self._file.close()
        write_text_atomic(self.path / "metadata.yaml", to_yaml({"rosbag2_bagfile_information": self.metadata()}) + "\n")

    def _raise_background_error(self, exc: BaseException) -> None:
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
