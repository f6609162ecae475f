"""Shared fixtures and helpers: every ROS process a test starts stays on loopback and on its own domain.

Test tiers (markers registered in pyproject.toml): every test module declares its tier with
``pytestmark = pytest.mark.unit | graph | browser`` (docs/testing.md).  Collection fails for a module that
declares none, and for a ``unit`` module whose code uses ROS (:func:`module_uses_ros`: rclpy, the
``ros_env`` / ``ros_context`` fixtures, graph runs).  ``make test-fast`` runs ``-m unit``.
"""
from __future__ import annotations

import ast
import functools
import io
import itertools
import os
import re
import shutil
import socket
import subprocess
import time
import tokenize
from pathlib import Path

import pytest

from wavedriver_sim.graph import dds_env

REPO = Path(__file__).resolve().parents[1]
dds_env.apply_defaults(os.environ)  # this process's own rclpy (probes, subscribers) as the graph's processes
# Test domains 100-201: one block per pytest-xdist worker (the whole range without xdist), so
# parallel workers never share a domain; the start inside the block varies with the process.
_WORKER = int(os.environ.get("PYTEST_XDIST_WORKER", "gw0").removeprefix("gw"))
_DOMAIN_BLOCK = 102 // int(os.environ.get("PYTEST_XDIST_WORKER_COUNT", "1"))
_domain_ids = itertools.count(os.getpid() % _DOMAIN_BLOCK)


def fresh_ros_env() -> dict[str, str]:
    """A copy of the environment with a new ROS_DOMAIN_ID (100-201), loopback-only discovery and unbuffered
    Python output."""
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(100 + _WORKER * _DOMAIN_BLOCK + next(_domain_ids) % _DOMAIN_BLOCK)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.setdefault("MPLBACKEND", "Agg")
    env.setdefault("PYTHONUNBUFFERED", "1")  # a child's lines reach the test as it prints them
    return env


@pytest.fixture
def ros_env() -> dict[str, str]:
    return fresh_ros_env()


def free_port() -> int:
    """A TCP port free on 127.0.0.1 now (for a server a test starts)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def write_bag(path: Path, types: dict[str, str], messages, *, qos: dict | None = None, custom: dict | None = None,
              writer=None, flush_every: int = 0, **writer_args):
    """A bag written with the project's writer: ``types`` topic -> msgtype (one connection each, in order),
    ``messages`` (topic, log time ns, CDR bytes), ``qos`` topic -> offered profile, ``custom`` custom_data;
    ``writer``: the writer class (BagWriter), ``flush_every``: messages between two ``flush`` calls (0: none)."""
    from wavedriver_sim.bag.write import BagWriter

    with (writer or BagWriter)(path, **writer_args) as w:
        for key, value in (custom or {}).items():
            w.set_custom_data(key, value)
        conns = {topic: w.add_connection(topic, msgtype, offered_qos_profiles=[(qos or {})[topic]] if topic in
                                         (qos or {}) else ()) for topic, msgtype in types.items()}
        for k, (topic, t_ns, data) in enumerate(messages, 1):
            w.write(conns[topic], t_ns, data)
            if flush_every and k % flush_every == 0:
                w.flush()
    return w


@pytest.fixture
def ros_context():
    """An rclpy context of the test's own, on a fresh test domain (loopback only)."""
    import rclpy

    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=int(fresh_ros_env()["ROS_DOMAIN_ID"]))
    yield ctx
    rclpy.shutdown(context=ctx)


class RosListener:
    """A plain rclpy node (no project code) on the domain of ``env``, subscribed to ``topic`` (``msg_class``,
    the ROS default QoS: depth ``depth``, reliable, volatile) and spinning in a thread; ``got`` holds
    (receive time, steady clock, message) per message.  :meth:`close` when done."""

    def __init__(self, env: dict[str, str], topic: str, msg_class, depth: int = 10):
        import threading

        import rclpy

        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=int(env["ROS_DOMAIN_ID"]))
        self.node = rclpy.create_node("test_listener", context=self.context)
        self.got: list = []
        self.node.create_subscription(msg_class, topic, lambda m: self.got.append((time.monotonic(), m)), depth)
        self.executor = rclpy.executors.SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        while not self._stop.is_set():
            self.executor.spin_once(timeout_sec=0.05)

    def close(self) -> None:
        import rclpy

        self._stop.set()
        self._thread.join(5)
        self.node.destroy_node()
        rclpy.shutdown(context=self.context)


@pytest.fixture(scope="session", autouse=True)
def _children_tmpdir(tmp_path_factory) -> None:
    """TMPDIR of every process a test starts (the launcher's run logs among them): inside pytest's
    base temp directory, which pytest prunes, not /tmp."""
    os.environ["TMPDIR"] = str(tmp_path_factory.mktemp("children"))


#: ``BPMNumerics`` fields of the lantern tests' coarse BPM (128 x 1.2 um grid, 12 um steps), one set so that
#: their entries in ``lantern_cache`` are shared.  A dict: importing the lantern here would load hcipy in
#: every pytest process.
LANTERN_TEST_NUMERICS = {"grid_size": 128, "pixel": 1.2e-6, "step": 12e-6, "absorber_width": 8e-6}


@pytest.fixture(scope="session")
def lantern_cache(tmp_path_factory) -> Path:
    """One photonic-lantern transfer-matrix cache for the session's lantern tests, so a coarse BPM run that
    two modules need runs once (shared by the xdist workers: cache entries are written atomically)."""
    base = tmp_path_factory.getbasetemp()
    path = (base.parent if "PYTEST_XDIST_WORKER" in os.environ else base) / "lantern-cache"
    path.mkdir(exist_ok=True)
    return path


def replay_bag(path: Path, n: int, frame_ns: int, **writer_args) -> Path:
    """A bag to replay, written from rclpy messages: residual frames 0..n-1 stamped (k+1) frames (KEEP_ALL
    lockstep QoS), a latched scenario string at 0 and a recorded /clock every frame."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    from rclpy.serialization import serialize_message
    from rosgraph_msgs.msg import Clock
    from std_msgs.msg import String
    from wavedriver_msgs.msg import ModalCoefficients

    lockstep = QoSProfile(history=HistoryPolicy.KEEP_ALL, reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.VOLATILE)
    latched = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)
    types = {"/telescope/residual": "wavedriver_msgs/msg/ModalCoefficients",
             "/wavedriver/scenario": "std_msgs/msg/String", "/clock": "rosgraph_msgs/msg/Clock"}
    messages = [("/wavedriver/scenario", 0, serialize_message(String(data='{"seed": 5}')))]
    for k in range(n):
        t = (k + 1) * frame_ns
        m = ModalCoefficients(frame=k, basis="b", coefficients=[k * 1e-12, 1e-12])
        m.header.stamp.sec, m.header.stamp.nanosec = divmod(t, 1_000_000_000)
        c = Clock()
        c.clock.sec, c.clock.nanosec = divmod(t, 1_000_000_000)
        messages += [("/clock", t, serialize_message(c)), ("/telescope/residual", t, serialize_message(m))]
    write_bag(path, types, messages, qos={"/telescope/residual": lockstep, "/wavedriver/scenario": latched,
                                          "/clock": lockstep}, **writer_args)
    return path


def pytest_sessionfinish(session, exitstatus) -> None:
    """Once the whole run is over (in the xdist controller, after every worker): Fast DDS's own
    ``fastdds shm clean`` removes the shared-memory segments (about 0.55 MB of /dev/shm each) of the
    processes that were killed on purpose (killed node, killed launcher, timed-out sweep points). It
    removes only files whose owner's lock is free."""
    if hasattr(session.config, "workerinput") or shutil.which("fastdds") is None:
        return
    subprocess.run(["fastdds", "shm", "clean"], capture_output=True, timeout=60, check=False)


# ---- test tiers: `unit` (no ROS), `graph` (rclpy / ROS processes), `browser` (a real Chromium) ----
TIERS = ("unit", "graph", "browser")
ROS_NAMES = frozenset({"rclpy", "graph_runs", "fresh_ros_env", "ros_env", "ros_context"})
ROS_CODE_IN_STRING = re.compile(r"^\s*(?:import|from)\s+rclpy\b", re.MULTILINE)


@functools.cache
def module_uses_ros(path: Path) -> bool:
    """Whether a test module's code (not its comments or docstrings) touches ROS.

    True if the module names ``rclpy``, ``graph_runs``, ``fresh_ros_env``, ``ros_env`` or ``ros_context`` as
    code (an import, a call, a fixture argument), calls ``importorskip("rclpy...")``, or holds Python source
    in a string that imports rclpy (a script run in a subprocess)."""
    tokens = [t for t in tokenize.generate_tokens(io.StringIO(path.read_text()).readline)
              if t.type not in (tokenize.COMMENT, tokenize.NL, tokenize.NEWLINE, tokenize.INDENT, tokenize.DEDENT)]
    for i, tok in enumerate(tokens):
        if tok.type == tokenize.NAME and tok.string in ROS_NAMES:
            return True
        if tok.type == tokenize.STRING and "rclpy" in tok.string:
            try:
                value = ast.literal_eval(tok.string)
            except (ValueError, SyntaxError):  # f-strings: not literals
                continue
            if not isinstance(value, str):
                continue
            if ROS_CODE_IN_STRING.search(value):
                return True
            if (value.split(".")[0] == "rclpy" and i >= 2 and tokens[i - 1].string == "("
                    and tokens[i - 2].string == "importorskip"):
                return True
    return False


def pytest_collection_modifyitems(config, items):
    """Every test module declares exactly one tier (``pytestmark``); a unit module must not use ROS."""
    checked: dict[Path, str] = {}
    for item in items:
        path = Path(item.path)
        if path not in checked:
            marks = getattr(item.module, "pytestmark", [])
            marks = marks if isinstance(marks, list) else [marks]
            tiers = [m.name for m in marks if m.name in TIERS]
            if len(tiers) != 1:
                raise pytest.UsageError(f"{path.name}: declare one test tier, pytestmark = pytest.mark.<tier> with "
                                        f"<tier> one of {', '.join(TIERS)} (found {tiers or 'none'})")
            if tiers[0] == "unit" and module_uses_ros(path):
                raise pytest.UsageError(f"{path.name} uses ROS (rclpy, ros_env, ros_context or graph runs) but "
                                        "declares the unit tier: declare pytest.mark.graph")
            checked[path] = tiers[0]
