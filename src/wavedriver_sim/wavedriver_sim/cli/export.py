"""``wavedriver export BAG --aot OUT.fits``: a bag as an Adaptive Optics Telemetry (AOT) file, for AO analysis tools.

Writes the run's loops (frame rates, delays, integrator gains and leaks), wavefront sensors (per-frame modal
measurements, and their noiseless reconstructions), correctors (per-frame commands), sources, modal basis and
pupil in the AOT standard with aotpy (the optional extra ``aot``: ``make aot``); the mapping is in
:mod:`wavedriver_sim.bag.export`.  Prints what went where, what the standard cannot hold (also in the file's
primary header) and what a truncated bag lost; ``--json`` prints the same as JSON.  Exit code 2 for bad input:
a missing or unreadable bag, an output that exists (without ``--force``), aotpy not installed.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from wavedriver_sim.bag.export import DEFAULT_PUPIL_PIXELS, export_aot, summary_text


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("bag", type=Path, metavar="BAG", help="rosbag2 bag directory (or a bare .mcap file)")
    parser.add_argument("--aot", type=Path, required=True, metavar="OUT.fits", help="the AOT FITS file to write")
    parser.add_argument("--force", action="store_true", help="replace OUT.fits if it exists")
    parser.add_argument("--json", action="store_true",
                        help="print a JSON summary (what was exported, counts per stream, what was left out)")
    parser.add_argument("--pupil-pixels", type=int, default=DEFAULT_PUPIL_PIXELS, metavar="N",
                        help="pixels across the pupil of the pupil mask and mode maps "
                        f"(default {DEFAULT_PUPIL_PIXELS})")


def run(args: argparse.Namespace) -> int:
    print(f"[export] reading {args.bag}", file=sys.stderr)
    result = export_aot(args.bag, args.aot, force=args.force, pupil_pixels=args.pupil_pixels)
    print(json.dumps(result.summary(), indent=2) if args.json else summary_text(result))
    return 0
