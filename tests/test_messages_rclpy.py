"""The nodes' messages (rosbags dataclasses sent as CDR bytes) against rclpy's own serialization."""
from __future__ import annotations

import array
import itertools

import pytest

from wavedriver_sim.graph import manifest, messages

pytestmark = pytest.mark.graph


def _fill(msg, counter) -> None:
    """Give every field of rclpy message ``msg`` a distinct non-default value (recursively)."""
    for name, kind in msg.get_fields_and_field_types().items():
        n = next(counter)
        if kind == "sequence<double>":
            setattr(msg, name, array.array("d", [n + 0.25, -n * 1e-12, 3.0e8]))
        elif kind == "sequence<uint8>":
            setattr(msg, name, bytes(range(n % 7, n % 7 + 5)))
        elif kind in ("double", "float"):
            setattr(msg, name, n + 0.5)
        elif kind == "boolean":
            setattr(msg, name, True)
        elif kind == "string":
            setattr(msg, name, f"text {n}")
        elif kind == "octet":  # a byte (diagnostic_msgs/DiagnosticStatus level)
            setattr(msg, name, bytes([n % 256]))
        elif kind.startswith(("uint", "int")) and "<" not in kind:
            setattr(msg, name, n)
        elif kind.startswith("sequence<") and "/" in kind:  # messages (DiagnosticArray status, KeyValue values)
            pkg, _, name_ = kind[len("sequence<"):-1].partition("/")
            import importlib
            element = getattr(importlib.import_module(f"{pkg}.msg"), name_)
            items = [element() for _ in range(2)]
            for item in items:
                _fill(item, counter)
            setattr(msg, name, items)
        elif "/" in kind:
            _fill(getattr(msg, name), counter)
        else:
            raise AssertionError(f"no filler for {name}: {kind}")


def test_every_graph_message_reads_the_same_in_rclpy_and_in_wire():
    """For every type on the manifest's topics: rclpy's bytes decode with :mod:`wire`, and wire's bytes
    deserialize in rclpy to the message rclpy started from."""
    from rclpy.serialization import deserialize_message, serialize_message

    from wavedriver_sim.graph.node import message_class

    types = sorted({t.msgtype for t in manifest.load().topics})
    assert "wavedriver_msgs/msg/WfsMeasurement" in types and "rosgraph_msgs/msg/Clock" in types
    assert "diagnostic_msgs/msg/DiagnosticArray" in types
    for msgtype in types:
        cls = message_class(msgtype)
        original = cls()
        _fill(original, itertools.count(3))
        decoded = messages.decode(serialize_message(original), msgtype)
        assert deserialize_message(messages.encode(decoded), cls) == original, msgtype
