"""replay a recorded bag on ROS 2 (raw CDR, recorded QoS) with /clock, optionally live in Foxglove

Every message is published at its log time (simulated time for WaveDriver bags) scaled by
``--rate``, after a /clock tick carrying that time, so nodes with ``use_sim_time`` run on the
bag's clock.  The bag's own /clock, if recorded, is not replayed (play makes its own).  With
``--namespace NS`` every topic, /clock included, is published under /NS.  As ``ros2 bag play``:
``--start-offset S`` starts S s of bag time after the bag's first message, ``--playback-duration S``
plays S s of bag time from there, ``--loop`` starts again from there at the end (until Ctrl-C).
With ``--foxglove`` the Foxglove app drives the playback (play, pause, seek, speed: the server's
playback-control capability over the played window) and /clock follows a seek at once; the
server also publishes the ROS connection graph (who publishes and subscribes what).  At the end
of the window play exits, unless ``--loop``.  A truncated bag (its writer killed) plays as far as
its complete chunks go and says what was lost.
"""
from __future__ import annotations

import argparse
import importlib
import json
import sys
import time

from wavedriver_sim.errors import InputError

CLOCK_DEPTH = 100
WAIT_S = 30.0  # wall seconds --wait-for waits for subscribers


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from wavedriver_sim.graph.foxglove import DEFAULT_HOST, DEFAULT_PORT

    parser.add_argument("bag", help="rosbag2 bag directory (or its .mcap file)")
    parser.add_argument("--rate", type=float, default=1.0,
                        help="playback speed, x real time of the bag's clock (0: as fast as possible; default 1)")
    parser.add_argument("--topics", nargs="+", metavar="TOPIC", help="replay only these topics (default: all)")
    parser.add_argument("--namespace", default="", metavar="NS", help="publish every topic and /clock under /NS")
    parser.add_argument("--delay", type=float, default=0.0, metavar="S",
                        help="wall seconds to wait after creating the publishers, so subscribers can match")
    parser.add_argument("--wait-for", nargs="+", default=[], metavar="TOPIC",
                        help="before playing, wait until each of these topics (bag names, or /clock) has a "
                             f"subscriber (at most {WAIT_S:g} s)")
    parser.add_argument("--loop", action="store_true",
                        help="play again from the start (of --start-offset) at the end, until Ctrl-C (as ros2 bag "
                             "play)")
    parser.add_argument("--start-offset", type=float, default=0.0, metavar="S",
                        help="start S seconds of bag time after the bag's first message (as ros2 bag play)")
    parser.add_argument("--playback-duration", type=float, default=None, metavar="S",
                        help="play S seconds of bag time from the start (default: to the end; as ros2 bag play)")
    parser.add_argument("--foxglove", action="store_true",
                        help="also serve the topics on a Foxglove WebSocket, whose playback controls (play, pause, "
                             "seek, speed) drive the replay; it publishes the ROS connection graph too")
    parser.add_argument("--foxglove-port", type=int, default=DEFAULT_PORT, metavar="P",
                        help=f"Foxglove WebSocket port (default {DEFAULT_PORT})")
    parser.add_argument("--foxglove-host", default=DEFAULT_HOST, metavar="H",
                        help=f"address the Foxglove server binds (default {DEFAULT_HOST})")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")


def _qos(spec):
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    history = HistoryPolicy.KEEP_ALL if spec.history == "keep_all" else HistoryPolicy.KEEP_LAST
    return QoSProfile(history=history, depth=spec.depth, reliability=ReliabilityPolicy[spec.reliability.upper()],
                      durability=DurabilityPolicy[spec.durability.upper()])


def _message_class(msgtype: str):
    pkg, _, name = msgtype.split("/")
    try:
        return getattr(importlib.import_module(f"{pkg}.msg"), name)
    except (ImportError, AttributeError):
        raise InputError(f"message type {msgtype} of the bag is not installed here (no Python module "
                         f"{pkg}.msg.{name})") from None


def _wait_for_subscribers(publishers: dict) -> None:
    """Return once every publisher has a matched subscription; InputError naming the topics after WAIT_S."""
    deadline = time.monotonic() + WAIT_S
    while waiting := [t for t, pub in publishers.items() if pub.get_subscription_count() == 0]:
        if time.monotonic() > deadline:
            raise InputError(f"--wait-for: no subscriber on {', '.join(waiting)} after {WAIT_S:g} s")
        time.sleep(0.02)


def run(args: argparse.Namespace) -> int:
    from wavedriver_sim.bag.play import CLOCK_TOPIC, Player, namespaced, plan
    from wavedriver_sim.bag.read import BagReader
    from wavedriver_sim.graph.foxglove import LiveServer, check_port_free

    if args.delay < 0:
        raise InputError(f"--delay {args.delay:g} must be >= 0")
    notes: list[str] = []
    bag = BagReader(args.bag, notes)
    tracks = plan(bag, args.topics, args.namespace)
    player = Player(bag, tracks, args.rate, start_offset_s=args.start_offset, duration_s=args.playback_duration,
                    loop=args.loop)
    classes = {t.topic.msgtype: _message_class(t.topic.msgtype) for t in tracks}
    replayed = {CLOCK_TOPIC, *(t.topic.name for t in tracks)}
    unknown = [t for t in args.wait_for if t not in replayed]
    if unknown:
        raise InputError(f"--wait-for: {', '.join(unknown)} not replayed (replayed: {', '.join(sorted(replayed))})")
    if args.foxglove:
        check_port_free(args.foxglove_host, args.foxglove_port)
    for note in notes:
        print(f"wavedriver play: note: {note}", file=sys.stderr)

    import rclpy
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from rclpy.signals import SignalHandlerOptions
    from rosgraph_msgs.msg import Clock
    from tqdm import tqdm

    context = rclpy.Context()
    # Ctrl-C is a KeyboardInterrupt here (how a --loop ends), the context stays up to close the publishers
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    server = node = graph_watch = None
    code = 1  # until the whole bag is played
    try:
        node = rclpy.create_node("wavedriver_play", context=context)
        clock_pub = node.create_publisher(
            Clock, namespaced(CLOCK_TOPIC, args.namespace),
            QoSProfile(depth=CLOCK_DEPTH, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE))
        pubs = {t.topic.name: node.create_publisher(classes[t.topic.msgtype], t.name, _qos(t.qos)) for t in tracks}
        if args.foxglove:
            from wavedriver_sim.graph.nodes.foxglove_bridge import GraphWatch

            server = LiveServer(args.foxglove_host, args.foxglove_port, playback=player, connection_graph=True)
            for t in tracks:
                server.add_channel(t.name, t.topic.msgtype,
                                   t.topic.schema if t.topic.schema_encoding == "ros2msg" else None)
            graph_watch = GraphWatch(node, server)
            print(f"wavedriver play: Foxglove WebSocket at {server.url}", file=sys.stderr, flush=True)
        _wait_for_subscribers({t: clock_pub if t == CLOCK_TOPIC else pubs[t] for t in args.wait_for})
        if args.delay:
            time.sleep(args.delay)
        total = sum(t.topic.count for t in tracks)
        clock = Clock()
        last_t = [None]

        def tick(t_ns: int) -> None:  # /clock (and the Foxglove clients' time) at bag time t_ns
            clock.clock.sec, clock.clock.nanosec = divmod(t_ns, 1_000_000_000)
            clock_pub.publish(clock)
            if server is not None:
                server.broadcast_time(t_ns)
            last_t[0] = t_ns

        with tqdm(total=None if args.loop else total, unit="msg", desc="play", disable=None, file=sys.stderr) as bar:
            def emit(topic: str, t_ns: int, data: bytes) -> None:
                if t_ns != last_t[0]:
                    tick(t_ns)
                pubs[topic].publish(bytes(data))
                if server is not None:
                    server.log(namespaced(topic, args.namespace), data, t_ns)
                bar.update()

            def on_state(state) -> None:
                if server is not None:
                    server.broadcast_playback(state)

            wall0 = time.monotonic()
            interrupted = False
            try:
                played = player.run(emit, on_jump=tick, on_state=on_state)
            except KeyboardInterrupt:  # Ctrl-C: how a --loop ends
                player.stop()
                played, interrupted = player.played, True
        wall = time.monotonic() - wall0
        from rclpy.duration import Duration
        for pub in [clock_pub, *pubs.values()]:
            pub.wait_for_all_acked(Duration(seconds=2.0))
        summary = {"bag": str(bag.file.parent), "messages": played, "topics": len(tracks),
                   "bag_span_s": (bag.end_ns - bag.start_ns) * 1e-9,
                   "played_span_s": (player.end_ns - player.start_ns) * 1e-9, "loops": player.loops,
                   "wall_s": wall, "interrupted": interrupted, "notes": notes}
        if args.json:
            print(json.dumps(summary, indent=2))
        else:
            window = ("" if summary["played_span_s"] == summary["bag_span_s"] else
                      f", {summary['played_span_s']:.3f} s of it from {args.start_offset:g} s")
            print(f"played {played} messages on {len(tracks)} topics ({summary['bag_span_s']:.3f} s of bag time"
                  f"{window}{f', {player.loops} loops' if args.loop else ''}) in {wall:.3f} s"
                  + (" (interrupted)" if interrupted else "") + "".join(f"\nnote: {n}" for n in notes))
        sys.stdout.flush()
        code = 0 if not interrupted or args.loop else 130
    finally:
        if graph_watch is not None:
            graph_watch.stop()
        if server is not None:
            server.stop()
        from wavedriver_sim.graph.node import destroy_nodes
        destroy_nodes([node], code, context)  # not left to interpreter exit
    return code
