"""Scenarios: ROS 2 parameter-file YAML, shared parameters, validation before any node starts.

A scenario file has a ``/**`` section (parameters every node reads: rates, latency, duration,
seed) and one section per node name.  ``load_scenario`` merges them, applies ``--set
node.param=value`` overrides and validates every value against the node's declared table, so
a bad value is refused with its name and range and nothing is started.
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

from wavedriver_sim.errors import InputError, require
from wavedriver_sim.graph.params import Param, validate
from wavedriver_sim.physics.telescope_model import run_frames

SEGMENT_MODES = {"eac1": 111, "eac3": 102}  # piston/tip/tilt per segment: 37 hexagons, 34 keystones
# The LGS spacecraft publishes up to an M1 frame (+ lookahead_frames <= 400) of states ahead of the
# telescope; bounded so that its writer's unacknowledged history stays small.
MAX_M1_RATIO = 500

SHARED = (
    Param("duration_s", 600.0, "simulated run length, s", 0.1, 86400.0),
    Param("seed", 1, "seed of every random stream of the run (each node derives its own)", 0, 2**31 - 1),
    Param("subframes", 10, "physics subframes per base frame (temporal aliasing is modelled)", 1, 100),
    Param("tau_s", 1.5e-3, "loop latency from the end of a frame to the command taking effect, s", 0.0, 1.0),
    Param("hbdm_rate_hz", 100.0, "WaveDriver LGS WFS / high-bandwidth DM frame rate, Hz; 0 = no WaveDriver",
          0.0, 5000.0),
    Param("m1_rate_hz", 10.0, "M1 laser-metrology loop frame rate, Hz", 0.01, 1000.0),
    Param("pl_rate_hz", 1.0, "photonic-lantern NGS WFS frame rate, Hz", 0.001, 1000.0),
    Param("telemetry_rate_hz", 10.0, "loop telemetry rate, Hz (each message summarises the loop frames since "
          "the last; one per frame for a slower loop)", 1e-3, 5000.0),
    Param("pupil", "eac1", "telescope pupil (sets the segment modes)", choices=tuple(SEGMENT_MODES)),
    Param("hbdm_stroke_pm", 0.0, "HBDM range per segment mode, pm: the telescope stops the mirror there and the HBDM "
          "loop clamps its command (anti-windup); 0 = unlimited", 0.0, 1e9),
    Param("wall_timeout_s", 10.0, "wall-clock time the lockstep waits for a command before declaring a stall, s",
          0.5, 3600.0),
    Param("startup_timeout_s", 900.0, "wall-clock time allowed for a node to configure (a cold photonic-lantern "
          "cache runs the beam propagation first) and to see its endpoints matched, s", 1.0, 86400.0),
    Param("diagnostics_period_s", 1.0, "wall-clock time between two /diagnostics reports of each node, s; 0 = no "
          "reports", 0.0, 3600.0),
    Param("graph_manifest", "", "graph manifest YAML (nodes and topics); empty = the installed config/graph.yaml"),
    Param("recorded_topics", [""], "the topics the recorder subscribes to (relative names; set by the launcher): "
          "their publishers wait for it before the run starts"),
)


@dataclass(frozen=True)
class Rates:
    """The run's clocking, derived from the shared parameters."""

    base_rate_hz: float
    m1_ratio: int   # base frames per M1 frame
    pl_ratio: int   # base frames per PL frame (0 without WaveDriver)
    hbdm: bool


def _ratio(fast: float, slow: float, what: str) -> int:
    r = fast / slow
    require(abs(r - round(r)) < 1e-9 and round(r) >= 1,
            f"{what}: the base rate {fast:g} Hz must be an integer multiple of {slow:g} Hz")
    return int(round(r))


def rates(shared: Mapping[str, Any]) -> Rates:
    """Derive the base frame rate and loop ratios; InputError if they do not divide."""
    hbdm = shared["hbdm_rate_hz"] > 0
    base = shared["hbdm_rate_hz"] if hbdm else shared["m1_rate_hz"]
    m1_ratio = _ratio(base, shared["m1_rate_hz"], "m1_rate_hz")
    pl_ratio = _ratio(base, shared["pl_rate_hz"], "pl_rate_hz") if hbdm else 0
    require(not hbdm or m1_ratio <= MAX_M1_RATIO,
            f"hbdm_rate_hz / m1_rate_hz = {m1_ratio} base frames per M1 frame; at most {MAX_M1_RATIO} are "
            "supported (the LGS spacecraft publishes an M1 frame of states ahead of the telescope)")
    require(shared["tau_s"] < 1.0 / base, f"tau_s={shared['tau_s']} s must be shorter than a base frame "
            f"(1/{base:g} Hz)")
    return Rates(base, m1_ratio, pl_ratio, hbdm)


def n_frames(shared: Mapping[str, Any]) -> int:
    """Base frames in the run (see run_frames)."""
    r = rates(shared)
    return run_frames(shared["duration_s"], r.base_rate_hz, r.m1_ratio)


def telemetry_every(loop_rate_hz: float, shared: Mapping[str, Any]) -> int:
    """Loop frames per telemetry message (>= 1)."""
    return max(1, round(loop_rate_hz / shared["telemetry_rate_hz"]))


def n_segment_modes(shared: Mapping[str, Any]) -> int:
    return SEGMENT_MODES[shared["pupil"]]


def parse_override(text: str) -> tuple[str, str, Any]:
    """``node.param=value`` (value parsed as YAML) -> (node, param, value); node may be ``/**``."""
    key, sep, raw = text.partition("=")
    node, dot, param = key.rpartition(".")
    require(bool(sep and dot and node and param), f"--set expects node.param=value, got {text!r}")
    return node, param, yaml.safe_load(raw)


@dataclass
class Scenario:
    """Validated parameters: ``shared`` and per-node dicts (shared values included)."""

    name: str
    shared: dict[str, Any]
    nodes: dict[str, dict[str, Any]]
    rates: Rates


def load_scenario(path: Path | str | None, tables: Mapping[str, Sequence[Param]],
                  overrides: Sequence[str] = (), duration_s: float | None = None) -> Scenario:
    """Read, merge and validate a scenario.  ``tables`` maps node name -> its own Param table."""
    raw: dict[str, Any] = {}
    name = "defaults"
    if path is not None:
        path = Path(path)
        require(path.is_file(), f"scenario file not found: {path}")
        try:
            raw = yaml.safe_load(path.read_text()) or {}
        except yaml.YAMLError as exc:
            raise InputError(f"{path}: not valid YAML: {exc}") from exc
        require(isinstance(raw, dict), f"{path}: expected a mapping of node names to ros__parameters")
        name = path.stem
    sections: dict[str, dict[str, Any]] = {}
    for node, body in raw.items():
        require(isinstance(body, dict) and isinstance(body.get("ros__parameters", {}), dict),
                f"scenario section {node!r} must hold a 'ros__parameters' mapping")
        sections[node.lstrip("/") if node != "/**" else "/**"] = dict(body.get("ros__parameters") or {})
    for text in overrides:
        node, param, value = parse_override(text)
        sections.setdefault(node if node == "/**" else node.lstrip("/"), {})[param] = value
    if duration_s is not None:
        sections.setdefault("/**", {})["duration_s"] = duration_s
    for node, values in sections.items():
        if "use_sim_time" in values:
            require(values.pop("use_sim_time") is True, f"{node}.use_sim_time: always true in the WaveDriver graph "
                    "(the telescope's clock is the graph's time)")
    unknown = sorted(set(sections) - set(tables) - {"/**"})
    require(not unknown, f"scenario names unknown node(s) {', '.join(unknown)}; nodes: {', '.join(tables)}")
    shared_names = {p.name for p in SHARED}
    shared_in = sections.get("/**", {})
    bad = sorted(set(shared_in) - shared_names)
    require(not bad, f"'/**' section: unknown shared parameter(s) {', '.join(bad)}; "
            f"known: {', '.join(sorted(shared_names))}")
    shared = validate(SHARED, shared_in, "/**")
    run_rates = rates(shared)
    nodes = {}
    for node, table in tables.items():
        own = {k: v for k, v in sections.get(node, {}).items() if k not in shared_names}
        moved = sorted(set(sections.get(node, {})) & shared_names)
        require(not moved, f"{node}: {', '.join(moved)} are shared parameters; set them under '/**'")
        nodes[node] = {**shared, **validate(table, own, node)}
    return Scenario(name, shared, nodes, run_rates)
