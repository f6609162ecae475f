"""``python -m wavedriver_control.studies.loop_defaults [--bag BAG]``: derive the loops' default gain and leak.

Prints, for each of the graph's loops, the sampled optimum of :mod:`wavedriver_control.model.loop_defaults`
for its design inputs (the recorded :data:`~wavedriver_control.model.loop_defaults.DESIGN_INPUTS`, or each
loop's WFS noise measured in a run's bag), beside the budget's own optimum.
"""
from __future__ import annotations

import argparse
import json
import sys
from dataclasses import asdict
from pathlib import Path
from typing import Any

from wavedriver_control.model.loop_defaults import (
    DESIGN_INPUTS,
    OPTIMIZER,
    LoopDesign,
    loop_optimum,
    rounded,
    sampled_loop_wfe_pm,
    sampled_optimum,
)
from wavedriver_sim.errors import InputError


def measured_noise(bag: Path) -> dict[str, float]:
    """The WFS noise per frame (pm) of the default loops measured in a run's bag (wavedriver_sim.bag.analysis)."""
    from wavedriver_sim.bag.analysis import analyse
    from wavedriver_sim.bag.read import read_bag

    sensors = analyse(read_bag(bag)).sensors
    out = {}
    for loop, sensor, group in (("m1_metrology", "m1_metrology", "segment"), ("hbdm_segments", "lgs_wfs", "segment"),
                                ("hbdm_ttf", "pl_wfs", "ttf")):
        if sensor in sensors and group in sensors[sensor].groups:
            out[loop] = sensors[sensor].groups[group] * 1e12
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m wavedriver_control.studies.loop_defaults",
                                     description=__doc__.split("\n")[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--bag", type=Path, help="take each loop's sensor noise from this run's bag "
                        "(default: the recorded DESIGN_INPUTS figures)")
    parser.add_argument("--optimizer", choices=("grid", "refine"), default=OPTIMIZER,
                        help=f"the budget optimiser shown beside the sampled optimum (default {OPTIMIZER}: exact "
                        "discrete-loop stability; grid: the paper's rule)")
    parser.add_argument("--json", action="store_true", help="print JSON")
    args = parser.parse_args(argv)
    try:
        designs = dict(DESIGN_INPUTS)
        if args.bag is not None:
            for loop, noise in measured_noise(args.bag).items():
                designs[loop] = LoopDesign(**{**asdict(designs[loop]), "noise_pm": noise})
        rows: dict[str, dict[str, Any]] = {}
        for loop, design in designs.items():
            paper = loop_optimum(design, args.optimizer)
            opt = sampled_optimum(design, paper if args.optimizer == OPTIMIZER else None)
            gain, leak = rounded(opt)
            paper_closed, _ = sampled_loop_wfe_pm(design, paper.gain, paper.leak)
            rows[loop] = {"gain": gain, "leak": leak, "closed_wfe_pm": opt.closed_wfe_pm,
                          "open_wfe_pm": opt.open_wfe_pm, "design": asdict(design),
                          "budget": {"optimizer": args.optimizer, "gain": paper.gain, "leak": paper.leak,
                                     "closed_wfe_pm": paper.closed_wfe_pm, "open_wfe_pm": paper.open_wfe_pm,
                                     "sampled_closed_wfe_pm": float(paper_closed),
                                     "model_wfe_in_pm": paper.params.wfe_in_pm, "model_mv": paper.params.mv}}
    except InputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps({"evaluation": "sampled", "loops": rows}, indent=2))
    else:
        for loop, r in rows.items():
            d, b = r["design"], r["budget"]
            print(f"{loop:14s} {d['rate_hz']:g} Hz, noise {d['noise_pm']:.3g} pm/frame: gain {r['gain']:.3f}, "
                  f"leak {r['leak']:.4f}  (sampled: closed {r['closed_wfe_pm']:.2f} pm, "
                  f"open {r['open_wfe_pm']:.2f} pm; "
                  f"budget {b['optimizer']} g {b['gain']:.3f} l {b['leak']:.4f}: {b['closed_wfe_pm']:.2f} pm in its "
                  f"model, {b['sampled_closed_wfe_pm']:.2f} pm sampled)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
