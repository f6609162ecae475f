"""The plan of a ``wavedriver launch``: everything decided before a node starts.

Scenario and parameters (validated against every node's table), the nodes of the manifest that run and
their ROS names, the namespace, the bag path, the ROS 2 parameter file, and a ROS domain of this run's
own on this machine.
"""
from __future__ import annotations

import argparse
import datetime as dt
import fcntl
import hashlib
import math
import os
import re
from pathlib import Path

import yaml

from wavedriver_sim.errors import InputError, require
from wavedriver_sim.graph import dds_env
from wavedriver_sim.graph import manifest as graph_manifest
from wavedriver_sim.graph.scenario import Scenario, load_scenario
from wavedriver_sim.graph.share import share_path

BLAS_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


PROGRESS_EVERY_S = 5.0


class ParamFileDumper(yaml.SafeDumper):
    """YAML without anchors and aliases (rcl's parameter-file parser refuses them): a value object
    shared by several nodes' sections, such as a default list, is written out in each."""

    def ignore_aliases(self, data) -> bool:
        return True


def _regex(text: str, option: str) -> re.Pattern:
    """``text`` compiled (Python re, searched in full topic names); InputError naming the option and the problem."""
    try:
        return re.compile(text)
    except re.error as exc:
        raise InputError(f"{option} {text!r} is not a valid regular expression: {exc}") from None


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
            folder = next((p for p in self.bag.parents if p.exists()), None)  # the nearest that exists
            require(folder is None or folder.is_dir(),
                    f"bag path {self.bag}: {folder} is not a folder; choose another --bag")
        self.nodes = [n.name for n in self.manifest.active_nodes(self.scenario.rates, record=self.bag is not None)]
        self.clock = self.manifest.role("clock").name        # owns the frames: activated last, reports COMPLETE
        self.recorder = self.manifest.role("recorder").name  # writes the bag: stopped last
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
        self.bag_topics = [_regex(r, "--bag-topics") for r in getattr(args, "bag_topics", [])]
        self.bag_exclude = [_regex(r, "--bag-exclude") for r in getattr(args, "bag_exclude", [])]
        self.notes: list[str] = []  # printed by the launcher before it starts the graph
        self.recorded: list[str] = self._recorded() if self.bag is not None else []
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
        out[self.fqn(self.clock)]["ros__parameters"]["scenario_name"] = sc.name
        if self.bag is not None:
            rec = out[self.fqn(self.recorder)]["ros__parameters"]
            rec["bag_path"] = str(self.bag)
            rec["compression"] = self.compression
            rec["topics"] = list(self.recorded)
            for section in out.values():
                section["ros__parameters"]["recorded_topics"] = list(rec["topics"])
        return out

    def full_name(self, topic: str) -> str:
        """A manifest topic's name as the bag holds it: under the run's namespace, absolute."""
        return f"{self.namespace.rstrip('/')}/{topic}"

    def _recorded(self) -> list[str]:
        """The manifest topics the recorder subscribes to: recorder.topics (default: the recorded-by-default ones),
        or with --bag-topics the run's topics matching one of those regexes, less those matching a --bag-exclude;
        InputError naming a regex that selects nothing (a typo records nothing), or an empty bag."""
        sc = self.scenario
        listed = list(sc.nodes[self.recorder]["topics"])
        if self.bag_topics:
            require(listed == [graph_manifest.RECORD_AUTO], "give the topics to record either as --bag-topics "
                    f"regexes or as recorder.topics ({listed}), not both")
            running = [t for t in self.manifest.active_topics(sc.rates, sc.nodes) if t.when.holds(sc.rates, sc.nodes)]
            for regex in self.bag_topics:
                require(any(regex.search(self.full_name(t.name)) for t in running),
                        f"--bag-topics {regex.pattern!r} matches none of the run's topics: "
                        + ", ".join(self.full_name(t.name) for t in running))
            chosen = [t for t in running if any(r.search(self.full_name(t.name)) for r in self.bag_topics)]
        else:
            chosen = [t for t in self.manifest.recording(sc.rates, listed, sc.nodes)
                      if t.when.holds(sc.rates, sc.nodes)]
        for regex in self.bag_exclude:
            if not any(regex.search(self.full_name(t.name)) for t in chosen):
                self.notes.append(f"--bag-exclude {regex.pattern!r} excludes none of the recorded topics")
        kept = [t for t in chosen if not any(r.search(self.full_name(t.name)) for r in self.bag_exclude)]
        if not sc.shared["diagnostics_period_s"]:  # no node reports: nothing to record there
            kept = [t for t in kept if t.role != "diagnostics"]
        require(bool(kept), "no topic left to record (--bag-topics / --bag-exclude); use --no-record to run "
                "without the recorder")
        names = {t.name for t in kept}
        needed = [t.name for t in (self.manifest.role_topic(r) for r in ("scenario", "open_loop", "closed_loop"))
                  if t is not None and t.when.holds(sc.rates, sc.nodes) and t.name not in names]
        if needed:
            self.notes.append(f"the bag will not hold {', '.join(needed)}: 'wavedriver analyze' needs "
                              f"{'it' if len(needed) == 1 else 'them'}")
        return [t.name for t in kept]

    def foxglove_argv(self) -> list[str]:
        """The foxglove_bridge process: every topic of the run, live on the WebSocket."""
        sc = self.scenario
        topics = [f"{t.name}:{t.msgtype}" for t in self.manifest.active_topics(sc.rates, sc.nodes)]
        if self.foxglove is None:
            raise InputError("the run has no --foxglove server")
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
    env = dict(dds_env.apply_defaults(dict(os.environ)))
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

