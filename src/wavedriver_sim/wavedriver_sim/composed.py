"""All nodes of a run in one process on one executor (``wavedriver launch --composed``).

Usage: python -m wavedriver_sim.composed PARAMS_FILE NODE[,NODE...]
Same nodes, same parameters, same messages as separate processes; DDS still carries the
topics (intra-process), so the bag is identical.
"""
from __future__ import annotations

import os
import sys

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.experimental import EventsExecutor
from rclpy.task import Future

from wavedriver_sim.errors import InputError
from wavedriver_sim.graph import BY_NAME, node_class
from wavedriver_sim.nodes.ros_common import Finishing, shutdown, spin_until


def spin_until_finished(executor, finishing: dict[str, Finishing]) -> int:
    """Spin until every finishing node (telescope, recorder) is done, or one fails: 0 or 1."""
    all_done, failed = Future(), []

    def on_done(name: str, future: Future) -> None:
        if future.result():
            failed.append(name)
        if (failed or all(n.done.done() for n in finishing.values())) and not all_done.done():
            all_done.set_result(None)

    for name, node in finishing.items():
        node.done.add_done_callback(lambda f, name=name: on_done(name, f))
    spin_until(executor, all_done)
    if failed:
        print(f"composed: node {failed[0]} failed", file=sys.stderr)
    return 1 if failed else 0


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if len(argv) != 2 or argv[0] in ("-h", "--help"):
        print(__doc__)
        return 0 if argv[:1] in (["-h"], ["--help"]) else 2
    params_file, names = argv[0], argv[1].split(",")
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    rclpy.init(args=["--ros-args", "--params-file", params_file])
    executor = EventsExecutor()
    nodes = {}
    code = 0
    try:
        for name in names:
            nodes[name] = node_class(BY_NAME[name])()
            executor.add_node(nodes[name])
        code = spin_until_finished(executor, {n: node for n, node in nodes.items() if isinstance(node, Finishing)})
    except InputError as exc:
        print(f"composed: error: {exc}", file=sys.stderr)
        code = 2
    except (KeyboardInterrupt, ExternalShutdownException):
        code = 0
    finally:
        shutdown(list(nodes.values()))
    return code


if __name__ == "__main__":
    sys.exit(main())
