"""The graph's messages as ``rosbags`` dataclasses, sent and received as CDR bytes (no rclpy).

The nodes build their messages with :func:`message` and publish :func:`encode`'s bytes (rclpy
publishes bytes as they are); their subscriptions take the CDR bytes and :func:`decode` them.
This skips rclpy's per-field conversion between its Python messages and C structs (README,
Speed).  The bytes are standard CDR, so any ROS 2 client reads them as the usual types.
float64[] fields decode to read-only numpy views; set them with :func:`float64s`, as the encoder
writes an array's bytes whatever its dtype.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from wavedriver_sim.bag_io import typestore


def message(msgtype: str) -> type:
    """pkg/msg/Type -> its rosbags dataclass (every field is a required keyword)."""
    return typestore().types[msgtype]


def encode(msg: Any) -> bytes:
    """CDR bytes (little endian) of rosbags message ``msg``."""
    return bytes(typestore().serialize_cdr(msg, msg.__msgtype__))


def decode(data: bytes | memoryview, msgtype: str) -> Any:
    """The rosbags message of type ``msgtype`` in CDR bytes ``data``."""
    return typestore().deserialize_cdr(data, msgtype)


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
