"""``wavedriver launch``: validate a scenario, start the node graph, drive its lifecycle, keep the bag.

Every node of the graph manifest runs as its own process (the installed ament executables, as
``ros2 run`` would start them) or, with ``--composed``, all in one process on one executor.
Either way the launcher's lifecycle manager configures every node, activates them in the
manifest's order (recorder first, telescope last), follows ``run_status`` and finally shuts them
down through the lifecycle_msgs services.  A node that dies or fails stops the graph with a
message naming it; the recorder is always stopped last so the bag closes.
"""
from __future__ import annotations

import argparse
import datetime as dt
import fcntl
import hashlib
import math
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import yaml

from wavedriver_sim.errors import InputError, require
from wavedriver_sim.graph import dds_env
from wavedriver_sim.graph import manifest as graph_manifest
from wavedriver_sim.graph.scenario import Scenario, load_scenario
from wavedriver_sim.graph.share import share_path

BLAS_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
STOP_GRACE_S = 10.0
PROGRESS_EVERY_S = 5.0
LAUNCH_HELP = ("ROS domain: the launcher uses ROS_DOMAIN_ID if set (refused if another wavedriver launch of the "
               "same namespace holds it), else claims the first free id in 1..99; the first output line names it. "
               "Discovery stays on this machine (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST unless set). "
               "Separate processes: the nodes the manifest marks 'scheduling: batch' (those off the every-frame "
               "path) start under Linux's SCHED_BATCH policy.")


class ParamFileDumper(yaml.SafeDumper):
    """YAML without anchors and aliases (rcl's parameter-file parser refuses them): a value object
    shared by several nodes' sections, such as a default list, is written out in each."""

    def ignore_aliases(self, data) -> bool:
        return True


def scenario_dir() -> Path:
    """Installed scenarios (share/wavedriver_sim/scenarios), else the source tree's."""
    return share_path("scenarios")


def resolve_scenario(name: str | None) -> Path:
    if name is None:
        name = "default"
    path = Path(name)
    if path.is_file():
        return path
    candidate = scenario_dir() / (name if name.endswith(".yaml") else name + ".yaml")
    known = sorted(p.stem for p in scenario_dir().glob("*.yaml"))
    require(candidate.is_file(), f"scenario {name!r} not found (a file, or one of: {', '.join(known)})")
    return candidate


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.epilog = LAUNCH_HELP
    parser.add_argument("scenario", nargs="?", help="scenario YAML file or installed name (default: default)")
    parser.add_argument("--duration", type=float, help="simulated seconds (overrides the scenario's duration_s)")
    parser.add_argument("--bag", type=Path, help="bag directory to write (default: bags/<scenario>-<time>)")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="NODE.PARAM=VALUE",
                        help="override one parameter (node '/**' for shared ones); repeatable")
    parser.add_argument("--composed", action="store_true", help="run every node in one process, one executor")
    parser.add_argument("--no-record", action="store_true", help="do not start the recorder")
    parser.add_argument("--namespace", default="", metavar="NS",
                        help="run the whole graph under this ROS namespace (its clock becomes /NS/clock)")
    parser.add_argument("--node-name", dest="renames", action="append", default=[], metavar="NODE=NAME",
                        help="run manifest node NODE under the ROS node name NAME (a __node remap); repeatable")
    parser.add_argument("--manifest", type=Path, help="graph manifest YAML (default: the installed config/graph.yaml)")
    parser.add_argument("--bag-compression", choices=("zstd", "none"), default="zstd",
                        help="MCAP chunk compression of the bag (default zstd)")
    parser.add_argument("--foxglove", action="store_true",
                        help="serve the graph's topics live on a Foxglove WebSocket (foxglove_bridge node)")
    parser.add_argument("--progress-every", type=float, default=PROGRESS_EVERY_S, metavar="S",
                        help=f"wall seconds between progress lines (default {PROGRESS_EVERY_S:g}; 0: none)")
    parser.add_argument("--foxglove-port", type=int, default=8765, help="Foxglove WebSocket port (default 8765)")
    parser.add_argument("--foxglove-host", default="127.0.0.1",
                        help="address the Foxglove WebSocket binds (default 127.0.0.1: this machine only)")


def normalise_namespace(text: str) -> str:
    """'' or 'sim2' or '/sim2/' -> '/' or '/sim2' (InputError for a name ROS would refuse)."""
    ns = "/" + text.strip("/") if text.strip("/") else "/"
    parts = [p for p in ns.split("/") if p]
    require(all(p.replace("_", "a").isalnum() and not p[0].isdigit() for p in parts),
            f"--namespace {text!r}: each part must be letters, digits and '_' and not start with a digit")
    return ns


class Plan:
    """Everything decided before a node starts: scenario, nodes and their ROS names, files."""

    def __init__(self, args: argparse.Namespace):
        self.manifest_path = Path(args.manifest).resolve() if args.manifest else None
        self.manifest = graph_manifest.load(self.manifest_path)
        path = resolve_scenario(args.scenario)
        self.scenario: Scenario = load_scenario(path, self.manifest.tables(), args.overrides, args.duration)
        self.namespace = normalise_namespace(args.namespace)
        self.bag: Path | None = None
        if not args.no_record:
            stamp = dt.datetime.now().strftime("%Y%m%d-%H%M%S")
            self.bag = Path(args.bag or Path("bags") / f"{self.scenario.name}-{stamp}").resolve()
            require(not self.bag.exists(), f"bag path {self.bag} already exists; choose another --bag")
        self.nodes = [n.name for n in self.manifest.active_nodes(self.scenario.rates, record=self.bag is not None)]
        self.ros_names = {n: n for n in self.nodes}
        for text in args.renames:
            node, sep, name = text.partition("=")
            require(bool(sep) and node in self.ros_names, f"--node-name expects NODE=NAME with NODE one of "
                    f"{', '.join(self.nodes)}, got {text!r}")
            require(name.replace("_", "a").isalnum() and not name[0].isdigit(),
                    f"--node-name {text!r}: NAME must be letters, digits and '_'")
            self.ros_names[node] = name
        require(len(set(self.ros_names.values())) == len(self.nodes), "--node-name gives two nodes the same name")
        self.compression = args.bag_compression
        require(math.isfinite(args.progress_every) and args.progress_every >= 0,
                f"--progress-every must be >= 0 s (0: no progress lines), got {args.progress_every:g}")
        self.progress_every_s = args.progress_every or math.inf
        self.composed = args.composed
        self.foxglove = (args.foxglove_host, args.foxglove_port) if args.foxglove else None
        if self.foxglove is not None:
            from wavedriver_sim.graph.foxglove import check_port_free
            check_port_free(*self.foxglove)

    def fqn(self, node: str) -> str:
        return f"{self.namespace.rstrip('/')}/{self.ros_names[node]}"

    def param_file(self) -> dict:
        """The ROS 2 parameter file of the run: one section per node, keyed by its fully qualified name."""
        sc = self.scenario
        out = {}
        for node in self.nodes:
            values = dict(sc.nodes[node], use_sim_time=True)
            if self.manifest_path is not None:
                values["graph_manifest"] = str(self.manifest_path)
            out[self.fqn(node)] = {"ros__parameters": values}
        out[self.fqn("telescope")]["ros__parameters"]["scenario_name"] = sc.name
        if self.bag is not None:
            from wavedriver_sim.bag.recorder import resolve_topics

            rec = out[self.fqn("recorder")]["ros__parameters"]
            rec["bag_path"] = str(self.bag)
            rec["compression"] = self.compression
            topics = resolve_topics(self.manifest, sc.rates, list(rec["topics"]), sc.nodes)
            rec["topics"] = [t.name for t in topics if t.when.holds(sc.rates, sc.nodes)]
            for section in out.values():
                section["ros__parameters"]["recorded_topics"] = list(rec["topics"])
        return out

    def foxglove_argv(self) -> list[str]:
        """The foxglove_bridge process: every topic of the run, live on the WebSocket."""
        sc = self.scenario
        topics = [f"{t.name}:{t.msgtype}" for t in self.manifest.active_topics(sc.rates, sc.nodes)]
        host, port = self.foxglove
        return [executable("wavedriver_sim", "foxglove_bridge"), "--ros-args", "-p", f"topics:={topics!r}",
                "-p", f"host:={host}", "-p", f"port:={port}", "-p", "use_sim_time:=true", *self.ros_args()]

    def ros_args(self) -> list[str]:
        """Remaps every process gets: namespace, the namespaced clock, node names."""
        args = []
        if self.namespace != "/":
            args += ["-r", f"__ns:={self.namespace}", "-r", f"/clock:={self.namespace}/clock"]
        for node, name in self.ros_names.items():
            if name != node:
                args += ["-r", f"{node}:__node:={name}"]
        return args


# One place for every launch on this machine, whatever TMPDIR each has (a sweep's points set their own).
DOMAIN_LOCK_DIR = Path("/tmp/wavedriver-domain-locks")


def _lock(domain: int, namespace: str):
    """Exclusive, non-blocking lock of (``domain``, ``namespace``) among wavedriver launches; None if taken."""
    tag = hashlib.sha1(namespace.encode()).hexdigest()[:8]
    DOMAIN_LOCK_DIR.mkdir(mode=0o1777, exist_ok=True)
    handle = open(DOMAIN_LOCK_DIR / f"wavedriver-domain-{domain}-{tag}.lock", "w")
    try:
        fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        handle.close()
        return None
    return handle


def claim_domain_id(namespace: str = "/"):
    """A ROS_DOMAIN_ID where no other ``wavedriver launch`` on this machine runs this namespace, and its lock.

    Two graphs in one namespace of one domain would answer each other's frames.  An explicit
    ROS_DOMAIN_ID is used if no other launch holds it for the namespace (else a clear error);
    otherwise the first free id in 1..99 is taken (tests use 100 and up).  The lock (flock on a
    file in DOMAIN_LOCK_DIR) lives as long as the returned handle, i.e. the run.
    """
    if "ROS_DOMAIN_ID" in os.environ:
        domain = int(os.environ["ROS_DOMAIN_ID"])
        handle = _lock(domain, namespace)
        require(handle is not None, f"ROS_DOMAIN_ID={domain} namespace {namespace} is in use by another wavedriver "
                "launch on this machine; unset ROS_DOMAIN_ID to get a free domain, or use another --namespace")
        return domain, handle
    for domain in range(1, 100):
        handle = _lock(domain, namespace)
        if handle is not None:
            return domain, handle
    raise InputError("no free ROS_DOMAIN_ID in 1..99 (99 runs at once?); set ROS_DOMAIN_ID explicitly")


def child_env(domain_id: int) -> dict[str, str]:
    env = dds_env.apply_defaults(dict(os.environ))
    env["ROS_DOMAIN_ID"] = str(domain_id)
    env.setdefault("PYTHONUNBUFFERED", "1")
    # Many small node processes on few cores: threaded BLAS only adds contention.
    for var in BLAS_THREAD_VARS:
        env.setdefault(var, "1")
    return env


def executable(package: str, name: str) -> str:
    from ament_index_python.packages import get_package_prefix
    exe = Path(get_package_prefix(package)) / "lib" / package / name
    require(exe.is_file() and os.access(exe, os.X_OK), f"node executable {exe} missing: run 'make' to build")
    return str(exe)


class NodeDied(RuntimeError):
    def __init__(self, name: str, code: int):
        super().__init__(f"node '{name}' exited with code {code}")
        self.name = name


def _die_with_launcher() -> None:
    """In a node process (Linux): SIGTERM when the launcher dies, so no orphan graph lingers on its domain."""
    import ctypes

    pr_set_pdeathsig = 1
    ctypes.CDLL(None, use_errno=True).prctl(pr_set_pdeathsig, signal.SIGTERM)


SCHED_BATCH: int | None = getattr(os, "SCHED_BATCH", None)  # Linux only


def _batch_child() -> None:
    """In a node process before exec: SCHED_BATCH for it and every thread it starts (the launcher checks)."""
    _die_with_launcher()
    if SCHED_BATCH is not None:
        try:
            os.sched_setscheduler(0, SCHED_BATCH, os.sched_param(0))
        except OSError:
            pass


_STOP_REQUESTED = threading.Event()


def _stop_requested(signum: int, frame: object) -> None:
    """SIGINT / SIGTERM: KeyboardInterrupt now, and again at the next poll if something swallowed it."""
    _STOP_REQUESTED.set()
    raise KeyboardInterrupt


class Supervisor:
    """Start node processes, watch them, stop them in order."""

    def __init__(self, run_dir: Path, domain_id: int):
        self.run_dir = run_dir
        self.env = child_env(domain_id)
        self.procs: dict[str, subprocess.Popen] = {}
        self.logs: dict[str, Path] = {}
        self.expect_exit = False

    def start(self, name: str, argv: list[str], scheduling: str = "normal") -> None:
        """Start a node process; ``scheduling`` 'batch': under Linux's SCHED_BATCH (manifest ``scheduling``)."""
        log = self.run_dir / f"{name}.log"
        self.logs[name] = log
        batch = scheduling == "batch" and SCHED_BATCH is not None
        with open(log, "wb") as fh:
            proc = subprocess.Popen(argv, stdout=fh, stderr=subprocess.STDOUT, env=self.env, start_new_session=True,
                                    preexec_fn=_batch_child if batch else _die_with_launcher)
        self.procs[name] = proc
        try:
            applied = not batch or os.sched_getscheduler(proc.pid) == SCHED_BATCH
        except OSError:  # exited already: poll() reports it
            applied = True
        if not applied:
            print(f"[launch] warning: {name} runs under the default scheduling policy, not SCHED_BATCH "
                  "(the kernel refused it)", file=sys.stderr)

    def poll(self) -> None:
        """NodeDied naming the first process that exited while the graph still needs it; KeyboardInterrupt
        if a stop was requested (an interrupt raised inside an rclpy callback can be lost)."""
        if _STOP_REQUESTED.is_set():
            raise KeyboardInterrupt
        if self.expect_exit:
            return
        for name, proc in self.procs.items():
            code = proc.poll()
            if code is not None:
                raise NodeDied(name, code)

    def tail(self, name: str, lines: int = 15) -> str:
        text = log_tail(self.logs[name]).splitlines()
        return "\n".join("    " + line for line in text[-lines:])

    def wait_exit(self, timeout_s: float) -> list[str]:
        """Wait for every process to exit by itself; the names of those still running."""
        deadline = time.monotonic() + timeout_s
        for proc in self.procs.values():
            try:
                proc.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                pass
        return [n for n, p in self.procs.items() if p.poll() is None]

    def stop(self, names: list[str]) -> None:
        """SIGINT the named processes, wait, then SIGKILL stragglers."""
        for name in names:
            proc = self.procs.get(name)
            if proc is not None and proc.poll() is None:
                proc.send_signal(signal.SIGINT)
        deadline = time.monotonic() + STOP_GRACE_S
        for name in names:
            proc = self.procs.get(name)
            if proc is None:
                continue
            try:
                proc.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                print(f"[launch] {name} did not stop within {STOP_GRACE_S:g} s: killed", file=sys.stderr)
                proc.kill()
                proc.wait()

    def stop_graph(self, names: list[str]) -> None:
        """Stop ``names``, the recorder last: it is signalled once the others have exited, so the bag it
        closes holds every message they published."""
        self.stop([n for n in names if n != "recorder"])
        self.stop([n for n in names if n == "recorder"])


def log_tail(log: Path, max_bytes: int = 16384) -> str:
    """The last ``max_bytes`` of a node log (it grows all run long), "" if it cannot be read."""
    try:
        with log.open("rb") as f:
            f.seek(max(0, f.seek(0, os.SEEK_END) - max_bytes))
            return f.read().decode(errors="replace")
    except OSError:
        return ""


def progress_line(status, t0: float) -> str:
    if status is None or status.n_frames == 0:
        done = "starting up"
    else:
        rate = status.n_frames / status.duration
        done = (f"frame {status.frame} of {status.n_frames} ({status.frame / rate:.0f} of {status.duration:g} s "
                "simulated)")
    return f"[launch] running: {done}, {time.monotonic() - t0:.0f} s wall"


def start_manager(plan: Plan, sup: Supervisor):
    """rclpy and the launcher's lifecycle manager node."""
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    from wavedriver_sim.graph.launch.manager import LifecycleManager

    rclpy.init(args=[], signal_handler_options=SignalHandlerOptions.NO)  # Ctrl-C is the launcher's to handle
    return LifecycleManager([plan.fqn(n) for n in plan.nodes], plan.namespace, poll=sup.poll)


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
        required = [plan.fqn(n) for n in ("recorder", "telescope") if n in plan.nodes]
        mgr.wait_complete(required, plan.fqn("telescope"),
                          lambda s: print(progress_line(s, t0), file=sys.stderr), plan.progress_every_s)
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
    run_dir = Path(tempfile.mkdtemp(prefix="wavedriver-run-"))
    params_file = run_dir / "params.yaml"
    params_file.write_text(yaml.dump(plan.param_file(), Dumper=ParamFileDumper, sort_keys=False))
    if plan.bag is not None:
        plan.bag.parent.mkdir(parents=True, exist_ok=True)
    domain_id, _domain_lock = claim_domain_id(plan.namespace)  # held until this process exits
    os.environ["ROS_DOMAIN_ID"] = str(domain_id)  # the lifecycle manager's own node
    dds_env.apply_defaults(os.environ)
    sc = plan.scenario
    print(f"[launch] ROS_DOMAIN_ID {domain_id}, namespace {plan.namespace}; scenario {sc.name}: "
          f"{sc.shared['duration_s']:g} s simulated, base rate {sc.rates.base_rate_hz:g} Hz, nodes "
          f"{', '.join(plan.ros_names[n] for n in plan.nodes)}{' (composed)' if plan.composed else ''}; "
          f"logs in {run_dir}", file=sys.stderr)
    sup = Supervisor(run_dir, domain_id)
    # SIGINT even when started ignoring it (a background job of a non-interactive shell): the node
    # processes then start with the default disposition, so they too stop on the launcher's SIGINT
    signal.signal(signal.SIGTERM, _stop_requested)
    signal.signal(signal.SIGINT, _stop_requested)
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
                sup.stop_graph(left)
        except KeyboardInterrupt:
            print("[launch] interrupted: stopping the graph (the bag is closed last)", file=sys.stderr)
            sup.expect_exit = True
            names = list(sup.procs)
            sup.stop_graph(names)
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
