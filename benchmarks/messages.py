"""Cost of one lockstep message in a node: rclpy's typed messages against wire's CDR bytes.

    set +u; source tools/env.sh; python benchmarks/messages.py [--repeat 5000] [--pupil eac1]

For the telescope's residual (ModalCoefficients of the pupil's segment modes plus tip/tilt/focus)
and the LGS WFS measurement (WfsMeasurement, noisy and noiseless vectors) it prints, in us per
message, median of five passes, with one reader in the same process (as in a composed run):
- build + publish: rclpy's typed message (vectors as ``array.array``, which rclpy copies whole)
  against the wire's rosbags dataclass and its bytes;
- take: a typed take of the message from DDS against a take of its CDR bytes plus
  :func:`wavedriver_sim.graph.messages.decode` (the reader holds ``--batch`` samples each time).
"""
from __future__ import annotations

import argparse
import array
import os
import time

import numpy as np
import rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message
from wavedriver_msgs.msg import ModalCoefficients as RclpyModal
from wavedriver_msgs.msg import WfsMeasurement as RclpyWfs

from wavedriver_sim.graph import dds_env, messages
from wavedriver_sim.graph.rclpy_ext import PolledSubscription
from wavedriver_sim.graph.scenario import SEGMENT_MODES
from wavedriver_sim.physics.conventions import N_TTF

PASSES = 5


def per_message_us(fn, repeat: int) -> float:
    """Median over PASSES passes of ``fn(i)`` for i < repeat, us per call."""
    times = []
    for _ in range(PASSES):
        t = time.perf_counter()
        for i in range(repeat):
            fn(i)
        times.append((time.perf_counter() - t) / repeat * 1e6)
    return float(np.median(times))


def take_us(pub, sub: PolledSubscription, data: bytes, decode, batch: int) -> float:
    """Median over PASSES passes of taking ``batch`` samples of ``data`` from ``sub`` and decoding each,
    us per sample (the samples are published before the clock starts)."""
    times = []
    for _ in range(PASSES):
        for _ in range(batch):
            pub.publish(data)
        got: list = []
        t = time.perf_counter()
        while len(got) < batch:
            got += [decode(m) for m in sub.take_all()]
        times.append((time.perf_counter() - t) / batch * 1e6)
    return float(np.median(times))


def _stamped(msg, i: int):
    """rclpy message ``msg`` with the header of 100 Hz frame ``i`` (as the nodes used to set it)."""
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(i * 10_000_000, 1_000_000_000)
    msg.header.frame_id = "pupil"
    return msg


def rclpy_modal(i: int, values: np.ndarray) -> RclpyModal:
    return _stamped(RclpyModal(frame=i, basis="eac1_ptt+noll2-4", first_mode=0,
                               coefficients=array.array("d", values.tobytes())), i)


def wire_modal(i: int, values: np.ndarray):
    return messages.message("wavedriver_msgs/msg/ModalCoefficients")(
        header=messages.header(i * 10_000_000, "pupil"), frame=i, basis="eac1_ptt+noll2-4", first_mode=0,
        coefficients=messages.float64s(values))


def rclpy_wfs(i: int, values: np.ndarray) -> RclpyWfs:
    msg = RclpyWfs(sensor_id="lgs_wfs", wfs_type="zwfs", frame=i, basis="eac1_ptt+noll2-4", first_mode=0,
                   coefficients=array.array("d", values.tobytes()),
                   noiseless_coefficients=array.array("d", values.tobytes()), photons_per_frame=1e9,
                   exposure_time=0.01, photon_noise=True)
    return _stamped(msg, i)


def wire_wfs(i: int, values: np.ndarray):
    return messages.message("wavedriver_msgs/msg/WfsMeasurement")(
        header=messages.header(i * 10_000_000, "pupil"), sensor_id="lgs_wfs", wfs_type="zwfs", frame=i,
        basis="eac1_ptt+noll2-4", first_mode=0, coefficients=messages.float64s(values),
        noiseless_coefficients=messages.float64s(values), photons_per_frame=1e9, exposure_time=0.01, photon_noise=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5000, help="messages per pass (default 5000)")
    ap.add_argument("--batch", type=int, default=500, help="samples the reader holds per timed take (default 500)")
    ap.add_argument("--pupil", default="eac1", choices=tuple(SEGMENT_MODES), help="sets the vector length")
    args = ap.parse_args()
    if args.repeat < 1 or args.batch < 1:
        ap.error("--repeat and --batch must be at least 1")

    dds_env.apply_defaults(os.environ)
    n = SEGMENT_MODES[args.pupil] + N_TTF
    values = np.random.default_rng(1).normal(scale=1e-10, size=n)
    rclpy.init()
    node = rclpy.create_node("message_cost")
    qos = QoSProfile(depth=max(1000, args.batch), reliability=ReliabilityPolicy.RELIABLE)
    print(f"{n} modes per vector, {args.repeat} messages per pass, median of {PASSES} passes (us per message)")
    try:
        for name, rclpy_msg, wire_msg, cls in (("ModalCoefficients", rclpy_modal, wire_modal, RclpyModal),
                                               ("WfsMeasurement", rclpy_wfs, wire_wfs, RclpyWfs)):
            topic, msgtype = f"bench/{name}", f"wavedriver_msgs/msg/{name}"
            pub = node.create_publisher(cls, topic, qos)
            sink = node.create_subscription(cls, topic, lambda _: None, qos, raw=True)  # matched, never spun
            while pub.get_subscription_count() < 1:
                time.sleep(0.01)
            build_typed = per_message_us(lambda i: pub.publish(rclpy_msg(i, values)), args.repeat)
            build_wire = per_message_us(lambda i: pub.publish(messages.encode(wire_msg(i, values))), args.repeat)
            node.destroy_subscription(sink)
            data = serialize_message(rclpy_msg(7, values))
            takes = []
            for raw, decode in ((False, lambda m: m), (True, lambda m, t=msgtype: messages.decode(m, t))):
                sub = PolledSubscription(node, cls, topic, qos, raw=raw)
                while pub.get_subscription_count() < 1:
                    time.sleep(0.01)
                takes.append(take_us(pub, sub, data, decode, args.batch))
                sub.destroy()
                while pub.get_subscription_count():
                    time.sleep(0.01)
            take_typed, take_wire = takes
            print(f"{name} ({len(data)} B): build + publish  rclpy {build_typed:5.1f}  wire {build_wire:5.1f}  "
                  f"(rclpy / wire {build_typed / build_wire:.2f});  take  rclpy {take_typed:5.1f}  "
                  f"wire {take_wire:5.1f}  (rclpy / wire {take_typed / take_wire:.2f})")
            node.destroy_publisher(pub)
    finally:
        node.destroy_node()
        rclpy.shutdown()


if __name__ == "__main__":
    main()
