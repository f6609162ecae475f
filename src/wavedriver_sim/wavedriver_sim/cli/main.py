"""The ``wavedriver`` command line: one subcommand per study or tool, found through entry points.

A package adds a subcommand by declaring a module in its setup.py under the entry-point group
``wavedriver.subcommands`` (then rebuilding the workspace with colcon), one line each::

    entry_points={"wavedriver.subcommands": ["play = wavedriver_sim.cli.play", ...]}

The module provides

    add_arguments(parser: argparse.ArgumentParser) -> None
    run(args: argparse.Namespace) -> int        # the process exit code

and its docstring's first line is the subcommand's help, after an optional ````wavedriver NAME ...``:``
prefix.  The help is read from the source without importing it, and only the chosen subcommand's
module is imported, so ``wavedriver --help`` stays fast and a missing optional dependency (torch,
say) breaks only the subcommand that needs it.  Order in ``--help``: this package's subcommands
first, then the other packages' by package name; alphabetical within a package.

Bad input is reported by raising ``wavedriver_sim.errors.InputError`` with a
message naming the parameter and its allowed range: the CLI prints
``wavedriver <cmd>: error: <message>`` and exits with code 2.
"""
from __future__ import annotations

import argparse
import ast
import importlib
import importlib.metadata
import importlib.util
import os
import re
import sys
from dataclasses import dataclass

from wavedriver_sim.errors import InputError
from wavedriver_sim.graph import dds_env

GROUP = "wavedriver.subcommands"
_OWN_PACKAGE = (__package__ or "wavedriver_sim").split(".")[0]  # also under python -m
_PREFIX = re.compile(r"^``wavedriver [^`]*``:\s*")


@dataclass(frozen=True)
class Subcommand:
    """One declared subcommand: its name, the module implementing it and the package declaring it."""

    name: str
    module: str
    package: str

    def help(self) -> str | None:
        """First line of the module's docstring (prefix stripped), read without importing; None if absent."""
        try:
            spec = importlib.util.find_spec(self.module)
        except ModuleNotFoundError:  # its package is not installed
            return None
        if spec is None or spec.origin is None or not spec.origin.endswith(".py"):
            return None
        with open(spec.origin, encoding="utf-8") as source:
            doc = ast.get_docstring(ast.parse(source.read(), spec.origin)) or ""
        first = doc.strip().splitlines()[0] if doc.strip() else ""
        return _PREFIX.sub("", first).rstrip(".")


def subcommands() -> list[Subcommand]:
    """Every subcommand the installed packages declare, in ``--help`` order (see the module docstring)."""
    found: dict[str, Subcommand] = {}
    for ep in importlib.metadata.entry_points(group=GROUP):
        package = ep.dist.name if ep.dist is not None else ep.module.split(".")[0]
        sub = Subcommand(ep.name, ep.module, package)
        if ep.name in found:
            if found[ep.name].module != sub.module:
                raise InputError(f"subcommand {ep.name!r} is declared twice: {found[ep.name].module} "
                                 f"({found[ep.name].package}) and {sub.module} ({package})")
            continue
        found[ep.name] = sub
    return sorted(found.values(), key=lambda s: (s.package != _OWN_PACKAGE, s.package, s.name))


def build_parser() -> tuple[argparse.ArgumentParser, argparse._SubParsersAction]:
    parser = argparse.ArgumentParser(
        prog="wavedriver",
        description="WaveDriver: LGS adaptive-optics simulation for the Habitable Worlds Observatory.",
    )
    sub = parser.add_subparsers(dest="command", metavar="SUBCOMMAND")
    return parser, sub


def main(argv: list[str] | None = None) -> int:
    dds_env.apply_defaults(os.environ)
    argv = list(sys.argv[1:] if argv is None else argv)
    parser, sub = build_parser()
    chosen = next((a for a in argv if not a.startswith("-")), None)
    try:
        declared = subcommands()
    except InputError as exc:
        parser.exit(2, f"wavedriver: error: {exc}\n")
    for command in declared:
        help_text = command.help()
        if help_text is None:  # declared, but its package is not importable here
            continue
        p = sub.add_parser(command.name, help=help_text, description=help_text)
        if command.name == chosen:
            try:
                mod = importlib.import_module(command.module)
            except ModuleNotFoundError as exc:
                parser.exit(2, f"wavedriver {command.name}: not available: {exc}\n")
            mod.add_arguments(p)
            p.set_defaults(_run=mod.run)
    args = parser.parse_args(argv)
    if not hasattr(args, "_run"):
        parser.print_help()
        return 0 if args.command is None else 2
    try:
        return int(args._run(args) or 0)
    except InputError as exc:
        print(f"wavedriver {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"wavedriver {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
