"""The rclpy internals WaveDriver relies on (graph/rclpy_ext.py) are in the installed rclpy: a failure names them."""
from __future__ import annotations

import pytest

pytestmark = pytest.mark.graph

rclpy = pytest.importorskip("rclpy")

from wavedriver_sim.graph import rclpy_ext  # noqa: E402


def test_the_installed_rclpy_has_every_internal_in_use(ros_context):
    node = rclpy.create_node("rclpy_ext_probe", context=ros_context)
    try:
        missing = rclpy_ext.missing_internals(node)
    finally:
        node.destroy_node()
    assert not missing, ("the installed rclpy no longer has what wavedriver_sim.graph.rclpy_ext uses: "
                         + ", ".join(missing) + "; adapt that module to this rclpy release")


def test_a_missing_internal_is_named(monkeypatch):
    monkeypatch.setattr(rclpy_ext, "INTERNALS", (*rclpy_ext.INTERNALS, ("rclpy.node:Node", "take_for_me")))
    assert rclpy_ext.missing_internals() == ["rclpy.node:Node.take_for_me"]
