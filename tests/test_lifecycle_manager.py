"""The launcher's lifecycle manager: a stop signal that lands inside rclpy still stops the launcher."""
from __future__ import annotations

import pytest

rclpy = pytest.importorskip("rclpy")

from conftest import fresh_ros_env  # noqa: E402
from wavedriver_sim.nodes.lifecycle_manager import LifecycleManager  # noqa: E402


def test_a_stop_signal_inside_rclpy_becomes_the_launchers_keyboard_interrupt(monkeypatch):
    """Python runs a signal handler inside pybind11's argument conversion of an executor call: its
    KeyboardInterrupt then comes out of spin_once as a RuntimeError (seen in a CI run of the SIGINT test)."""
    stop = []

    def poll() -> None:  # the launcher's Supervisor.poll: KeyboardInterrupt once a stop was requested
        if stop:
            raise KeyboardInterrupt

    rclpy.init(domain_id=int(fresh_ros_env()["ROS_DOMAIN_ID"]))  # the manager uses the default context
    try:
        mgr = LifecycleManager([], poll=poll)

        def interrupted_spin(timeout_sec=None):
            raise RuntimeError("Unable to convert call argument '0' to Python object")

        monkeypatch.setattr(mgr.executor_, "spin_once", interrupted_spin)
        with pytest.raises(RuntimeError, match="Unable to convert"):  # no stop requested: the error stays
            mgr.spin_until(lambda: False, 1.0, "run")
        stop.append(True)
        with pytest.raises(KeyboardInterrupt):
            mgr.spin_until(lambda: False, 1.0, "run")
        mgr.destroy_node()
    finally:
        rclpy.shutdown()
