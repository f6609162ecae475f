"""The launcher's lifecycle manager: a stop signal inside rclpy still stops it; a lost reply does not hang it."""
from __future__ import annotations

import threading

import pytest

rclpy = pytest.importorskip("rclpy")

from lifecycle_msgs.msg import State, Transition  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.lifecycle import LifecycleNode, TransitionCallbackReturn  # noqa: E402

from conftest import fresh_ros_env  # noqa: E402
from wavedriver_sim.graph.launch.manager import GraphFailure, LifecycleManager  # noqa: E402

pytestmark = pytest.mark.graph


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


class ReplyLosingNode(LifecycleNode):
    """A lifecycle node whose change_state replies never leave it (as when Fast DDS drops them)."""

    def __init__(self, name: str, configure_succeeds: bool):
        super().__init__(name)
        self.configure_succeeds = configure_succeeds
        self._service_change_state.send_response = lambda response, header: None

    def on_configure(self, state):
        return TransitionCallbackReturn.SUCCESS if self.configure_succeeds else TransitionCallbackReturn.FAILURE


@pytest.mark.parametrize("succeeds", [True, False], ids=["configured", "refused"])
def test_a_lost_transition_reply_is_answered_by_the_nodes_state(succeeds):
    """No reply to configure: the manager asks get_state, and goes on if the node is inactive, or names it if
    it is still unconfigured; either way well before the transition's timeout."""
    rclpy.init(domain_id=int(fresh_ros_env()["ROS_DOMAIN_ID"]))
    node = ReplyLosingNode("loses_replies", succeeds)
    executor = SingleThreadedExecutor()
    executor.add_node(node)
    spinner = threading.Thread(target=executor.spin, daemon=True)
    spinner.start()
    mgr = LifecycleManager(["/loses_replies"])
    try:
        mgr.wait_for_services(20.0)
        if succeeds:
            mgr.transition(mgr.nodes, Transition.TRANSITION_CONFIGURE, 20.0)
            assert node._state_machine.current_state[0] == State.PRIMARY_STATE_INACTIVE
        else:
            with pytest.raises(GraphFailure, match="configure of /loses_replies: its reply was lost and the node "
                                                   "is still unconfigured"):
                mgr.transition(mgr.nodes, Transition.TRANSITION_CONFIGURE, 20.0)
    finally:
        mgr.destroy_node()
        executor.shutdown()
        node.destroy_node()
        rclpy.shutdown()
        spinner.join(5.0)
