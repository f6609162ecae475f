"""All nodes of a run in one process on one executor (``wavedriver launch --composed``).

Usage: python -m wavedriver_sim.graph.launch.composed NODE[,NODE...] [--manifest PATH] --ros-args ...
The same lifecycle nodes with the same parameters and remaps as separate processes, driven by
the launcher's lifecycle manager through their services; the process ends when every node has
been shut down (or on SIGINT/SIGTERM: node.StopRequest).  Messages between the nodes go through the in-process
bus (graph/inproc.py: DDS only for readers outside the process), so the bag is the same as over DDS.
"""
from __future__ import annotations

import os
import sys

from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.experimental import EventsExecutor

from wavedriver_sim.errors import InputError
from wavedriver_sim.graph import dds_env, inproc, rclpy_ext
from wavedriver_sim.graph import manifest as graph_manifest
from wavedriver_sim.graph.node import init_process, shutdown, spin_until, wait_all


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    ros_args = argv[argv.index("--ros-args"):] if "--ros-args" in argv else []
    own = argv[:len(argv) - len(ros_args)]
    if len(own) not in (1, 3) or own[0] in ("-h", "--help") or (len(own) == 3 and own[1] != "--manifest"):
        print(__doc__)
        return 0 if own[:1] in (["-h"], ["--help"]) else 2
    names = own[0].split(",")
    dds_env.apply_defaults(os.environ)
    init_process(["composed", *ros_args])
    nodes = []
    code = 0
    try:
        graph = graph_manifest.load(own[2] if len(own) == 3 else None)
        bus = inproc.enable(names, graph.role_topic("clock").producers)
        # With the bus, the lockstep runs in the bus's drain timer, always due while a run goes: rclpy's
        # EventsExecutor then serves the nodes' services seconds late, its wait-set executor at once.
        executor = EventsExecutor() if bus is None else SingleThreadedExecutor()
        for name in names:
            nodes.append(graph.node(name).node_class()())
            executor.add_node(nodes[-1])
        if bus is not None:
            bus.attach(nodes[0])
        rclpy_ext.share(nodes)
        spin_until(executor, wait_all([n.done for n in nodes]), nodes[-1])
    except InputError as exc:
        print(f"composed: error: {exc}", file=sys.stderr)
        code = 2
    except ExternalShutdownException:
        pass
    finally:
        shutdown(nodes, code)
    return code


if __name__ == "__main__":
    sys.exit(main())
