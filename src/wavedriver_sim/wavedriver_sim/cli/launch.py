"""``wavedriver launch``: validate a scenario, start the node graph, drive its lifecycle, keep the bag.

The command line only: the plan is :mod:`wavedriver_sim.graph.launch.plan`, how it runs (separate processes or
``--composed``, the lifecycle, the recorder stopped last) :mod:`wavedriver_sim.graph.launch.runner`.
"""
from __future__ import annotations

import argparse
from pathlib import Path

from wavedriver_sim.bag.write import COMPRESSIONS, DEFAULT_PRESET, PRESETS
from wavedriver_sim.graph.launch.plan import PROGRESS_EVERY_S
from wavedriver_sim.graph.launch.runner import run

__all__ = ["add_arguments", "run"]


LAUNCH_HELP = ("ROS domain: the launcher uses ROS_DOMAIN_ID if set (refused if another wavedriver launch of the "
               "same namespace holds it), else claims the first free id in 1..99; the first output line names it. "
               "Discovery stays on this machine (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST unless set). "
               "Separate processes: the nodes the manifest marks 'scheduling: batch' (those off the every-frame "
               "path) start under Linux's SCHED_BATCH policy.")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.epilog = LAUNCH_HELP
    parser.add_argument("scenario", nargs="?", help="scenario YAML file or installed name (default: default)")
    parser.add_argument("--duration", type=float, help="simulated seconds (overrides the scenario's duration_s)")
    parser.add_argument("--bag", type=Path, help="bag directory to write (default: bags/<scenario>-<time>)")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="NODE.PARAM=VALUE",
                        help="override one parameter (node '/**' for shared ones); repeatable")
    parser.add_argument("--composed", action="store_true", help="run every node in one process, one executor")
    parser.add_argument("--no-record", action="store_true", help="do not start the recorder")
    parser.add_argument("--namespace", default="", metavar="NS",
                        help="run the whole graph under this ROS namespace (its clock becomes /NS/clock)")
    parser.add_argument("--node-name", dest="renames", action="append", default=[], metavar="NODE=NAME",
                        help="run manifest node NODE under the ROS node name NAME (a __node remap); repeatable")
    parser.add_argument("--manifest", type=Path, help="graph manifest YAML (default: the installed config/graph.yaml)")
    parser.add_argument("--bag-compression", choices=COMPRESSIONS, default=DEFAULT_PRESET, metavar="PRESET",
                        help="MCAP chunk compression of the bag, named as rosbag2's MCAP storage presets: "
                             + "; ".join(f"{p.name}: {p.summary}" for p in PRESETS.values()))
    parser.add_argument("--bag-topics", action="append", default=[], metavar="REGEX",
                        help="record only the run's topics whose full name (e.g. /telescope/residual) contains a "
                             "match of REGEX (Python re.search, as ros2 bag record --regex); repeatable: any of "
                             "them; chosen from every topic of the run, /clock included (default: the manifest's "
                             "recorded-by-default topics)")
    parser.add_argument("--bag-exclude", action="append", default=[], metavar="REGEX",
                        help="do not record the topics whose full name contains a match of REGEX (as ros2 bag "
                             "record --exclude-regex); repeatable; applies after --bag-topics or the default")
    parser.add_argument("--foxglove", action="store_true",
                        help="serve the graph's topics live on a Foxglove WebSocket (foxglove_bridge node)")
    parser.add_argument("--progress-every", type=float, default=PROGRESS_EVERY_S, metavar="S",
                        help=f"wall seconds between progress lines (default {PROGRESS_EVERY_S:g}; 0: none)")
    parser.add_argument("--foxglove-port", type=int, default=8765, help="Foxglove WebSocket port (default 8765)")
    parser.add_argument("--foxglove-host", default="127.0.0.1",
                        help="address the Foxglove WebSocket binds (default 127.0.0.1: this machine only)")

