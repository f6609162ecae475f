"""The paper's results as rows: studies declared by each package, run as ``wavedriver`` commands.

A *study* is one or more ``wavedriver`` subcommands (the same ones a user runs) plus a function that
reads their JSON and returns *rows*: one paper result each, with the paper's value, ours, the
tolerance the row is judged by, a one-line reason and the command that shows it.

Packages declare their studies under the entry-point group ``wavedriver.reproduce``; each entry
point names a zero-argument function returning a list of :class:`Study`.  So this package runs the
budget, WFS and controller studies without importing the packages that implement them.

This module does not import rclpy; the graph studies start the launcher as a subprocess.
"""
from __future__ import annotations

import importlib.metadata
import json
import math
import shlex
import subprocess
import sys
import time
import traceback
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from wavedriver_sim.batch.sweep import launch_env
from wavedriver_sim.errors import InputError, require
from wavedriver_sim.graph.launch.supervisor import die_with_parent

GROUP = "wavedriver.reproduce"
COMMAND_TIMEOUT_S = 3600.0
ERROR_TAIL_LINES = 15


@dataclass(frozen=True)
class Tolerance:
    """How close ours must be to the paper's value to agree: ``relative`` (fraction) or ``absolute``."""

    kind: str
    value: float

    def __post_init__(self) -> None:
        require(self.kind in ("relative", "absolute"), f"tolerance kind must be relative or absolute, got {self.kind}")
        require(self.value >= 0, f"tolerance must be >= 0, got {self.value}")

    def agrees(self, ours: float, paper: float) -> bool:
        if self.kind == "relative":
            return abs(ours - paper) <= self.value * abs(paper)
        return abs(ours - paper) <= self.value

    def describe(self, unit: str) -> str:
        if self.kind == "relative":
            return f"within {self.value * 100:g} %"
        return f"within {self.value:g} {unit}".rstrip()


def number(value: Any) -> float | None:
    """``value`` as a finite float, or None (missing, NaN or infinite)."""
    try:
        x = float(value)
    except (TypeError, ValueError):
        return None
    return x if math.isfinite(x) else None


def relative(fraction: float) -> Tolerance:
    return Tolerance("relative", fraction)


def absolute(value: float) -> Tolerance:
    return Tolerance("absolute", value)


@dataclass(frozen=True)
class Row:
    """One paper result compared with ours.

    Numeric rows give ``paper`` and ``ours`` as numbers and a ``tolerance``; qualitative rows give
    text and decide ``agrees`` themselves.  ``ours_paper_convention`` is ours recomputed under the
    paper's convention named in ``convention``, where that differs from first principles.
    """

    id: str
    quantity: str
    paper: float | str
    ours: float | str | None
    unit: str
    reason: str
    command: str
    paper_text: str = ""
    tolerance: Tolerance | None = None
    agrees: bool | None = None
    ours_paper_convention: float | None = None
    convention: str = ""
    details: dict[str, Any] = field(default_factory=dict)
    error: str = ""

    @property
    def numeric(self) -> bool:
        return isinstance(self.paper, (int, float)) and isinstance(self.ours, (int, float))

    @property
    def ratio(self) -> float | None:
        """ours / paper for rows judged by a relative tolerance (None for magnitudes and text)."""
        if not self.numeric or self.paper == 0 or (self.tolerance and self.tolerance.kind != "relative"):
            return None
        return float(self.ours) / float(self.paper)  # type: ignore[arg-type]

    @property
    def difference(self) -> float | None:
        """ours - paper for rows judged by an absolute tolerance (magnitudes)."""
        if not self.numeric or self.tolerance is None or self.tolerance.kind != "absolute":
            return None
        return float(self.ours) - float(self.paper)  # type: ignore[arg-type]

    @property
    def verdict(self) -> str:
        """``agrees``, ``differs`` or ``failed`` (the study did not produce the value)."""
        if self.error or self.ours is None:
            return "failed"
        if self.agrees is not None:
            return "agrees" if self.agrees else "differs"
        require(self.tolerance is not None and self.numeric, f"row {self.id}: numeric rows need a tolerance")
        assert self.tolerance is not None
        ok = self.tolerance.agrees(float(self.ours), float(self.paper))  # type: ignore[arg-type]
        return "agrees" if ok else "differs"

    @property
    def verdict_paper_convention(self) -> str | None:
        """The verdict of ``ours_paper_convention`` by the same tolerance; None where there is none."""
        if self.ours_paper_convention is None or self.tolerance is None or not isinstance(self.paper, (int, float)):
            return None
        return "agrees" if self.tolerance.agrees(self.ours_paper_convention, float(self.paper)) else "differs"

    def to_json_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out["tolerance"] = (None if self.tolerance is None else
                            {**asdict(self.tolerance), "text": self.tolerance.describe(self.unit)})
        out["ratio"] = self.ratio
        out["difference"] = self.difference
        out["verdict"] = self.verdict
        out["verdict_paper_convention"] = self.verdict_paper_convention
        return out


@dataclass(frozen=True)
class StudyRun:
    """What a study's commands left: its directory, the commands (argv after ``wavedriver``), their stdout."""

    out: Path
    quick: bool
    commands: tuple[tuple[str, ...], ...]
    stdouts: tuple[str, ...]

    def stdout_json(self, index: int = -1) -> Any:
        return json.loads(self.stdouts[index])

    def file_json(self, relpath: str) -> Any:
        return json.loads((self.out / relpath).read_text())

    def command_text(self, index: int | None = None) -> str:
        """The command(s) as a user types them, the output directory written as DIR."""
        picked = self.commands if index is None else (self.commands[index],)
        return " && ".join(format_command(c, self.out) for c in picked)


def format_command(argv: Sequence[str], out: Path) -> str:
    """``./wavedriver ARGS`` with the study's output directory shown as ``DIR/<name>``."""
    text = shlex.join(["./wavedriver", *argv])
    return text.replace(str(out.parent), "DIR")


@dataclass(frozen=True)
class Study:
    """A group of rows computed from one set of commands.

    ``commands(out, quick)`` gives the ``wavedriver`` argv lists, run in order in a fresh ``out``;
    ``rows(run)`` turns their outputs into rows.  ``quick_note`` says how ``--quick`` differs.
    """

    name: str
    row_ids: tuple[str, ...]
    commands: Callable[[Path, bool], list[list[str]]]
    rows: Callable[[StudyRun], list[Row]]
    quick_note: str = ""
    weight: float = 1.0  # rough cost, to start the longest studies first
    section: int = 0     # report order: budget 10, LGS WFS 20, lantern 30, controllers 40, graph 50

    def failed_rows(self, error: str, command: str = "", ids: Sequence[str] | None = None) -> list[Row]:
        """Rows ``ids`` (default: all of the study's) marked failed with ``error``."""
        return [Row(rid, "", "", None, "", "study failed", command, error=error) for rid in ids or self.row_ids]


def discover(group: str = GROUP) -> list[Study]:
    """Every study the installed packages declare, in the packages' order, names unique."""
    studies: dict[str, Study] = {}
    rows: dict[str, str] = {}
    for ep in sorted(importlib.metadata.entry_points(group=group), key=lambda e: e.name):
        for study in ep.load()():
            if study.name in studies:
                raise InputError(f"reproduce study {study.name!r} is declared twice ({ep.value})")
            for rid in study.row_ids:
                if rid in rows:
                    raise InputError(f"row {rid!r} is declared by studies {rows[rid]!r} and {study.name!r}")
                rows[rid] = study.name
            studies[study.name] = study
    return sorted(studies.values(), key=lambda s: s.section)


def select(studies: Sequence[Study], only: Sequence[str] | None) -> list[Study]:
    """The studies holding the row ids (or study names) in ``only``; all when ``only`` is empty."""
    if not only:
        return list(studies)
    known = {s.name for s in studies} | {r for s in studies for r in s.row_ids}
    unknown = [x for x in only if x not in known]
    require(not unknown, f"--only: unknown row or study {', '.join(unknown)}; known rows: "
            f"{', '.join(r for s in studies for r in s.row_ids)}")
    wanted = set(only)
    return [s for s in studies if s.name in wanted or wanted & set(s.row_ids)]


@dataclass(frozen=True)
class StudyJob:
    """One study to run on a worker: its name (looked up again there), its directory, the mode."""

    name: str
    out: str
    quick: bool


def run_command(argv: Sequence[str], log: Path, timeout_s: float = COMMAND_TIMEOUT_S) -> str:
    """Run ``wavedriver ARGV`` in this environment; stderr appended to ``log``; return stdout.

    Raises RuntimeError with the log's last lines when the command fails or times out.
    """
    cmd = [sys.executable, "-m", "wavedriver_sim.cli", *argv]
    with open(log, "a", encoding="utf-8") as err:
        err.write(f"$ {shlex.join(['wavedriver', *argv])}\n")
        err.flush()
        try:
            proc = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=err, text=True, env=launch_env(),
                                  timeout=timeout_s, preexec_fn=die_with_parent)
        except subprocess.TimeoutExpired as exc:
            raise RuntimeError(f"wavedriver {argv[0]} timed out after {timeout_s:g} s") from exc
    if proc.returncode != 0:
        tail = log.read_text(errors="replace").strip().splitlines()[-ERROR_TAIL_LINES:]
        raise RuntimeError(f"wavedriver {argv[0]} exited with code {proc.returncode}; last lines of {log}:\n"
                           + "\n".join(tail))
    return proc.stdout


def run_study(job: StudyJob) -> dict[str, Any]:
    """Run one study on a worker (looked up by name there): :func:`execute`."""
    study = {s.name: s for s in discover()}[job.name]
    return execute(study, Path(job.out), job.quick)


def execute(study: Study, out: Path, quick: bool) -> dict[str, Any]:
    """Run a study's commands in ``out`` and make its rows; a failure becomes failed rows, never an exception."""
    out.mkdir(parents=True, exist_ok=True)
    log = out / "log.txt"
    log.write_text("")
    t0 = time.monotonic()
    commands = [list(c) for c in study.commands(out, quick)]
    stdouts: list[str] = []
    try:
        for argv in commands:
            stdouts.append(run_command(argv, log))
        run = StudyRun(out, quick, tuple(tuple(c) for c in commands), tuple(stdouts))
        rows = study.rows(run)
        missing = [rid for rid in study.row_ids if rid not in {r.id for r in rows}]
        if missing:
            rows += study.failed_rows(f"the study returned no row {', '.join(missing)}", ids=missing)
    except Exception as exc:  # a failed study is data in the report
        detail = str(exc) if isinstance(exc, RuntimeError) else traceback.format_exc(limit=4)
        shown = " && ".join(format_command(c, out) for c in commands)
        rows = study.failed_rows(detail, shown)
    return {"study": study.name, "wall_time_s": time.monotonic() - t0,
            "commands": [format_command(c, out) for c in commands],
            "rows": [r.to_json_dict() for r in rows]}


def row_from_json(d: dict[str, Any]) -> Row:
    """Rebuild a :class:`Row` from :meth:`Row.to_json_dict` output."""
    fields = {k: d[k] for k in Row.__dataclass_fields__ if k in d}
    tol = d.get("tolerance")
    fields["tolerance"] = None if tol is None else Tolerance(tol["kind"], tol["value"])
    return Row(**fields)


def order_rows(rows: Sequence[Row], studies: Sequence[Study]) -> list[Row]:
    """Rows in the studies' declared order."""
    rank = {rid: i for i, rid in enumerate(r for s in studies for r in s.row_ids)}
    return sorted(rows, key=lambda r: rank.get(r.id, len(rank)))

