"""The launcher's lifecycle manager: drives the graph's nodes through the lifecycle_msgs services.

Configure every node (in parallel), activate them in the manifest's order (the telescope, which
starts frame 0, last), follow ``run_status`` until the telescope and the recorder report COMPLETE
(or one reports FAILED), then deactivate, clean up and shut down every node.  It also keeps each node's newest
``diagnostics`` report (:attr:`LifecycleManager.diagnostics`), from which the launcher's progress lines take the
real-time factor and the node furthest behind the telescope.  Steady-time
timeouts; ``poll`` is called between spins so the launcher can watch its processes.

A service reply can be lost: rmw_fastrtps drops it when the server has not yet matched the
client's reply reader ("client will not receive response").  So a transition that gets no reply
within ``STATE_POLL_S`` is followed by ``get_state`` requests (idempotent, repeated until one is
answered): a node in the transition's goal state has made it, one still in its start state failed.
"""
from __future__ import annotations

import time
from collections.abc import Callable, Sequence

from lifecycle_msgs.msg import State, Transition
from lifecycle_msgs.srv import ChangeState, GetState
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.task import Future
from wavedriver_msgs.msg import RunStatus

from wavedriver_sim.graph import manifest as graph_manifest
from wavedriver_sim.graph.node import keep_all, qos_profile

SPIN_S = 0.1
STATE_POLL_S = 2.0  # steady time a transition waits for its reply before asking the node's state (and between asks)
# transition -> (its name, the primary state it starts from, the one it ends in when it succeeds)
TRANSITIONS = {
    Transition.TRANSITION_CONFIGURE: ("configure", State.PRIMARY_STATE_UNCONFIGURED, State.PRIMARY_STATE_INACTIVE),
    Transition.TRANSITION_ACTIVATE: ("activate", State.PRIMARY_STATE_INACTIVE, State.PRIMARY_STATE_ACTIVE),
    Transition.TRANSITION_DEACTIVATE: ("deactivate", State.PRIMARY_STATE_ACTIVE, State.PRIMARY_STATE_INACTIVE),
    Transition.TRANSITION_CLEANUP: ("cleanup", State.PRIMARY_STATE_INACTIVE, State.PRIMARY_STATE_UNCONFIGURED),
    Transition.TRANSITION_UNCONFIGURED_SHUTDOWN: ("shutdown", State.PRIMARY_STATE_UNCONFIGURED,
                                                  State.PRIMARY_STATE_FINALIZED),
}


class GraphFailure(RuntimeError):
    """A node refused a transition, a run reported FAILED, or a deadline passed (the message says which)."""


class LifecycleManager(Node):
    """Lifecycle client of the nodes named by their fully qualified names ``nodes`` (activation order), reading
    the run's status topic of ``manifest`` (default: the installed one) with its QoS class."""

    def __init__(self, nodes: Sequence[str], namespace: str = "/", poll: Callable[[], None] = lambda: None,
                 manifest: graph_manifest.Manifest | None = None):
        super().__init__("wavedriver_launch", namespace=namespace)
        self.nodes = list(nodes)
        self.poll = poll
        self.change = {n: self.create_client(ChangeState, f"{n}/change_state") for n in self.nodes}
        self.get_state = {n: self.create_client(GetState, f"{n}/get_state") for n in self.nodes}
        self.status: dict[str, RunStatus] = {}
        manifest = manifest or graph_manifest.load()
        status = manifest.status_topic()
        qos = keep_all(qos_profile(manifest.qos[status.qos]))
        self.create_subscription(RunStatus, status.name, self._on_status, qos)
        self.diagnostics: dict[str, dict[str, str]] = {}  # status name -> its newest values
        diagnostics = manifest.role_topic("diagnostics")
        if diagnostics is not None:
            from diagnostic_msgs.msg import DiagnosticArray
            # KEEP_ALL: the nodes' reports come at the same moment, and a depth-1 reader would keep one of them
            self.create_subscription(DiagnosticArray, diagnostics.name, self._on_diagnostics,
                                     keep_all(qos_profile(manifest.qos[diagnostics.qos])))
        self.executor_ = SingleThreadedExecutor()
        self.executor_.add_node(self)

    def _on_status(self, msg: RunStatus) -> None:
        self.status[msg.node] = msg

    def _on_diagnostics(self, msg) -> None:
        for status in msg.status:
            self.diagnostics[status.name] = {kv.key: kv.value for kv in status.values}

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
        def ready(node: str) -> bool:
            return self.change[node].service_is_ready() and self.get_state[node].service_is_ready()
        try:
            self.spin_until(lambda: all(ready(n) for n in self.nodes), timeout_s, "lifecycle services")
        except GraphFailure:
            missing = [n for n in self.nodes if not ready(n)]
            raise GraphFailure(f"no lifecycle services from {', '.join(missing)} within {timeout_s:g} s") from None

    def transition(self, nodes: Sequence[str], transition: int, timeout_s: float,
                   gone: Callable[[str], bool] = lambda node: False) -> None:
        """Request ``transition`` of every node in ``nodes`` at once; GraphFailure naming those that refused.

        ``gone(node)``: the node's process has exited, which answers a shutdown as well as the reply
        (a process that exits right after its shutdown may take the reply with it).
        """
        name, start, goal = TRANSITIONS[transition]
        futures = {n: self.change[n].call_async(ChangeState.Request(transition=Transition(id=transition)))
                   for n in nodes}
        asked: dict[str, list[Future]] = {n: [] for n in nodes}  # get_state requests not answered yet
        next_ask = time.monotonic() + STATE_POLL_S
        succeeded: dict[str, bool] = {}

        def settled(n: str) -> bool:
            if n in succeeded:
                return True
            if futures[n].done():
                succeeded[n] = futures[n].result().success
            elif gone(n):
                succeeded[n] = True
            for answer in [f for f in asked[n] if f.done()]:
                state = answer.result().current_state
                if n in succeeded or state.id not in (start, goal):
                    continue  # still in the transition (its state answered once the node is free)
                if state.id == start:
                    raise GraphFailure(f"{name} of {n}: its reply was lost and the node is still {state.label} "
                                       "(the transition failed; see its log)")
                self.get_logger().warning(f"{name} of {n}: its reply was lost; the node reports {state.label}")
                succeeded[n] = True
            asked[n] = [f for f in asked[n] if not f.done()]
            return n in succeeded

        def all_settled() -> bool:
            nonlocal next_ask
            waiting = [n for n in nodes if not settled(n)]
            if waiting and time.monotonic() > next_ask:
                for n in waiting:
                    asked[n].append(self.get_state[n].call_async(GetState.Request()))
                next_ask = time.monotonic() + STATE_POLL_S
            return not waiting

        self.spin_until(all_settled, timeout_s, f"{name} of {', '.join(nodes)}")
        refused = [n for n in nodes if not succeeded[n]]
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
