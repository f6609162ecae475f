"""The graph's message types without ROS: CDR bytes of rosbags dataclasses, RIHS01 hashes, schema texts."""
from __future__ import annotations

import json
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
