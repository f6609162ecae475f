"""The graph manifest (config/graph.yaml): which nodes and topics a run has, and how many messages.

Nodes build their publishers and subscriptions from it (QoS from its classes), the recorder its topic
list and expected counts, the telescope the commands it waits for and the corrector each drives, the
launcher and the composed mode their node lists and the roles (which node owns the clock, which one
records), the lifecycle manager its status topic, the analysis its topic table (the manifest recorded in
the bag).  ROS-free: the message types are names.
"""
from __future__ import annotations

import importlib
import os
from collections.abc import Mapping
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

import yaml

from wavedriver_sim.errors import InputError, require
from wavedriver_sim.graph.scenario import Rates, telemetry_every
from wavedriver_sim.graph.share import share_path

EXTERNAL = "external"  # producer of a topic published by a node outside the graph (a user's)
PER = ("base", "m1", "pl", "run", "none")
SCHEDULING = ("normal", "batch")
NODE_ROLES = ("clock", "recorder")  # each held by exactly one node
TOPIC_ROLES = ("clock", "scenario", "status")  # each held by exactly one topic
OPTIONAL_TOPIC_ROLES = ("diagnostics",)  # each held by at most one topic (a manifest without one: no reports)
ANALYSIS_ROLES = ("open_loop", "closed_loop", "m1_error", "ngs_residual", "lgs_measurement", "pl_measurement",
                  "m1_measurement", "hbdm_command", "m1_command")  # at most one topic each
RELIABILITY = ("reliable", "best_effort")
DURABILITY = ("volatile", "transient_local")  # Linux SCHED_OTHER, SCHED_BATCH (separate processes only)
RECORD_AUTO = "auto"  # recorder.topics entry: the recorded-by-default topics of the run
MANIFEST_ENV = "WAVEDRIVER_MANIFEST"  # path of a manifest to use instead of the installed one


@dataclass(frozen=True)
class Condition:
    """``always``, ``wavedriver`` (hbdm_rate_hz > 0) or ``node[param]`` (a node's boolean parameter)."""

    text: str = "always"

    def holds(self, rates: Rates, params: Mapping[str, Mapping[str, Any]]) -> bool:
        if self.text == "always":
            return True
        if self.text == "wavedriver":
            return rates.hbdm
        node, param = self.node_param
        return bool(params.get(node, {}).get(param, False))

    @property
    def node_param(self) -> tuple[str, str]:
        node, _, rest = self.text.partition("[")
        return node, rest.rstrip("]")


@dataclass(frozen=True)
class QosClass:
    """A QoS class of the manifest: reliability, durability and KEEP_LAST depth (rclpy profiles: graph/node.py)."""

    name: str
    reliability: str
    durability: str
    depth: int


@dataclass(frozen=True)
class NodeEntry:
    name: str
    package: str
    executable: str
    module: str
    cls: str
    when: Condition
    scheduling: str = "normal"  # one of SCHEDULING: the Linux policy the launcher starts its process with
    role: str | None = None  # one of NODE_ROLES

    def node_class(self):
        """The node's class (imports its module, and so rclpy)."""
        return getattr(importlib.import_module(self.module), self.cls)

    def table(self):
        """The node's own parameter table (its class's TABLE)."""
        return self.node_class().TABLE


@dataclass(frozen=True)
class TopicEntry:
    name: str                  # relative to the graph's namespace
    msgtype: str               # pkg/msg/Type
    producers: tuple[str, ...]
    consumers: tuple[str, ...]
    per: str
    telemetry: bool            # one message per telemetry window instead of one per frame
    qos: str
    record: bool
    when: Condition
    role: str | None = None     # one of TOPIC_ROLES or ANALYSIS_ROLES
    applies: str | None = None  # the telescope corrector a command topic drives


@dataclass(frozen=True)
class Manifest:
    path: Path
    nodes: tuple[NodeEntry, ...]
    topics: tuple[TopicEntry, ...]
    qos: dict[str, QosClass]
    text: str = ""  # the YAML it was read from (the recorder keeps it in the bag)

    def role(self, role: str) -> NodeEntry:
        """The node holding ``role`` (one of NODE_ROLES)."""
        return next(n for n in self.nodes if n.role == role)

    def role_topic(self, role: str) -> TopicEntry | None:
        """The topic holding ``role`` (TOPIC_ROLES: always one; OPTIONAL_TOPIC_ROLES and ANALYSIS_ROLES: None if the
        graph has none)."""
        return next((t for t in self.topics if t.role == role), None)

    def status_topic(self) -> TopicEntry:
        topic = self.role_topic("status")
        assert topic is not None  # checked when the manifest is read
        return topic

    def node(self, name: str) -> NodeEntry:
        for n in self.nodes:
            if n.name == name:
                return n
        raise InputError(f"no node {name!r} in the graph manifest {self.path}; nodes: "
                         f"{', '.join(n.name for n in self.nodes)}")

    def topic(self, name: str) -> TopicEntry:
        for t in self.topics:
            if t.name == name:
                return t
        raise KeyError(f"no topic {name!r} in the graph manifest {self.path}")

    def tables(self) -> dict[str, Any]:
        """Node name -> its parameter table (imports every node module)."""
        return {n.name: n.table() for n in self.nodes}

    def active_nodes(self, rates: Rates, record: bool = True) -> list[NodeEntry]:
        """Nodes a run starts, in activation order (the manifest's); without the recorder unless ``record``."""
        return [n for n in self.nodes if n.when.holds(rates, {}) and (record or n.role != "recorder")]

    def active_topics(self, rates: Rates, params: Mapping[str, Mapping[str, Any]]) -> list[TopicEntry]:
        running = {n.name for n in self.active_nodes(rates)} | {EXTERNAL}
        return [t for t in self.topics if t.when.holds(rates, params) and set(t.producers) & running]

    def consumed_by(self, node: str, rates: Rates, params) -> list[TopicEntry]:
        return [t for t in self.active_topics(rates, params) if node in t.consumers]

    def recorded(self, rates: Rates, params) -> list[TopicEntry]:
        """Topics the recorder writes by default."""
        return [t for t in self.active_topics(rates, params) if t.record]

    def recording(self, rates: Rates, entries: list[str], params=None) -> list[TopicEntry]:
        """Manifest topics for the recorder's ``topics`` entries (RECORD_AUTO: the recorded-by-default ones)."""
        chosen: list[TopicEntry] = []
        for entry in entries:
            if entry == RECORD_AUTO:
                chosen += [t for t in self.recorded(rates, params or {}) if t not in chosen]
                continue
            try:
                topic = self.topic(str(entry).lstrip("/"))
            except KeyError:
                known = ", ".join(t.name for t in self.topics)
                raise InputError(f"recorder.topics: {entry!r} is not a manifest topic; known: {known}") from None
            require(topic not in chosen, f"recorder.topics lists {entry} twice")
            chosen.append(topic)
        return chosen

    def consumers_running(self, topic: TopicEntry, rates: Rates) -> list[str]:
        """The topic's consumers that run with these rates (its publisher waits for them)."""
        running = {n.name for n in self.active_nodes(rates)}
        return [n for n in topic.consumers if n in running]


def expected_count(topic: TopicEntry, n_frames: int, rates: Rates, shared: Mapping[str, Any]) -> int | None:
    """Messages of ``topic`` in a complete run of ``n_frames`` base frames (None: no fixed count)."""
    if topic.per == "none":
        return None
    if topic.per == "run":
        return 1
    ratio = {"base": 1, "m1": rates.m1_ratio, "pl": rates.pl_ratio}[topic.per]
    frames = n_frames // ratio
    if topic.telemetry:
        loop_rate = rates.base_rate_hz / ratio
        frames //= telemetry_every(loop_rate, shared)
    return frames


def _condition(text: Any, where: str) -> Condition:
    text = "always" if text is None else str(text)
    if text not in ("always", "wavedriver"):
        node, sep, rest = text.partition("[")
        require(bool(node and sep and rest.endswith("]") and len(rest) > 1),
                f"{where}: condition {text!r} must be always, wavedriver or node[param]")
    return Condition(text)


def _qos_classes(raw: Any, path: Path) -> dict[str, QosClass]:
    where = f"graph manifest {path}: qos"
    require(isinstance(raw, dict) and raw, f"{where}: needs a mapping of QoS classes")
    out = {}
    for name, body in raw.items():
        require(isinstance(body, dict), f"{where}.{name}: expected a mapping")
        rel, dur, depth = body.get("reliability"), body.get("durability"), body.get("depth")
        require(rel in RELIABILITY, f"{where}.{name}: reliability must be one of {', '.join(RELIABILITY)}, got {rel!r}")
        require(dur in DURABILITY, f"{where}.{name}: durability must be one of {', '.join(DURABILITY)}, got {dur!r}")
        require(isinstance(depth, int) and not isinstance(depth, bool) and depth >= 1,
                f"{where}.{name}: depth must be an integer >= 1, got {depth!r}")
        out[str(name)] = QosClass(str(name), str(rel), str(dur), int(depth))
    return out


def _roles(items, allowed: tuple[str, ...], required: tuple[str, ...], what: str, path: Path) -> None:
    for item in items:
        require(item.role is None or item.role in allowed,
                f"graph manifest {path}: {what} {item.name}: role {item.role!r} is not one of {', '.join(allowed)}")
    for role in allowed:
        holders = sorted(i.name for i in items if i.role == role)
        require(len(holders) <= 1, f"graph manifest {path}: role {role} is held by {', '.join(holders)}; one only")
        require(holders or role not in required, f"graph manifest {path}: no {what} has role {role}")


def parse(text: str, path: Path) -> Manifest:
    """A manifest from its YAML ``text`` (``path``: named in the errors); InputError naming what is wrong."""
    from wavedriver_sim.physics.telescope_model import CORRECTORS

    try:
        raw = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise InputError(f"graph manifest {path}: cannot read it: {exc}") from exc
    require(isinstance(raw, dict) and isinstance(raw.get("nodes"), dict) and isinstance(raw.get("topics"), dict),
            f"graph manifest {path}: needs 'nodes' and 'topics' mappings")
    qos_classes = _qos_classes(raw.get("qos"), path)
    nodes = []
    for name, body in raw["nodes"].items():
        where = f"graph manifest {path}: node {name}"
        require(isinstance(body, dict), f"{where}: expected a mapping")
        missing = sorted({"package", "executable", "module", "class"} - set(body))
        require(not missing, f"{where}: missing {', '.join(missing)}")
        scheduling = str(body.get("scheduling", "normal"))
        require(scheduling in SCHEDULING, f"{where}: scheduling {scheduling!r} is not one of {', '.join(SCHEDULING)}")
        nodes.append(NodeEntry(name, body["package"], body["executable"], body["module"], body["class"],
                               _condition(body.get("when"), where), scheduling, body.get("role")))
    names = {n.name for n in nodes}
    topics = []
    for name, body in raw["topics"].items():
        where = f"graph manifest {path}: topic {name}"
        require(isinstance(body, dict) and "type" in body and "producer" in body, f"{where}: needs type and producer")
        require(not str(name).startswith("/"), f"{where}: names are relative to the graph's namespace (no leading /)")
        msgtype = str(body["type"])
        require(msgtype.count("/") == 2, f"{where}: type {msgtype!r} must be pkg/msg/Type")
        producers = tuple(body["producer"] if isinstance(body["producer"], list) else [body["producer"]])
        consumers = tuple(str(n) for n in body.get("consumers", []) or [])
        unknown = sorted((set(producers) - {EXTERNAL} | set(consumers)) - names)
        require(not unknown, f"{where}: unknown node(s) {', '.join(unknown)}")
        per = str(body.get("per", "base"))
        require(per in PER, f"{where}: per must be one of {', '.join(PER)}, got {per!r}")
        every = body.get("every")
        require(every in (None, "telemetry"), f"{where}: every must be 'telemetry' if given, got {every!r}")
        qos = str(body.get("qos", "lockstep"))
        require(qos in qos_classes, f"{where}: qos must be one of {', '.join(qos_classes)}, got {qos!r}")
        applies = body.get("applies")
        require(applies is None or applies in CORRECTORS,
                f"{where}: applies must be one of the telescope's correctors {', '.join(CORRECTORS)}, got {applies!r}")
        topics.append(TopicEntry(str(name), msgtype, producers, consumers, per, every == "telemetry", qos,
                                 bool(body.get("record", True)), _condition(body.get("when"), where),
                                 body.get("role"), applies))
    _roles(nodes, NODE_ROLES, NODE_ROLES, "node", path)
    _roles(topics, TOPIC_ROLES + OPTIONAL_TOPIC_ROLES + ANALYSIS_ROLES, TOPIC_ROLES, "topic", path)
    clock = next(n.name for n in nodes if n.role == "clock")
    for topic in topics:
        if clock in topic.consumers:
            require(topic.applies is not None, f"graph manifest {path}: topic {topic.name} feeds the clock node "
                    f"{clock}, so it is a command: give the corrector it drives (applies: one of "
                    f"{', '.join(CORRECTORS)})")
        else:
            require(topic.applies is None, f"graph manifest {path}: topic {topic.name} has 'applies' but does not "
                    f"feed the clock node {clock}")
    return Manifest(path, tuple(nodes), tuple(topics), qos_classes, text)


def _load(path: Path) -> Manifest:
    try:
        text = path.read_text()
    except OSError as exc:
        raise InputError(f"graph manifest {path}: cannot read it: {exc}") from exc
    return parse(text, path)


def default_path() -> Path:
    """$WAVEDRIVER_MANIFEST, else the installed share/wavedriver_sim/config/graph.yaml, else the source tree's."""
    if os.environ.get(MANIFEST_ENV):
        return Path(os.environ[MANIFEST_ENV])
    return share_path("config", "graph.yaml")


@lru_cache(maxsize=8)
def _cached(path: str) -> Manifest:
    return _load(Path(path))


def load(path: Path | str | None = None) -> Manifest:
    """The graph manifest at ``path`` (default: :func:`default_path`)."""
    path = Path(path) if path is not None else default_path()
    require(path.is_file(), f"graph manifest not found: {path}")
    return _cached(str(path.resolve()))
