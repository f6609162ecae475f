"""The graph's message types without ROS: CDR bytes of rosbags dataclasses, RIHS01 hashes, schema texts."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from wavedriver_sim.graph import manifest, messages

pytestmark = pytest.mark.unit


def test_float64s_makes_any_real_array_a_float64_field():
    """The encoder writes an array's bytes as they are, so an int or float32 array must become float64 first."""
    ModalCoefficients = messages.message("wavedriver_msgs/msg/ModalCoefficients")
    for values in ([1, 2, 3], np.arange(1, 4), np.arange(1, 4, dtype=np.float32), np.arange(1.0, 7.0)[::2] / 1):
        msg = ModalCoefficients(header=messages.header(1_500_000_000, "pupil"), frame=7, basis="b", first_mode=2,
                                coefficients=messages.float64s(values))
        out = messages.decode(messages.encode(msg), msg.__msgtype__)
        assert out.coefficients.dtype == np.float64
        np.testing.assert_array_equal(out.coefficients, np.asarray(values, dtype=float))
        assert (out.header.stamp.sec, out.header.stamp.nanosec, out.header.frame_id) == (1, 500_000_000, "pupil")
        assert (out.frame, out.basis, out.first_mode) == (7, "b", 2)


def test_type_hashes_equal_the_type_descriptions_rosidl_installs():
    """rosbags' RIHS01 hash of every manifest type against the hash in the type-description .json that rosidl
    generated beside the installed .msg (what rclpy and rosbag2 report)."""
    from ament_index_python.packages import get_package_share_directory

    checked = 0
    for msgtype in sorted({t.msgtype for t in manifest.load().topics}):
        package, _, name = msgtype.split("/")
        description = Path(get_package_share_directory(package)) / "msg" / f"{name}.json"
        want = [e["hash_string"] for e in json.loads(description.read_text())["type_hashes"]
                if e["type_name"] == msgtype]
        assert messages.type_hash(msgtype) == want[0], msgtype
        checked += 1
    assert checked >= 8


def test_schema_text_is_the_installed_msg_with_its_dependencies():
    text = messages.message_definition("wavedriver_msgs/msg/ModalCoefficients")
    own = (messages.msg_directory() / "ModalCoefficients.msg").read_text()
    assert text.startswith(own)  # comments and units kept
    assert "\nMSG: std_msgs/Header\n" in text and "\nMSG: builtin_interfaces/Time\n" in text
    with pytest.raises(messages.MessageTypeError, match="nope_msgs/msg/Missing"):
        messages.message_definition("nope_msgs/msg/Missing")


def test_a_message_type_is_its_class_once_used():
    """MessageType builds the class's messages and forwards its constants; an unknown type fails on first use."""
    lazy = messages.MessageType("wavedriver_msgs/msg/ActuatorCommand")
    cls = messages.message("wavedriver_msgs/msg/ActuatorCommand")
    assert lazy.HBDM == cls.HBDM and lazy.__msgtype__ == cls.__msgtype__
    fields = dict(header=messages.header(2_000_000_000, "pupil"), actuator=lazy.HBDM, frame=3, basis="b",
                  first_mode=0, command=messages.float64s([1.0, 2.0]))
    built = lazy(**fields)
    assert type(built) is cls
    assert messages.encode(built) == messages.encode(cls(**fields))
    missing = messages.MessageType("wavedriver_msgs/msg/Missing")  # naming it is not using it
    with pytest.raises(KeyError):
        missing(header=None)


def test_the_launchers_parameter_tables_do_not_build_the_typestore():
    """The launcher imports every node module for its parameter table; their message types wait for first use."""
    code = ("import sys; from wavedriver_sim.graph import manifest; manifest.load().tables(); "
            "print(sorted(m for m in sys.modules if m.startswith('rosbags')))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", out.stdout
