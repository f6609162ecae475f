#!/usr/bin/env python3
"""Packet counters of every non-loopback network interface, from /proc/net/dev.

    python tools/net_counters.py [--json]               counters now
    python tools/net_counters.py [--json] -- CMD ...    packets that left or reached this machine
                                                        while CMD ran (after minus before)

The counters are the whole network namespace's, not only CMD's: on a busy machine other
processes' traffic is counted too.  When wrapping, the exit code is CMD's.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

IFF_LOOPBACK = 0x8
FIELDS = ("rx_bytes", "rx_packets", "tx_bytes", "tx_packets")


def is_loopback(name: str, sys_class_net: Path = Path("/sys/class/net")) -> bool:
    """True for a loopback interface (its IFF_LOOPBACK flag, or the name ``lo`` if sysfs has no entry)."""
    try:
        return bool(int((sys_class_net / name / "flags").read_text(), 16) & IFF_LOOPBACK)
    except (OSError, ValueError):
        return name == "lo"


def parse_net_dev(text: str) -> dict[str, dict[str, int]]:
    """Interface name -> rx/tx bytes and packets, from the text of a /proc/<pid>/net/dev file."""
    counters = {}
    for line in text.splitlines()[2:]:
        name, sep, values = line.partition(":")
        if not sep:
            continue
        v = [int(x) for x in values.split()]
        counters[name.strip()] = {"rx_bytes": v[0], "rx_packets": v[1], "tx_bytes": v[8], "tx_packets": v[9]}
    return counters


def read_counters(path: Path = Path("/proc/net/dev")) -> dict[str, dict[str, int]]:
    """Counters of every non-loopback interface in ``path``."""
    return {name: c for name, c in parse_net_dev(path.read_text()).items() if not is_loopback(name)}


def difference(before: dict[str, dict[str, int]], after: dict[str, dict[str, int]]) -> dict[str, dict[str, int]]:
    """Per-interface counter increase; an interface that appeared counts from zero."""
    zero = dict.fromkeys(FIELDS, 0)
    return {name: {k: c[k] - before.get(name, zero)[k] for k in FIELDS} for name, c in after.items()}


def totals(counters: dict[str, dict[str, int]]) -> dict[str, int]:
    return {k: sum(c[k] for c in counters.values()) for k in FIELDS}


def _print_table(counters: dict[str, dict[str, int]], title: str) -> None:
    print(title)
    print(f"  {'interface':<12}{'rx packets':>12}{'tx packets':>12}{'rx bytes':>14}{'tx bytes':>14}")
    for name, c in sorted(counters.items()) + [("total", totals(counters))]:
        print(f"  {name:<12}{c['rx_packets']:>12}{c['tx_packets']:>12}{c['rx_bytes']:>14}{c['tx_bytes']:>14}")


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    command: list[str] = []
    wraps = "--" in argv
    if wraps:
        i = argv.index("--")
        argv, command = argv[:i], argv[i + 1:]
    parser = argparse.ArgumentParser(
        prog="net_counters.py", usage="%(prog)s [-h] [--json] [--proc-net-dev FILE] [-- CMD ...]",
        description=__doc__.split("\n\n")[0],
        epilog="With '-- CMD ...': run CMD and print the non-loopback rx/tx packets (and bytes) seen while it "
               "ran. The counters cover the whole network namespace, so other processes' traffic counts too.")
    parser.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    parser.add_argument("--proc-net-dev", type=Path, metavar="FILE", default=Path("/proc/net/dev"),
                        help="counters file to read (default /proc/net/dev; /proc/<pid>/net/dev for another "
                             "process's network namespace)")
    args = parser.parse_args(argv)
    if wraps and not command:
        parser.error("no command after '--'")
    if not command:
        now = read_counters(args.proc_net_dev)
        if args.json:
            print(json.dumps({"interfaces": now, "total": totals(now)}))
        else:
            _print_table(now, f"non-loopback interfaces in {args.proc_net_dev}")
        return 0
    before = read_counters(args.proc_net_dev)
    try:
        proc = subprocess.Popen(command)
    except OSError as exc:
        print(f"net_counters.py: cannot run {command[0]!r}: {exc}", file=sys.stderr)
        return 127
    try:
        code = proc.wait()
    except KeyboardInterrupt:  # Ctrl-C reached CMD too: report what it sent until it stopped
        code = proc.wait()
    delta = difference(before, read_counters(args.proc_net_dev))
    if args.json:
        print(json.dumps({"command": command, "exit_code": code, "interfaces": delta, "total": totals(delta)}))
    else:
        total = totals(delta)
        _print_table(delta, f"non-loopback traffic while {' '.join(command)!r} ran (exit code {code}): "
                            f"{total['rx_packets']} rx, {total['tx_packets']} tx packets")
    return code


if __name__ == "__main__":
    sys.exit(main())
