"""The rclpy internals WaveDriver relies on (graph/rclpy_ext.py) are in the installed rclpy: a failure names them."""
from __future__ import annotations

import pytest

pytestmark = pytest.mark.graph

rclpy = pytest.importorskip("rclpy")

from wavedriver_sim.graph import rclpy_ext  # noqa: E402


def test_the_installed_rclpy_has_every_internal_in_use(ros_context):
    from rclpy.lifecycle import LifecycleNode

    node = rclpy.create_node("rclpy_ext_probe", context=ros_context)
    lifecycle = LifecycleNode("rclpy_ext_lifecycle_probe", context=ros_context)
    try:
        missing = rclpy_ext.missing_internals(node) + rclpy_ext.missing_internals(lifecycle)
        assert rclpy_ext.lifecycle_state(lifecycle) == "unconfigured"
    finally:
        node.destroy_node()
        lifecycle.destroy_node()
    assert not missing, ("the installed rclpy no longer has what wavedriver_sim.graph.rclpy_ext uses: "
                         + ", ".join(missing) + "; adapt that module to this rclpy release")


def test_a_missing_internal_is_named(monkeypatch):
    monkeypatch.setattr(rclpy_ext, "INTERNALS", (*rclpy_ext.INTERNALS, ("rclpy.node:Node", "take_for_me")))
    assert rclpy_ext.missing_internals() == ["rclpy.node:Node.take_for_me"]
