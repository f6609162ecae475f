"""Shared fixtures: every ROS process a test starts stays on loopback and on its own domain.

Test tiers (markers registered in pyproject.toml): a test is ``graph`` when its module's code uses
ROS (see :func:`module_uses_ros`) or it takes ``ros_env`` or ``ros_context``, ``browser`` when its
module says so, and ``unit`` otherwise.  A tier marker set on a test or module by hand wins, so a
ROS-free test in a ROS module can say ``@pytest.mark.unit``.  ``make test-fast`` runs ``-m unit``.
"""
from __future__ import annotations

import ast
import functools
import io
import itertools
import os
import re
import shutil
import subprocess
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
    """A copy of the environment with a new ROS_DOMAIN_ID (100-201) and loopback-only discovery."""
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(100 + _WORKER * _DOMAIN_BLOCK + next(_domain_ids) % _DOMAIN_BLOCK)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env.setdefault("MPLBACKEND", "Agg")
    return env


@pytest.fixture
def ros_env() -> dict[str, str]:
    return fresh_ros_env()


@pytest.fixture
def ros_context():
    """An rclpy context of the test's own, on a fresh test domain (loopback only)."""
    import rclpy

    ctx = rclpy.Context()
    rclpy.init(context=ctx, domain_id=int(fresh_ros_env()["ROS_DOMAIN_ID"]))
    yield ctx
    rclpy.shutdown(context=ctx)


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
    """Give every test one tier marker, unless the test or its module already carries one."""
    for item in items:
        if any(item.get_closest_marker(tier) for tier in TIERS):
            continue
        fixtures = getattr(item, "fixturenames", ())
        ros = "ros_env" in fixtures or "ros_context" in fixtures or module_uses_ros(Path(item.path))
        item.add_marker(pytest.mark.graph if ros else pytest.mark.unit)
