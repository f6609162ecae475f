"""The launcher's lifecycle manager: drives the graph's nodes through the lifecycle_msgs services.

Configure every node (in parallel), activate them in the manifest's order (the telescope, which
starts frame 0, last), follow ``run_status`` until the telescope and the recorder report COMPLETE
(or one reports FAILED), then deactivate, clean up and shut down every node.  Steady-time
timeouts; ``poll`` is called between spins so the launcher can watch its processes.
"""
from __future__ import annotations

import time
from collections.abc import Callable, Sequence

from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.task import Future
from wavedriver_msgs.msg import RunStatus

from wavedriver_sim.nodes.ros_common import QOS, keep_all

SPIN_S = 0.1
TRANSITION_NAMES = {Transition.TRANSITION_CONFIGURE: "configure", Transition.TRANSITION_ACTIVATE: "activate",
                    Transition.TRANSITION_DEACTIVATE: "deactivate", Transition.TRANSITION_CLEANUP: "cleanup",
                    Transition.TRANSITION_UNCONFIGURED_SHUTDOWN: "shutdown"}


class GraphFailure(RuntimeError):
    """A node refused a transition, a run reported FAILED, or a deadline passed (the message says which)."""


class LifecycleManager(Node):
    """Lifecycle client of the nodes named by their fully qualified names ``nodes`` (activation order)."""

    def __init__(self, nodes: Sequence[str], namespace: str = "/", poll: Callable[[], None] = lambda: None):
        super().__init__("wavedriver_launch", namespace=namespace)
        self.nodes = list(nodes)
        self.poll = poll
        self.change = {n: self.create_client(ChangeState, f"{n}/change_state") for n in self.nodes}
        self.status: dict[str, RunStatus] = {}
        self.create_subscription(RunStatus, "run_status", self._on_status, keep_all(QOS["latched"]))
        self.executor_ = SingleThreadedExecutor()
        self.executor_.add_node(self)

    def _on_status(self, msg: RunStatus) -> None:
        self.status[msg.node] = msg

    def spin_until(self, done: Callable[[], bool], timeout_s: float | None, what: str) -> None:
        deadline = None if timeout_s is None else time.monotonic() + timeout_s
        while not done():
            try:
                self.executor_.spin_once(timeout_sec=SPIN_S)
            except RuntimeError:
                # A stop signal's KeyboardInterrupt raised inside rclpy's C++ (pybind11 argument conversion)
                # comes out as a RuntimeError; poll() raises the KeyboardInterrupt the launcher expects.
                self.poll()
                raise
            self.poll()
            if deadline is not None and time.monotonic() > deadline:
                raise GraphFailure(f"{what}: not done within {timeout_s:g} s")

    def wait_for_services(self, timeout_s: float) -> None:
        def ready() -> bool:
            return all(c.service_is_ready() for c in self.change.values())
        try:
            self.spin_until(ready, timeout_s, "lifecycle services")
        except GraphFailure:
            missing = [n for n in self.nodes if not self.change[n].service_is_ready()]
            raise GraphFailure(f"no lifecycle services from {', '.join(missing)} within {timeout_s:g} s") from None

    def transition(self, nodes: Sequence[str], transition: int, timeout_s: float,
                   gone: Callable[[str], bool] = lambda node: False) -> None:
        """Request ``transition`` of every node in ``nodes`` at once; GraphFailure naming those that refused.

        ``gone(node)``: the node's process has exited, which answers a shutdown as well as the reply
        (a process that exits right after its shutdown may take the reply with it).
        """
        futures: dict[str, Future] = {}
        for n in nodes:
            futures[n] = self.change[n].call_async(ChangeState.Request(transition=Transition(id=transition)))
        name = TRANSITION_NAMES.get(transition, str(transition))
        self.spin_until(lambda: all(f.done() or gone(n) for n, f in futures.items()), timeout_s,
                        f"{name} of {', '.join(nodes)}")
        refused = [n for n, f in futures.items() if f.done() and not f.result().success]
        if refused:
            raise GraphFailure(f"{name} failed on {', '.join(refused)} (see its log)")

    def wait_complete(self, required: Sequence[str], main: str, progress: Callable[[RunStatus | None], None],
                      every_s: float) -> None:
        """Spin until every node in ``required`` reports COMPLETE; GraphFailure on a FAILED report.

        ``progress`` gets ``main``'s newest status (None before the first) every ``every_s`` seconds.
        """
        next_note = time.monotonic() + every_s

        def done() -> bool:
            nonlocal next_note
            for msg in self.status.values():
                if msg.state == RunStatus.FAILED:
                    raise GraphFailure(f"{msg.node}: {msg.message}")
            if time.monotonic() > next_note:
                progress(self.status.get(main))
                next_note += every_s
            return all(n in self.status and self.status[n].state == RunStatus.COMPLETE for n in required)

        self.spin_until(done, None, "run")

    def destroy_node(self) -> None:
        self.executor_.remove_node(self)
        super().destroy_node()
