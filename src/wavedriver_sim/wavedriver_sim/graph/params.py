"""Declared node parameters: one table per node, shared by the node and the launcher.

A node declares its :class:`Param` table on start (ROS descriptors with description and
range); the launcher validates a scenario against the same tables before any process
starts, so a bad value is refused with the parameter's name and allowed range.
This module does not import rclpy.
"""
from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

from wavedriver_sim.errors import InputError


@dataclass(frozen=True)
class Param:
    """One parameter: name, default (its type is the parameter's type), description with units."""

    name: str
    default: Any
    description: str
    min: float | None = None
    max: float | None = None
    choices: tuple[str, ...] = field(default=())

    def check(self, value: Any, node: str) -> Any:
        """Return ``value`` coerced to the parameter's type, or raise InputError naming it."""
        where = f"{node}.{self.name}"
        kind = type(self.default)
        if kind is bool:
            if not isinstance(value, bool):
                raise InputError(f"{where} must be true or false, got {value!r}")
            return value
        if kind in (int, float):
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise InputError(f"{where} must be a number, got {value!r}")
            if kind is int and float(value) != int(value):
                raise InputError(f"{where} must be an integer, got {value!r}")
            value = kind(value)
            if math.isnan(value) or (self.min is not None and value < self.min) or (
                self.max is not None and value > self.max
            ):
                raise InputError(f"{where} = {value!r} is outside the allowed range {self.range_text()}")
            return value
        if kind is str:
            if isinstance(value, bool) and ("on" if value else "off") in self.choices:
                value = "on" if value else "off"  # YAML 1.1 reads a bare off / on (--set x.mode=off) as a boolean
            if not isinstance(value, str):
                raise InputError(f"{where} must be a string, got {value!r}")
            if self.choices and value not in self.choices:
                raise InputError(f"{where} = {value!r} is not one of {', '.join(self.choices)}")
            return value
        if kind is list:
            if not isinstance(value, list):
                raise InputError(f"{where} must be a list, got {value!r}")
            return value
        raise TypeError(f"unsupported parameter type {kind} for {where}")

    def range_text(self) -> str:
        lo = "-inf" if self.min is None else f"{self.min:g}"
        hi = "inf" if self.max is None else f"{self.max:g}"
        return f"[{lo}, {hi}]"


def validate(table: Iterable[Param], values: Mapping[str, Any], node: str) -> dict[str, Any]:
    """Defaults overridden by ``values``; unknown names and bad values raise InputError."""
    table = list(table)
    known = {p.name: p for p in table}
    unknown = sorted(set(values) - set(known) - {"use_sim_time"})
    if unknown:
        raise InputError(f"{node}: unknown parameter(s) {', '.join(unknown)}; known: {', '.join(sorted(known))}")
    return {p.name: p.check(values.get(p.name, p.default), node) for p in table}


def help_text(node: str, summary: str, table: Iterable[Param]) -> str:
    """Text for ``<executable> --help``: what the node does and its parameters."""
    lines = [f"{node}: {summary}", "", "usage: ros2 run <package> <executable> [--ros-args -p name:=value ...]", "",
             "parameters:"]
    for p in table:
        extra = f" one of {', '.join(p.choices)}" if p.choices else (
            f" range {p.range_text()}" if (p.min is not None or p.max is not None) else "")
        lines.append(f"  {p.name} (default {p.default!r}){extra}")
        lines.append(f"      {p.description}")
    return "\n".join(lines)
