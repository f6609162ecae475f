"""The graph as a ROS 2 user meets it: a plain rclpy probe beside a running graph, namespaces, the manifest."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

pytest.importorskip("rclpy")

import rclpy  # noqa: E402
from lifecycle_msgs.srv import GetState  # noqa: E402
from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue  # noqa: E402
from rcl_interfaces.srv import GetParameters, SetParameters  # noqa: E402
from rclpy.duration import Duration  # noqa: E402
from rclpy.parameter import Parameter as RclpyParameter  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from std_msgs.msg import Header  # noqa: E402
from wavedriver_msgs.msg import LoopTelemetry, ModalCoefficients, RunStatus  # noqa: E402

from graph_runs import FAST_NGS, launch, read_bag, start  # noqa: E402
from wavedriver_sim.bag.read import iter_raw  # noqa: E402
from wavedriver_sim.graph import manifest  # noqa: E402
from wavedriver_sim.graph.messages import typestore  # noqa: E402

pytestmark = pytest.mark.graph

# A composed run that outlasts a probe test at any speed (the test stops it with SIGINT); 2 subframes keep its
# disturbance series small (3000 s x 100 Hz x 2 x 114 modes in float32: 270 MB).
LONG_RUN = ("default", "--duration", "3000", "--set", "/**.subframes=2")
NODES = ("recorder", "lgs_spacecraft", "lgs_wfs", "pl_wfs", "m1_metrology_loop", "hbdm_loop", "telescope")
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=rclpy.qos.DurabilityPolicy.TRANSIENT_LOCAL)


class Probe:
    """A plain rclpy node on sim time, with blocking service calls."""

    def __init__(self, env: dict[str, str]):
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=int(env["ROS_DOMAIN_ID"]))
        self.node = rclpy.create_node("probe", context=self.context,
                                      parameter_overrides=[RclpyParameter("use_sim_time", value=True)])
        self.executor = rclpy.executors.SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.status: list[RunStatus] = []
        self.node.create_subscription(RunStatus, "/run_status", self.status.append, LATCHED)

    def spin_until(self, done, timeout_s: float = 60.0) -> None:
        deadline = time.monotonic() + timeout_s
        while not done():
            assert time.monotonic() < deadline, "probe: timed out"
            self.executor.spin_once(timeout_sec=0.05)

    def call(self, srv_type, name: str, request, resend_s: float = 2.0):
        """The reply to ``request``, an idempotent one: it is sent again every ``resend_s`` without a reply, as
        Fast DDS drops a reply while the server has not matched a new client's reply reader."""
        client = self.node.create_client(srv_type, name)
        assert client.wait_for_service(timeout_sec=30), name
        futures: list = []
        deadline = time.monotonic() + 60.0
        while not any(f.done() for f in futures):
            assert time.monotonic() < deadline, f"probe: no reply from {name}"
            futures.append(client.call_async(request))
            resend_at = time.monotonic() + resend_s
            while not any(f.done() for f in futures) and time.monotonic() < resend_at:
                self.executor.spin_once(timeout_sec=0.05)
        return next(f for f in futures if f.done()).result()

    def close(self) -> None:
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)


def _double(name: str, value: float) -> Parameter:
    return Parameter(name=name, value=ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=value))


def test_probe_beside_a_running_graph(tmp_path, ros_env):
    """Lifecycle states, sim time everywhere, read-only start-up parameters, a run-time gain, a late subscriber."""
    proc = start(ros_env, tmp_path / "bag", *LONG_RUN, "--composed", *FAST_NGS,
                 "--set", "hbdm_loop.gain=1.0", "--set", "hbdm_loop.leak=0.97", "--set", "hbdm_loop.ttf_gain=0.3",
                 "--set", "hbdm_loop.m1_compensation=none")  # the command is then the integrator's (checked below)
    probe = Probe(ros_env)
    try:
        probe.spin_until(lambda: any(s.state == RunStatus.RUNNING for s in probe.status), timeout_s=120)
        for name in NODES:
            assert probe.call(GetState, f"/{name}/get_state", GetState.Request()).current_state.label == "active"
            got = probe.call(GetParameters, f"/{name}/get_parameters", GetParameters.Request(names=["use_sim_time"]))
            assert got.values[0].bool_value is True, name
        residuals: list[ModalCoefficients] = []
        probe.node.create_subscription(ModalCoefficients, "/telescope/residual", residuals.append,
                                       QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
        # The probe's own sim-time clock follows the telescope's /clock: in a callback of the newest residual
        # (best effort, depth 1, as the clock: a probe that lags skips frames on both), now() is a frame end,
        # and within one frame of the message's stamp.
        stamps: list[tuple[int, int]] = []  # (stamp, probe's now()) ns
        probe.node.create_subscription(
            ModalCoefficients, "/telescope/residual",
            lambda m: stamps.append((m.header.stamp.sec * 10**9 + m.header.stamp.nanosec,
                                     probe.node.get_clock().now().nanoseconds)),
            QoSProfile(depth=1, reliability=ReliabilityPolicy.BEST_EFFORT))
        subscribed_at = probe.status[-1].frame
        probe.spin_until(lambda: len(residuals) >= 5 and len(stamps) >= 5)
        # Late joiner: no backlog, the first frame it gets is the current one or later.
        assert residuals[0].frame >= subscribed_at - 1, (residuals[0].frame, subscribed_at)
        assert all(now % 10_000_000 == 0 for _, now in stamps), stamps
        assert min(abs(now - stamp) for stamp, now in stamps) <= 10_000_000, stamps
        # A start-up parameter is read-only; a loop gain takes effect at run time; out of range is refused.
        refused = probe.call(SetParameters, "/telescope/set_parameters",
                             SetParameters.Request(parameters=[_double("duration_s", 5.0)])).results[0]
        assert not refused.successful and "read-only" in refused.reason
        bad = probe.call(SetParameters, "/hbdm_loop/set_parameters",
                         SetParameters.Request(parameters=[_double("gain", 7.0)])).results[0]
        assert not bad.successful
        telemetry: list[LoopTelemetry] = []
        probe.node.create_subscription(LoopTelemetry, "/hbdm/telemetry", telemetry.append, 10)
        probe.spin_until(lambda: len(telemetry) >= 1)
        assert telemetry[-1].gain[0] == pytest.approx(1.0)
        ok = probe.call(SetParameters, "/hbdm_loop/set_parameters",
                        SetParameters.Request(parameters=[_double("gain", 0.6)])).results[0]
        assert ok.successful, ok.reason
        # Windows closed before the set may still be queued for the probe (it lags a composed graph): the new
        # gain shows once they are through, and every window after it keeps it.
        probe.spin_until(lambda: telemetry[-1].gain[0] == pytest.approx(0.6))
        first_new = len(telemetry) - 1
        probe.spin_until(lambda: len(telemetry) >= first_new + 3)
        assert all(t.gain[0] == pytest.approx(0.6) and t.gain[-1] == pytest.approx(0.3)
                   for t in telemetry[first_new:]), [(t.frame, t.gain[0]) for t in telemetry[first_new:]]
        switched_by = telemetry[-1].frame  # the bag then holds 20 more frames at the new gain
        probe.spin_until(lambda: telemetry[-1].frame > switched_by + 20)
    finally:
        probe.close()
        proc.send_signal(signal.SIGINT)
        proc.communicate(timeout=60)
    # In the bag: the command follows c_k = leak c_{k-1} + g m_k with g 1.0 up to one frame, 0.6 from the next on.
    store = typestore()
    cmds = {m.frame: np.asarray(m.command[:111]) for m in (store.deserialize_cdr(d, t) for _, t, _, d in
                                                          iter_raw(tmp_path / "bag", ["/hbdm/command"]))}
    meas = {m.frame: np.asarray(m.coefficients[:111]) for m in (store.deserialize_cdr(d, t) for _, t, _, d in
                                                               iter_raw(tmp_path / "bag", ["/lgs_wfs/measurement"]))}
    frames = sorted(set(cmds) & set(meas))[1:]
    gains = np.array([np.median((cmds[k] - 0.97 * cmds[k - 1]) / meas[k]) for k in frames])
    assert set(np.round(gains, 6)) == {1.0, 0.6}
    switch = int(np.argmax(np.isclose(gains, 0.6)))
    assert np.allclose(gains[:switch], 1.0) and np.allclose(gains[switch:], 0.6)


# A plain rclpy reader of every manifest topic (reliable), for the test to stop (SIGSTOP): it then never
# acknowledges anything the graph publishes.
STUCK_READER = textwrap.dedent("""
    import rclpy
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from wavedriver_sim.graph import manifest
    from wavedriver_sim.graph.node import message_class
    rclpy.init()
    node = rclpy.create_node("stuck_reader")
    subs = [node.create_subscription(message_class(t.msgtype), "/" + t.name, lambda m: None,
                                     QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
            for t in manifest.load().topics]
    print("subscribed", flush=True)
    while True:
        rclpy.spin_once(node, timeout_sec=0.1)
""")


def test_a_reader_that_never_acknowledges_delays_a_composed_stop_only_by_the_shared_wait(tmp_path, ros_env):
    """Every node of the composed process waits for its readers' acknowledgements, within one shared
    ACK_TIMEOUT_S: the process stops inside the launcher's grace (10 s), warns, and closes the bag."""
    reader = subprocess.Popen([sys.executable, "-c", STUCK_READER], env=ros_env, stdout=subprocess.PIPE, text=True)
    proc = None
    try:
        assert reader.stdout.readline().strip() == "subscribed"
        proc = start(ros_env, tmp_path / "bag", *LONG_RUN, "--composed", *FAST_NGS)
        probe = Probe(ros_env)
        try:
            probe.spin_until(lambda: any(s.state == RunStatus.RUNNING for s in probe.status), timeout_s=120)
        finally:
            probe.close()
        os.kill(reader.pid, signal.SIGSTOP)
        time.sleep(0.5)  # frames it will never acknowledge
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=60)
    finally:
        reader.kill()
        reader.communicate()
        if proc is not None and proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 130, err
    assert "did not stop within" not in err, err
    log = (Path(err.split("logs in ", 1)[1].split()[0]) / "composed.log").read_text()
    assert "messages not acknowledged within" in log, log[-3000:]
    assert read_bag(tmp_path / "bag").streams["/telescope/residual"].n_frames > 0


def _ns_run(env, bag: Path, *args: str) -> subprocess.Popen:
    return start(env, bag, "m1_only", "--duration", "8", *args)


def test_two_namespaced_graphs_in_one_domain_match_a_plain_run(tmp_path, ros_env):
    plain = launch(ros_env, tmp_path / "plain", "m1_only", "--duration", "8", "--composed")
    assert plain.returncode == 0, plain.stderr
    runs = {ns: _ns_run(ros_env, tmp_path / ns, "--namespace", ns, *(["--composed"] if ns == "a" else []))
            for ns in ("a", "b")}
    outs = {ns: p.communicate(timeout=180) for ns, p in runs.items()}
    for ns, p in runs.items():
        assert p.returncode == 0, outs[ns][1]
        assert f"ROS_DOMAIN_ID {ros_env['ROS_DOMAIN_ID']}, namespace /{ns}" in outs[ns][1].splitlines()[0]
    reference = read_bag(tmp_path / "plain")
    for ns in ("a", "b"):
        bag = read_bag(tmp_path / ns)
        assert {t for t in bag.topic_counts if not t.startswith(f"/{ns}/")} == set(), bag.topic_counts
        for topic in ("telescope/residual", "m1/command"):
            np.testing.assert_array_equal(bag.streams[f"/{ns}/{topic}"].values,
                                          reference.streams[f"/{topic}"].values, err_msg=topic)


def test_renamed_node_still_starts(tmp_path, ros_env):
    run = launch(ros_env, tmp_path / "bag", "m1_only", "--duration", "2", "--node-name", "m1_metrology_loop=metro",
                 "--node-name", "telescope=scope", timeout=120)
    assert run.returncode == 0, run.stderr
    assert read_bag(tmp_path / "bag").streams["/telescope/residual"].n_frames == 20


def test_a_manifest_copy_with_one_extra_topic_records_it(tmp_path, ros_env):
    """A user's topic declared in a copy of the manifest is recorded, published by a plain rclpy node."""
    graph = yaml.safe_load(manifest.default_path().read_text())
    graph["topics"]["user/marker"] = {"type": "std_msgs/msg/Header", "producer": "external", "per": "none",
                                      "qos": "telemetry"}
    path = tmp_path / "graph.yaml"
    path.write_text(yaml.safe_dump(graph))
    probe = Probe(ros_env)
    pub = probe.node.create_publisher(Header, "/user/marker", 10)
    proc = start(ros_env, tmp_path / "bag", "m1_only", "--duration", "20", "--manifest", str(path))
    try:
        # The recorder subscribes when it is configured, before the run starts (the run itself may take
        # only 0.2 s: a probe waiting for a RUNNING status could see COMPLETE first), and it records until
        # the telescope's COMPLETE: markers it has acknowledged by then are in the bag.
        probe.spin_until(lambda: pub.get_subscription_count() >= 1, timeout_s=120)
        for _ in range(3):
            msg = Header(frame_id="marker")
            msg.stamp = probe.node.get_clock().now().to_msg()
            pub.publish(msg)
        assert pub.wait_for_all_acked(Duration(seconds=30))
        _, err = proc.communicate(timeout=120)
    finally:
        probe.close()
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    marks = list(iter_raw(tmp_path / "bag", ["/user/marker"]))
    assert len(marks) == 3


def test_foxglove_port_in_use_is_refused_before_any_node_starts(tmp_path, ros_env):
    import socket

    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        run = launch(ros_env, tmp_path / "bag", "m1_only", "--duration", "2", "--foxglove",
                     "--foxglove-port", str(port), timeout=60)
    assert run.returncode == 2 and str(port) in run.stderr, run.stderr
    assert "[launch] ROS_DOMAIN_ID" not in run.stderr and not (tmp_path / "bag").exists()


def test_a_killed_launcher_takes_its_graph_down_and_leaves_a_readable_bag(tmp_path, ros_env):
    """SIGKILL of the launcher: its node processes get SIGTERM (no orphan graph stays on the domain)."""
    proc = start(ros_env, tmp_path / "bag", "m1_only", "--duration", "3000")
    probe = Probe(ros_env)
    try:
        probe.spin_until(lambda: any(s.state == RunStatus.RUNNING for s in probe.status), timeout_s=120)
    finally:
        probe.close()
    run_dir = proc.stderr.readline().rsplit("logs in ", 1)[1].strip()
    graph = manifest.load()
    policies = {}
    for pid in subprocess.run(["pgrep", "-f", run_dir], capture_output=True, text=True).stdout.split():
        executable = Path(Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")[1].decode()).name
        policies[executable] = os.sched_getscheduler(int(pid))
    assert policies == {n.executable: os.SCHED_BATCH if n.scheduling == "batch" else os.SCHED_OTHER
                        for n in graph.nodes if n.name in ("recorder", "m1_metrology_loop", "telescope")}
    proc.kill()
    proc.wait()
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline:
        left = subprocess.run(["pgrep", "-f", run_dir], capture_output=True, text=True).stdout.split()
        if not left:
            break
        time.sleep(0.2)
    assert not left, f"node processes of {run_dir} outlived their launcher"
    assert read_bag(tmp_path / "bag").streams["/telescope/residual"].n_frames > 0


def test_in_process_delivery_records_the_same_bytes_as_dds(tmp_path, ros_env):
    """A composed run with in-process delivery (the default) and one over DDS (WAVEDRIVER_INPROC=0): the same
    seed gives the same messages on every topic, byte for byte and in the same order (messages of different
    topics with the same stamp may interleave otherwise)."""
    args = ["default", "--duration", "3", *FAST_NGS, "--composed"]
    bus = launch(ros_env, tmp_path / "bus", *args)
    dds = launch({**ros_env, "WAVEDRIVER_INPROC": "0"}, tmp_path / "dds", *args)
    assert bus.returncode == 0 and dds.returncode == 0, (bus.stderr, dds.stderr)
    def per_topic(bag):
        out: dict[str, list] = {}
        for topic, _, t_ns, data in iter_raw(bag):
            if topic != "/diagnostics":
                out.setdefault(topic, []).append((t_ns, bytes(data)))
        return out

    a, b = per_topic(tmp_path / "bus"), per_topic(tmp_path / "dds")
    assert sum(map(len, a.values())) > 1000 and a == b


def test_a_probe_beside_a_composed_graph_receives_every_topic(tmp_path, ros_env):
    """In-process delivery still publishes on DDS for a reader outside the process: a plain rclpy probe that
    subscribes to every topic of the run (late, with the topic's own QoS class) receives each of them."""
    from wavedriver_sim.graph.node import message_class, qos_profile

    proc = start(ros_env, tmp_path / "bag", *LONG_RUN, "--composed", *FAST_NGS)
    probe = Probe(ros_env)
    try:
        probe.spin_until(lambda: any(s.state == RunStatus.RUNNING for s in probe.status), timeout_s=120)
        graph = manifest.load()
        wanted = [t for t in graph.topics if t.when.text in ("always", "wavedriver") and t.name != "clock"
                  and t.producers != ("external",)]
        got: dict[str, int] = {t.name: 0 for t in wanted}
        for t in wanted:
            probe.node.create_subscription(message_class(t.msgtype), "/" + t.name,
                                           lambda _m, name=t.name: got.__setitem__(name, got[name] + 1),
                                           qos_profile(graph.qos[t.qos]))
        probe.spin_until(lambda: all(got.values()), timeout_s=90)
    finally:
        probe.close()
        proc.send_signal(signal.SIGINT)
        proc.communicate(timeout=60)
    assert all(got.values()), got
