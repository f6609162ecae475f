"""``diagnostics``: what each graph node reports about itself, about once per second of wall time (ROS-free).

Every node of the graph (:class:`wavedriver_sim.graph.node.GraphNode`) publishes a
``diagnostic_msgs/DiagnosticArray`` on the manifest topic with role ``diagnostics`` (``/diagnostics`` in the
root namespace) every ``diagnostics_period_s`` of steady time, stamped with the node's simulated time.  Its
first status is the node's own: ``name`` the node's name, ``hardware_id`` the graph's namespace (two graphs in
two namespaces appear apart), ``level`` OK unless the node says otherwise (a diverging loop: ERROR; a recorder
short of messages at the end: ERROR), ``message`` a one-line summary.  The values (KeyValue, text; SI units
unless the key names another) every node has:

- ``lifecycle_state``: unconfigured, inactive, active, ...
- ``frame``: the last frame the node handled, in its own loop's frames (M1 frames for the M1 loop, PL frames
  for the PL WFS, base frames otherwise; the recorder: the newest closed-loop frame, telescope/residual, it
  wrote); ``-1`` before the first
- ``stamp_s``: simulated time at the end of that frame
- ``rate_sim_hz``: frames per simulated second since the previous report (the loop's rate)
- ``rate_wall_hz``: frames per wall second since the previous report
- ``real_time_factor``: simulated seconds per wall second since the previous report
- ``lag_s`` / ``lag_frames``: how far the node's last frame is behind the telescope's newest frame (its
  /clock), in simulated seconds and in base frames; negative for a node ahead of it (the LGS spacecraft
  publishes its states ahead)

and each node adds its own (its class's ``diagnostic_values``: docs/design.md lists them).  These figures are
wall-time measurements, so a bag's /diagnostics differs run to run; the physics topics do not.
"""
from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from wavedriver_sim.graph import messages

MSGTYPE = "diagnostic_msgs/msg/DiagnosticArray"
OK, WARN, ERROR, STALE = 0, 1, 2, 3  # diagnostic_msgs/DiagnosticStatus levels
LEVEL_NAMES = {OK: "OK", WARN: "WARN", ERROR: "ERROR", STALE: "STALE"}


def text(value: Any) -> str:
    """A KeyValue value: booleans as true/false, floats to 6 significant digits, the rest as str."""
    if isinstance(value, (bool, np.bool_)):
        return "true" if value else "false"
    if isinstance(value, (float, np.floating)):
        return "nan" if math.isnan(value) else f"{float(value):.6g}"
    return str(value)


def spread(values: Sequence[float], scale: float = 1.0) -> str:
    """One value when all are equal (a loop's gain per mode), else 'min..max'; '-' for none."""
    if len(values) == 0:
        return "-"
    v = np.asarray(values, dtype=float) * scale
    lo, hi = float(v.min()), float(v.max())
    return text(lo) if lo == hi else f"{text(lo)}..{text(hi)}"


@dataclass
class Progress:
    """The last frame a node handled and the simulated time at its end (ns); frame -1 before the first."""

    frame: int = -1
    stamp_ns: int = 0

    def handled(self, frame: int, stamp_ns: int) -> None:
        self.frame, self.stamp_ns = frame, stamp_ns


@dataclass
class RateWindow:
    """Rates between two reports: frames per simulated and per wall second, and the real-time factor."""

    wall_s: float
    frame: int = -1
    stamp_ns: int = 0

    def close(self, wall_s: float, progress: Progress) -> dict[str, float]:
        """The figures since the previous call (or since the window opened), and a new window from now."""
        frames = progress.frame - self.frame if progress.frame >= 0 else 0
        sim_s = (progress.stamp_ns - self.stamp_ns) * 1e-9 if progress.frame >= 0 else 0.0
        if self.frame < 0 and progress.frame >= 0:  # the first frame's stamp counts from 0
            sim_s = progress.stamp_ns * 1e-9
        wall = max(wall_s - self.wall_s, 1e-9)
        out = {"rate_sim_hz": frames / sim_s if sim_s > 0 else 0.0, "rate_wall_hz": frames / wall,
               "real_time_factor": sim_s / wall}
        self.wall_s, self.frame, self.stamp_ns = wall_s, progress.frame, progress.stamp_ns
        return out


class Pending:
    """Per-frame vectors kept by reference until the next report, which reduces them in one vectorised step:
    a frame costs a list append, not a numpy call (the lockstep's frames are about a millisecond each)."""

    def __init__(self) -> None:
        self.items: list = []

    def add(self, *vectors) -> None:
        self.items.append(vectors)

    def take(self) -> list[np.ndarray]:
        """Each of the vectors added since the last take, stacked (frames, modes); [] if none."""
        items, self.items = self.items, []
        if not items:
            return []
        return [np.array(column, dtype=float) for column in zip(*items, strict=True)]


@dataclass
class NoiseSoFar:
    """sigma_n of a sensor so far: rms over frames and modes of its noisy minus noiseless reconstruction (m).
    :meth:`add` keeps the frame's two vectors; :attr:`rms` reduces what came since the last look."""

    sum_sq: float = 0.0
    n: int = 0
    pending: Pending = field(default_factory=Pending)

    def add(self, noisy: np.ndarray, clean: np.ndarray) -> None:
        self.pending.add(noisy, clean)

    @property
    def rms(self) -> float:
        stacked = self.pending.take()
        if stacked:
            d = stacked[0] - stacked[1]
            self.sum_sq += float(np.sum(d * d))
            self.n += d.size
        return math.sqrt(self.sum_sq / self.n) if self.n else math.nan


@dataclass
class Status:
    """One DiagnosticStatus: ``values`` as (key, value) pairs, turned into text by :func:`text`."""

    name: str
    hardware_id: str
    level: int = OK
    message: str = ""
    values: list[tuple[str, Any]] = field(default_factory=list)


def common_values(state: str, progress: Progress, rates: dict[str, float], clock_ns: int,
                  base_rate_hz: float) -> list[tuple[str, Any]]:
    """The values every node reports (module docstring), in that order."""
    started = progress.frame >= 0
    lag_s = (clock_ns - progress.stamp_ns) * 1e-9 if started else math.nan
    return [("lifecycle_state", state), ("frame", progress.frame), ("stamp_s", progress.stamp_ns * 1e-9),
            ("rate_sim_hz", rates["rate_sim_hz"]), ("rate_wall_hz", rates["rate_wall_hz"]),
            ("real_time_factor", rates["real_time_factor"]), ("lag_s", lag_s),
            ("lag_frames", round(lag_s * base_rate_hz) if started else "-")]


def encode(stamp_ns: int, statuses: Iterable[Status]) -> bytes:
    """The CDR bytes of a DiagnosticArray stamped ``stamp_ns`` (simulated time) holding ``statuses``."""
    status_cls = messages.message("diagnostic_msgs/msg/DiagnosticStatus")
    key_value = messages.message("diagnostic_msgs/msg/KeyValue")
    array = messages.message(MSGTYPE)
    return messages.encode(array(header=messages.header(stamp_ns), status=[
        status_cls(level=s.level, name=s.name, message=s.message, hardware_id=s.hardware_id,
                   values=[key_value(key=k, value=text(v)) for k, v in s.values]) for s in statuses]))


def decode(data: bytes | memoryview) -> list[Status]:
    """The statuses of a DiagnosticArray's CDR bytes (values as text)."""
    msg = messages.decode(data, MSGTYPE)
    return [Status(s.name, s.hardware_id, int(s.level), s.message, [(kv.key, kv.value) for kv in s.values])
            for s in msg.status]
