"""The graph's message types, with no ROS runtime: typestore, CDR bytes, stamps, schema texts.

- :func:`typestore` is the ROS 2 Jazzy typestore of ``rosbags`` with the ``wavedriver_msgs`` interfaces
  registered from their ``.msg`` files (the installed ``share/wavedriver_msgs/msg`` when
  ``ament_index_python`` finds it, else ``src/wavedriver_msgs/msg`` of this repository).  The nodes, the
  recorder, the bag readers and Foxglove all use this one.
- The nodes build their messages with :func:`message`'s classes (named at import with :class:`MessageType`,
  looked up on first use) and publish :func:`encode`'s bytes (rclpy publishes bytes as they are); their
  subscriptions take the CDR bytes and :func:`decode` them.  This skips rclpy's per-field conversion between
  its Python messages and C structs (docs/performance.md).  The bytes are standard CDR, so any ROS 2 client
  reads them as the usual types.  float64[] fields decode to read-only numpy views; set them with
  :func:`float64s`, as the encoder writes an array's bytes whatever its dtype.
- :func:`message_definition` and :func:`type_hash`: a type's ``ros2msg`` schema text and RIHS01 hash, as
  rosbag2 stores them in a bag and Foxglove advertises them.
"""
from __future__ import annotations

import os
import re
import struct
import sys
from functools import cache
from pathlib import Path
from typing import Any

import numpy as np

from wavedriver_sim.errors import InputError

MSG_PACKAGE = "wavedriver_msgs"
_SEPARATOR = "=" * 80 + "\n"
_PRIMITIVES = {"bool", "byte", "char", "float32", "float64", "int8", "uint8", "int16", "uint16", "int32",
               "uint32", "int64", "uint64", "string", "wstring"}
_FIELD_TYPE = re.compile(r"(?:^|\n)\s*([a-zA-Z0-9_/]+)(?:\[[^\]]*\])?\s+")
_TYPE_NAME = re.compile(r"^([a-zA-Z0-9_]+)/(?:msg/)?([a-zA-Z0-9_]+)$")


class MessageTypeError(InputError):
    """A message type whose definition cannot be found or parsed; the message names it."""


def msg_directory() -> Path:
    """Directory holding the ``wavedriver_msgs`` ``.msg`` files (installed share, else source)."""
    try:
        from ament_index_python.packages import PackageNotFoundError, get_package_share_directory
    except ImportError:
        pass
    else:
        try:
            installed = Path(get_package_share_directory(MSG_PACKAGE)) / "msg"
        except (PackageNotFoundError, ValueError):
            installed = None
        if installed is not None and any(installed.glob("*.msg")):
            return installed
    source = Path(__file__).resolve().parents[3] / MSG_PACKAGE / "msg"
    if not any(source.glob("*.msg")):
        raise MessageTypeError(f"cannot find the {MSG_PACKAGE} .msg files (not installed, and not in {source})")
    return source


@cache
def typestore():
    """ROS 2 Jazzy typestore with the ``wavedriver_msgs`` message types registered."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    types = {}
    for path in sorted(msg_directory().glob("*.msg")):
        types.update(get_types_from_msg(path.read_text(), f"{MSG_PACKAGE}/msg/{path.stem}"))
    store.register(types)
    return store


# ---- messages as rosbags dataclasses and CDR bytes ----------------------------------------

def message(msgtype: str) -> type:
    """pkg/msg/Type -> its rosbags dataclass (every field is a required keyword)."""
    return typestore().types[msgtype]


class MessageType:
    """The rosbags dataclass of ``msgtype`` (pkg/msg/Type), looked up on first use: calling it builds a message,
    its other attributes (constants, ``__msgtype__``) are the class's.  A node module names its types with it at
    import without building the typestore, so the launcher, which imports the node modules only for their
    parameter tables, does not build it (0.1-0.2 s)."""

    __slots__ = ("msgtype", "_cls")

    def __init__(self, msgtype: str):
        self.msgtype = msgtype
        self._cls: type | None = None

    def resolve(self) -> type:
        """The dataclass (KeyError if the typestore has no such type)."""
        if self._cls is None:
            self._cls = message(self.msgtype)
        return self._cls

    def __call__(self, **fields: Any) -> Any:
        return (self._cls or self.resolve())(**fields)

    def __getattr__(self, name: str) -> Any:
        return getattr(self.resolve(), name)

    def __repr__(self) -> str:
        return f"MessageType({self.msgtype!r})"


def encode(msg: Any) -> bytes:
    """CDR bytes (little endian) of rosbags message ``msg``."""
    return bytes(typestore().serialize_cdr(msg, msg.__msgtype__))


def decode(data: bytes | memoryview, msgtype: str) -> Any:
    """The rosbags message of type ``msgtype`` in CDR bytes ``data``."""
    return typestore().deserialize_cdr(data, msgtype)


def frozen(msg: Any) -> Any:
    """A copy of rosbags message ``msg`` whose array fields are read-only copies (its other fields shared): what a
    subscriber in the same process gets instead of decoding the CDR bytes (a decoded message's arrays are
    read-only views of the bytes), so the publisher may go on changing its own arrays."""
    fields = dict(msg.__dict__)
    for name, value in fields.items():
        if isinstance(value, np.ndarray):
            value = value.copy()
            value.flags.writeable = False
            fields[name] = value
    out = object.__new__(type(msg))
    out.__dict__.update(fields)
    return out


def stamp(stamp_ns: int) -> Any:
    """A builtin_interfaces/Time of ``stamp_ns`` ns."""
    sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
    return message("builtin_interfaces/msg/Time")(sec=sec, nanosec=nanosec)


def header(stamp_ns: int, frame_id: str = "") -> Any:
    """A std_msgs/Header stamped ``stamp_ns`` ns of simulated time."""
    return message("std_msgs/msg/Header")(stamp=stamp(stamp_ns), frame_id=frame_id)


def float64s(values) -> np.ndarray:
    """A float64[] field's value: ``values`` as a contiguous float64 array (no copy when it is one)."""
    return np.ascontiguousarray(values, dtype=np.float64)


_STAMP = struct.Struct("<iI")
_STAMP_BE = struct.Struct(">iI")


def cdr_leading_stamp_ns(data: bytes | memoryview) -> int:
    """Time (ns) of the builtin_interfaces/Time that opens a CDR message (the header stamp of
    every wavedriver_msgs type, the clock of rosgraph_msgs/Clock), read without deserialising."""
    sec, nsec = (_STAMP if data[1] == 1 else _STAMP_BE).unpack_from(data, 4)
    return sec * 1_000_000_000 + nsec


def starts_with_stamp(msgtype: str) -> bool:
    """True if ``msgtype``'s first field is a std_msgs/Header or builtin_interfaces/Time."""
    fields = typestore().fielddefs[msgtype][1]
    if not fields:
        return False
    kind, ref = fields[0][1]
    return getattr(kind, "name", "") == "NAME" and ref in ("std_msgs/msg/Header", "builtin_interfaces/msg/Time")


# ---- schema texts and type hashes ---------------------------------------------------------

def _share_prefixes() -> list[Path]:
    prefixes = [Path(p) for p in os.environ.get("AMENT_PREFIX_PATH", "").split(os.pathsep) if p]
    return prefixes + [Path(sys.prefix)]


def _msg_file(package: str, name: str) -> Path:
    """The installed ``share/<package>/msg/<name>.msg`` (wavedriver_msgs: :func:`msg_directory`)."""
    if package == MSG_PACKAGE:
        candidates = [msg_directory() / f"{name}.msg"]
    else:
        candidates = [prefix / "share" / package / "msg" / f"{name}.msg" for prefix in _share_prefixes()]
    for path in candidates:
        if path.is_file():
            return path
    raise MessageTypeError(f"no .msg definition for {package}/msg/{name} (looked in "
                           f"{', '.join(str(c.parent) for c in candidates)})")


def _split(msgtype: str) -> tuple[str, str]:
    match = _TYPE_NAME.match(msgtype)
    if not match:
        raise MessageTypeError(f"message type {msgtype!r} is not 'pkg/msg/Type'")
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
    """Full ``ros2msg`` schema text of ``msgtype``: its .msg file, then each dependency once, in the order
    rosbag2's local message-definition source appends them.  (rosbags' ``generate_msgdef`` gives the same
    layout rebuilt from the type system, without the .msg files' comments and units, which the bags keep.)"""
    seen: set[str] = set()

    def append(type_name: str, depth: int) -> str:
        if depth <= 0:
            raise MessageTypeError(f"dependencies of {msgtype} nest too deeply")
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
    """RIHS01 type hash of ``msgtype`` (rosbags' ``hash_rihs01``; tests/test_messages.py checks it against the
    type-description .json that rosidl installs)."""
    _split(msgtype)
    try:
        return str(typestore().hash_rihs01(msgtype))
    except KeyError:
        raise MessageTypeError(f"message type {msgtype} is not in the typestore") from None
