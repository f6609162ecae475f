"""Running a launch plan: start the node graph, drive its lifecycle, keep the bag.

Every node of the graph manifest runs as its own process (the installed ament executables, as
``ros2 run`` would start them) or, with ``--composed``, all in one process on one executor.
Either way the launcher's lifecycle manager configures every node, activates them in the
manifest's order (recorder first, telescope last), follows ``run_status`` and finally shuts them
down through the lifecycle_msgs services.  A node that dies or fails stops the graph with a
message naming it; the recorder is always stopped last so the bag closes.
"""
from __future__ import annotations

import argparse
import os
import signal
import sys
import tempfile
import time
from pathlib import Path

import yaml

from wavedriver_sim.errors import InputError
from wavedriver_sim.graph import dds_env
from wavedriver_sim.graph.launch.plan import ParamFileDumper, Plan, claim_domain_id, executable
from wavedriver_sim.graph.launch.supervisor import STOP_GRACE_S, NodeDied, Supervisor, stop_requested


def progress_line(status, t0: float, reports: dict[str, dict[str, str]] | None = None, clock: str = "") -> str:
    """The launcher's progress line: the telescope's newest RunStatus and, from the nodes' newest diagnostics
    (``reports``: status name -> values), the clock node's real-time factor and the node furthest behind it by
    more than one of its own frames (a 1 Hz sensor's last frame may end up to 1 s before the telescope's)."""
    if status is None or status.n_frames == 0:
        done = "starting up"
    else:
        rate = status.n_frames / status.duration
        done = (f"frame {status.frame} of {status.n_frames} ({status.frame / rate:.0f} of {status.duration:g} s "
                "simulated)")
    line = f"[launch] running: {done}, {time.monotonic() - t0:.0f} s wall"
    reports = reports or {}
    rtf = _number(reports.get(clock, {}).get("real_time_factor"))
    if rtf:
        line += f", {rtf:.1f}x real time"
    lags = {}
    for name, values in reports.items():
        lag, rate = _number(values.get("lag_s")), _number(values.get("rate_sim_hz"))
        if name != clock and lag is not None and rate:
            lags[name] = lag - 1.0 / rate
    lags = {name: lag for name, lag in lags.items() if lag > 1e-9}
    if lags:
        name = max(lags, key=lags.__getitem__)
        line += f"; furthest behind: {name} {lags[name]:.2g} s"
    return line


def _number(text: str | None) -> float | None:
    try:
        value = float(text) if text is not None else None
    except ValueError:
        return None
    return value if value is not None and value == value else None  # NaN: no figure


def start_manager(plan: Plan, sup: Supervisor):
    """rclpy and the launcher's lifecycle manager node."""
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    from wavedriver_sim.graph.launch.manager import LifecycleManager

    rclpy.init(args=[], signal_handler_options=SignalHandlerOptions.NO)  # Ctrl-C is the launcher's to handle
    return LifecycleManager([plan.fqn(n) for n in plan.nodes], plan.namespace, poll=sup.poll,
                            manifest=plan.manifest)


def close_manager(mgr, code: int) -> None:
    """Destroy the manager's node and shut rclpy down; if DDS deadlocks there, exit with ``code``."""
    if "rclpy" not in sys.modules:  # stopped before start_manager
        return
    from wavedriver_sim.graph.node import destroy_nodes

    destroy_nodes([mgr], code)


def drive(plan: Plan, sup: Supervisor, mgr, process_of: dict[str, str]) -> int:
    """Run the lifecycle of the graph; the exit code (0 done, 1 failed)."""
    from lifecycle_msgs.msg import Transition

    from wavedriver_sim.graph.launch.manager import GraphFailure

    order = mgr.nodes
    timeout = plan.scenario.shared["startup_timeout_s"]
    t0 = time.monotonic()
    code = 0
    try:
        mgr.wait_for_services(timeout)
        mgr.transition(order, Transition.TRANSITION_CONFIGURE, timeout)
        for node in order:
            mgr.transition([node], Transition.TRANSITION_ACTIVATE, timeout)
        required = [plan.fqn(n) for n in (plan.recorder, plan.clock) if n in plan.nodes]
        clock = plan.ros_names[plan.clock]
        mgr.wait_complete(required, plan.fqn(plan.clock),
                          lambda s: print(progress_line(s, t0, mgr.diagnostics, clock), file=sys.stderr),
                          plan.progress_every_s)
        sup.expect_exit = True
        for transition in (Transition.TRANSITION_DEACTIVATE, Transition.TRANSITION_CLEANUP):
            mgr.transition(order[::-1], transition, STOP_GRACE_S)
        process = {plan.fqn(n): process_of[n] for n in plan.nodes}
        mgr.transition(order[::-1], Transition.TRANSITION_UNCONFIGURED_SHUTDOWN, STOP_GRACE_S,
                       gone=lambda node: sup.procs[process[node]].poll() is not None)
    except NodeDied as exc:
        print(f"[launch] {exc}; stopping the graph.\n[launch] last lines of {sup.logs[exc.name]}:\n"
              f"{sup.tail(exc.name)}", file=sys.stderr)
        code = 1
    except GraphFailure as exc:
        print(f"[launch] {exc}; stopping the graph.", file=sys.stderr)
        for name in dict.fromkeys(process_of.values()):
            print(f"[launch] last lines of {sup.logs[name]}:\n{sup.tail(name, 8)}", file=sys.stderr)
        code = 1
    finally:
        sup.expect_exit = True
    return code


def run(args: argparse.Namespace) -> int:
    plan = Plan(args)
    if plan.bag is not None:
        try:
            plan.bag.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:  # permission denied, a read-only file system, ...
            raise InputError(f"bag path {plan.bag}: cannot create its folder {plan.bag.parent} ({exc.strerror}); "
                             "choose another --bag") from None
    run_dir = Path(tempfile.mkdtemp(prefix="wavedriver-run-"))
    params_file = run_dir / "params.yaml"
    params_file.write_text(yaml.dump(plan.param_file(), Dumper=ParamFileDumper, sort_keys=False))
    domain_id, _domain_lock = claim_domain_id(plan.namespace)  # held until this process exits
    os.environ["ROS_DOMAIN_ID"] = str(domain_id)  # the lifecycle manager's own node
    dds_env.apply_defaults(os.environ)
    sc = plan.scenario
    print(f"[launch] ROS_DOMAIN_ID {domain_id}, namespace {plan.namespace}; scenario {sc.name}: "
          f"{sc.shared['duration_s']:g} s simulated, base rate {sc.rates.base_rate_hz:g} Hz, nodes "
          f"{', '.join(plan.ros_names[n] for n in plan.nodes)}{' (composed)' if plan.composed else ''}; "
          f"logs in {run_dir}", file=sys.stderr)
    for note in plan.notes:
        print(f"[launch] note: {note}", file=sys.stderr)
    sup = Supervisor(run_dir, domain_id)
    # SIGINT even when started ignoring it (a background job of a non-interactive shell): the node
    # processes then start with the default disposition, so they too stop on the launcher's SIGINT
    signal.signal(signal.SIGTERM, stop_requested)
    signal.signal(signal.SIGINT, stop_requested)
    ros_args = ["--ros-args", "--params-file", str(params_file), *plan.ros_args()]
    t0 = time.monotonic()
    if plan.composed:
        process_of = {n: "composed" for n in plan.nodes}
        sup.start("composed", [sys.executable, "-m", "wavedriver_sim.graph.launch.composed", ",".join(plan.nodes),
                               *(["--manifest", str(plan.manifest_path)] if plan.manifest_path else []), *ros_args])
    else:
        process_of = {n: n for n in plan.nodes}
        for name in plan.nodes:
            entry = plan.manifest.node(name)
            sup.start(name, [executable(entry.package, entry.executable), *ros_args], entry.scheduling)
    if plan.foxglove is not None:
        sup.start("foxglove_bridge", plan.foxglove_argv())
        print(f"[launch] Foxglove: ws://{plan.foxglove[0]}:{plan.foxglove[1]} (open connection -> Foxglove WebSocket)",
              file=sys.stderr)
    mgr, code = None, 1
    try:
        try:
            mgr = start_manager(plan, sup)
            code = drive(plan, sup, mgr, process_of)
            if plan.foxglove is not None:
                sup.stop(["foxglove_bridge"])
            left = sup.wait_exit(STOP_GRACE_S if code == 0 else 0.0)
            if left:
                sup.stop_graph(left, plan.recorder)
        except KeyboardInterrupt:
            print("[launch] interrupted: stopping the graph (the bag is closed last)", file=sys.stderr)
            sup.expect_exit = True
            names = list(sup.procs)
            sup.stop_graph(names, plan.recorder)
            code = 130
        wall = time.monotonic() - t0
        sim = sc.shared["duration_s"]
        if code == 0:
            print(f"[launch] done: {sim:g} s simulated in {wall:.1f} s wall "
                  f"(real-time factor {sim / wall:.1f}x)", file=sys.stderr)
        if plan.bag is not None and plan.bag.exists():
            print(f"[launch] bag: {plan.bag}", file=sys.stderr)
            print(str(plan.bag))
        sys.stdout.flush()
        sys.stderr.flush()
        return code
    finally:  # last: everything the user needs is out before the DDS teardown
        close_manager(mgr, code)
