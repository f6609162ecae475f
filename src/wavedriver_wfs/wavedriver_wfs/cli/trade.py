"""``wavedriver trade {lgs-wfs,pl}``: the paper's WFS trade studies (JSON + PNG into --out)."""
from __future__ import annotations

import argparse
import importlib

from wavedriver_sim.errors import InputError

STUDIES = {
    "lgs-wfs": ("wavedriver_wfs.cli.trade_lgs", "ZWFS / PCWFS / MZWFS sigma_n vs mV on EAC1/EAC3-like pupils"),
    "pl": ("wavedriver_wfs.cli.trade_pl", "photonic lantern vs achromatic ZWFS on tip/tilt/focus"),
}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    sub = parser.add_subparsers(dest="study", metavar="STUDY", required=True)
    for name, (module, help_text) in STUDIES.items():
        p = sub.add_parser(name, help=help_text, description=help_text)
        try:
            mod = importlib.import_module(module)
        except ModuleNotFoundError as exc:  # a study whose module is absent breaks only itself
            p.set_defaults(_study_run=lambda args, exc=exc: _unavailable(args, exc))
            continue
        mod.add_arguments(p)
        p.set_defaults(_study_run=mod.run)


def _unavailable(args: argparse.Namespace, exc: Exception) -> int:
    raise InputError(f"study {args.study!r} is not available: {exc}")


def run(args: argparse.Namespace) -> int:
    return int(args._study_run(args) or 0)
