"""Each wavedriver_msgs type crosses real DDS between two separate processes with its fields intact."""
from __future__ import annotations

import subprocess
import sys
import textwrap

import pytest

pytestmark = pytest.mark.graph

pytest.importorskip("rclpy")

SAMPLES = textwrap.dedent(
    """
    from geometry_msgs.msg import Vector3
    from wavedriver_msgs.msg import (ActuatorCommand, LgsState, LoopTelemetry, ModalCoefficients,
                                     WfsMeasurement)

    def samples():
        m = ModalCoefficients(frame=7, basis="eac1_ptt+noll2-4", first_mode=0,
                              coefficients=[1e-12, -2.5e-12, 3.25e-11])
        m.header.stamp.sec, m.header.stamp.nanosec, m.header.frame_id = 12, 500, "pupil"
        w = WfsMeasurement(sensor_id="lgs_wfs", wfs_type="zwfs", frame=3, basis="eac1_ptt",
                           first_mode=0, coefficients=[1e-12, 2e-12], noiseless_coefficients=[0.5e-12, 1e-12],
                           photons_per_frame=1.5e9, exposure_time=0.01, photon_noise=True)
        s = LgsState(frame=9, position=Vector3(x=1.0, y=-2.0, z=3.5), velocity=Vector3(x=1e-3, y=0.0, z=-1e-4),
                     range=4.2e7, photon_flux=3.0e11, apparent_magnitude=-5.0, tip_tilt_focus=[1e-9, -1e-9, 2e-10])
        a = ActuatorCommand(actuator=ActuatorCommand.HBDM, frame=11, basis="eac1_ptt+noll2-4", first_mode=0,
                            command=[1e-12] * 114)
        t = LoopTelemetry(loop_id="hbdm", controller_type="integrator", frame=5, rate_hz=100.0,
                          gain=[0.4, 0.5], leak=[0.99, 0.999], measured_rms=2e-11, command_rms=1e-10)
        return {"/t/modal": m, "/t/wfs": w, "/t/lgs": s, "/t/cmd": a, "/t/tel": t}
    """
)

PUBLISHER = SAMPLES + textwrap.dedent(
    """
    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    rclpy.init()
    node = rclpy.create_node("roundtrip_publisher")
    qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    msgs = samples()
    pubs = {topic: node.create_publisher(type(msg), topic, qos) for topic, msg in msgs.items()}
    def tick():
        for topic, msg in msgs.items():
            pubs[topic].publish(msg)
    node.create_timer(0.05, tick)
    rclpy.spin(node)
    """
)

SUBSCRIBER = SAMPLES + textwrap.dedent(
    """
    import sys
    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    rclpy.init()
    node = rclpy.create_node("roundtrip_subscriber")
    qos = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
    expected = samples()
    got = {}
    for topic, msg in expected.items():
        node.create_subscription(type(msg), topic, lambda m, t=topic: got.setdefault(t, m), qos)
    while len(got) < len(expected):
        rclpy.spin_once(node, timeout_sec=0.1)
    for topic in expected:
        ok = got[topic] == expected[topic]
        print(topic, "intact" if ok else "CHANGED: " + repr(got[topic]))
    sys.exit(0 if all(got[t] == expected[t] for t in expected) else 1)
    """
)


def test_every_message_type_round_trips_between_processes(ros_env):
    pub = subprocess.Popen([sys.executable, "-c", PUBLISHER], env=ros_env,
                           stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        sub = subprocess.run([sys.executable, "-c", SUBSCRIBER], env=ros_env, capture_output=True,
                             text=True, timeout=60)
    finally:
        pub.terminate()
        pub.wait(timeout=10)
    assert sub.returncode == 0, sub.stdout + sub.stderr
    lines = sub.stdout.split("\n")
    for topic in ("/t/modal", "/t/wfs", "/t/lgs", "/t/cmd", "/t/tel"):
        assert f"{topic} intact" in lines
