"""``wavedriver launch``: validate a scenario, start the node graph, supervise it, keep the bag.

Every node runs as its own process (the installed ament executables, as ``ros2 run`` would
start them) or, with ``--composed``, all in one process on one executor.  The supervisor
starts the recorder first and the telescope last, forwards Ctrl-C, and stops the graph with a
message naming the node when one dies; the recorder is always stopped last so the bag closes.
"""
from __future__ import annotations

import argparse
import datetime as dt
import fcntl
import os
import re
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

from wavedriver_sim.errors import InputError, require
from wavedriver_sim.graph import active_nodes, tables
from wavedriver_sim.scenario import Scenario, load_scenario

STOP_GRACE_S = 10.0


def scenario_dir() -> Path:
    """Installed scenarios (share/wavedriver_sim/scenarios), else the source tree's."""
    try:
        from ament_index_python.packages import get_package_share_directory
        return Path(get_package_share_directory("wavedriver_sim")) / "scenarios"
    except Exception:  # not built: running from a source checkout
        return Path(__file__).resolve().parents[1] / "scenarios"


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
    parser.add_argument("scenario", nargs="?", help="scenario YAML file or installed name (default: default)")
    parser.add_argument("--duration", type=float, help="simulated seconds (overrides the scenario's duration_s)")
    parser.add_argument("--bag", type=Path, help="bag directory to write (default: bags/<scenario>-<time>)")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="NODE.PARAM=VALUE",
                        help="override one parameter (node '/**' for shared ones); repeatable")
    parser.add_argument("--composed", action="store_true", help="run every node in one process, one executor")
    parser.add_argument("--no-record", action="store_true", help="do not start the recorder")


def prepare(args: argparse.Namespace) -> tuple[Scenario, Path | None, Path]:
    """Validate everything before any node starts: scenario values, bag path."""
    path = resolve_scenario(args.scenario)
    scenario = load_scenario(path, tables(), args.overrides, args.duration)
    bag = None
    if not args.no_record:
        stamp = dt.datetime.now().strftime("%Y%m%d-%H%M%S")
        bag = args.bag or Path("bags") / f"{scenario.name}-{stamp}"
        require(not bag.exists(), f"bag path {bag} already exists; choose another --bag")
    names = [n.name for n in active_nodes(scenario.rates, record=bag is not None)]
    params = scenario.as_param_file()
    params = {n: params[n] for n in names}
    params["telescope"]["ros__parameters"]["required_nodes"] = [n for n in names if n != "telescope"]
    if bag is not None:
        bag.parent.mkdir(parents=True, exist_ok=True)
        rec = params["recorder"]["ros__parameters"]
        rec["bag_path"] = str(bag.resolve())
        if scenario.rates.hbdm and scenario.nodes["lgs_wfs"]["publish_image"]:
            from wavedriver_sim.nodes.recorder import default_topics
            rec["topics"] = default_topics(True) + ["/lgs_wfs/image:sensor_msgs/msg/Image"]
    run_dir = Path(tempfile.mkdtemp(prefix="wavedriver-run-"))
    (run_dir / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    return scenario, bag, run_dir


DOMAIN_LOCK_DIR = Path(tempfile.gettempdir())


def _lock(domain: int):
    """Exclusive, non-blocking lock of ``domain`` among wavedriver launches; None if taken."""
    handle = open(DOMAIN_LOCK_DIR / f"wavedriver-domain-{domain}.lock", "w")
    try:
        fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        handle.close()
        return None
    return handle


def claim_domain_id():
    """A ROS_DOMAIN_ID no other ``wavedriver launch`` on this machine is using, and its lock.

    Two graphs on one domain would answer each other's frames.  An explicit ROS_DOMAIN_ID in
    the environment is used if no other launch holds it (else a clear error); otherwise the
    first free id in 1..99 is taken (tests use 100 and up).  The lock (flock on a file in the
    temp dir) lives as long as the returned handle, i.e. the run.
    """
    if "ROS_DOMAIN_ID" in os.environ:
        domain = int(os.environ["ROS_DOMAIN_ID"])
        handle = _lock(domain)
        require(handle is not None, f"ROS_DOMAIN_ID={domain} is in use by another wavedriver launch on this "
                "machine; unset ROS_DOMAIN_ID to get a free one")
        return domain, handle
    for domain in range(1, 100):
        handle = _lock(domain)
        if handle is not None:
            return domain, handle
    raise InputError("no free ROS_DOMAIN_ID in 1..99 (99 runs at once?); set ROS_DOMAIN_ID explicitly")


def child_env(domain_id: int) -> dict[str, str]:
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(domain_id)
    env.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    env.setdefault("PYTHONUNBUFFERED", "1")
    # Many small node processes on few cores: threaded BLAS only adds contention.
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        env.setdefault(var, "1")
    return env


def executable(package: str, name: str) -> str:
    from ament_index_python.packages import get_package_prefix
    exe = Path(get_package_prefix(package)) / "lib" / package / name
    require(exe.is_file() and os.access(exe, os.X_OK), f"node executable {exe} missing: run 'make' to build")
    return str(exe)


class Supervisor:
    """Start node processes, watch them, stop them in order."""

    def __init__(self, run_dir: Path, domain_id: int):
        self.run_dir = run_dir
        self.env = child_env(domain_id)
        self.procs: dict[str, subprocess.Popen] = {}
        self.logs: dict[str, Path] = {}

    def start(self, name: str, argv: list[str]) -> None:
        log = self.run_dir / f"{name}.log"
        self.logs[name] = log
        with open(log, "wb") as fh:
            self.procs[name] = subprocess.Popen(argv, stdout=fh, stderr=subprocess.STDOUT, env=self.env,
                                                start_new_session=True)

    def tail(self, name: str, lines: int = 15) -> str:
        text = log_tail(self.logs[name]).splitlines()
        return "\n".join("    " + line for line in text[-lines:])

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


PROGRESS = re.compile(r"progress: (frame \d+ of \d+ \([^)]*\))")


def log_tail(log: Path, max_bytes: int = 16384) -> str:
    """The last ``max_bytes`` of a node log (it grows all run long), "" if it cannot be read."""
    try:
        with log.open("rb") as f:
            f.seek(max(0, f.seek(0, os.SEEK_END) - max_bytes))
            return f.read().decode(errors="replace")
    except OSError:
        return ""


def latest_progress(log: Path) -> str | None:
    """The telescope's latest "progress:" note in a node log ("frame k of n (...)"), if any."""
    found = PROGRESS.findall(log_tail(log))
    return found[-1] if found else None


def supervise(sup: Supervisor, order: list[str], main_name: str, progress_every_s: float = 5.0) -> int:
    """Wait for ``main_name`` (telescope or the composed process) to finish; stop the rest."""
    rest = [n for n in order if n not in ("recorder", main_name)]
    recorder = [n for n in order if n == "recorder"]
    t0 = time.monotonic()
    next_note = t0 + progress_every_s
    try:
        while True:
            for name in order:
                code = sup.procs[name].poll()
                if code is None or (code == 0 and name == "recorder"):
                    continue  # the recorder exits by itself once the bag is complete
                if name == main_name and code == 0:
                    if recorder:
                        try:
                            sup.procs["recorder"].wait(timeout=30)
                        except subprocess.TimeoutExpired:
                            print("[launch] recorder did not finish writing within 30 s", file=sys.stderr)
                    sup.stop(rest + recorder)
                    return 0
                print(f"[launch] node '{name}' exited with code {code}; stopping the graph.\n"
                      f"[launch] last lines of {sup.logs[name]}:\n{sup.tail(name)}", file=sys.stderr)
                sup.stop([n for n in order if n != name and n not in recorder] + recorder)
                return 1
            if time.monotonic() > next_note:
                done = latest_progress(sup.logs[main_name])
                print(f"[launch] running: {done or 'starting up'}, {time.monotonic() - t0:.0f} s wall",
                      file=sys.stderr)
                next_note += progress_every_s
            time.sleep(0.05)
    except KeyboardInterrupt:
        print("[launch] interrupted: stopping the graph (the bag is closed last)", file=sys.stderr)
        sup.stop([main_name] + rest + recorder)
        return 130


def run(args: argparse.Namespace) -> int:
    scenario, bag, run_dir = prepare(args)
    params_file = str(run_dir / "params.yaml")
    specs = active_nodes(scenario.rates, record=bag is not None)
    domain_id, _domain_lock = claim_domain_id()  # held until this process exits
    print(f"[launch] scenario {scenario.name}: {scenario.shared['duration_s']:g} s simulated, "
          f"base rate {scenario.rates.base_rate_hz:g} Hz, nodes {', '.join(s.name for s in specs)}"
          f"{' (composed)' if args.composed else ''}, ROS_DOMAIN_ID {domain_id}; logs in {run_dir}",
          file=sys.stderr)
    sup = Supervisor(run_dir, domain_id)
    signal.signal(signal.SIGTERM, lambda *_: (_ for _ in ()).throw(KeyboardInterrupt()))
    t0 = time.monotonic()
    if args.composed:
        sup.start("composed", [sys.executable, "-m", "wavedriver_sim.composed", params_file,
                               ",".join(s.name for s in specs)])
        code = supervise(sup, ["composed"], "composed")
    else:
        for spec in specs:
            sup.start(spec.name, [executable(spec.package, spec.executable), "--ros-args",
                                  "--params-file", params_file])
        code = supervise(sup, [s.name for s in specs], "telescope")
    wall = time.monotonic() - t0
    sim = scenario.shared["duration_s"]
    if code == 0:
        print(f"[launch] done: {sim:g} s simulated in {wall:.1f} s wall "
              f"(real-time factor {sim / wall:.1f}x)", file=sys.stderr)
    if bag is not None and bag.exists():
        print(f"[launch] bag: {bag}", file=sys.stderr)
        print(str(bag))
    return code
