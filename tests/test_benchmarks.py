"""benchmarks/graph.py on a real launch: the figures it prints are read from the telescope's own log line."""
import re
import subprocess
import sys

import pytest

from conftest import REPO

pytestmark = pytest.mark.graph

GRAPH_BENCHMARK = [sys.executable, str(REPO / "benchmarks" / "graph.py")]


def test_graph_benchmark_reports_a_real_composed_run(ros_env):
    proc = subprocess.run([*GRAPH_BENCHMARK, "--scenario", "m1_only", "--duration", "20", "--mode", "composed",
                           "--no-recording-cost"],
                          env=ros_env, capture_output=True, text=True, timeout=120, cwd=REPO)
    assert proc.returncode == 0, proc.stderr
    line = re.search(r"composed \(one process\): ([\d.]+) ms per lockstep frame, real-time factor ([\d.]+)x steady "
                     r"\(([\d.]+)x incl\. ([\d.]+) s start-up/shutdown\)", proc.stdout)
    assert line is not None, proc.stdout
    ms_per_frame, steady, overall, startup = map(float, line.groups())
    assert ms_per_frame > 0 and steady > 0 and startup > 0
    assert overall < steady  # the whole wall time includes the start-up the steady rate leaves out


def test_graph_benchmark_refuses_a_bad_repeat_before_running(ros_env):
    proc = subprocess.run([*GRAPH_BENCHMARK, "--repeat", "0"], env=ros_env, capture_output=True, text=True,
                          timeout=60, cwd=REPO)
    assert proc.returncode == 2 and "--repeat must be >= 1" in proc.stderr
    assert "real-time factor" not in proc.stdout


def test_graph_benchmark_json_holds_the_runs_and_the_machine(ros_env):
    import json

    proc = subprocess.run([*GRAPH_BENCHMARK, "--scenario", "m1_only", "--duration", "10", "--mode", "composed",
                           "--json"], env=ros_env, capture_output=True, text=True, timeout=180, cwd=REPO)
    assert proc.returncode == 0, proc.stderr
    doc = json.loads(proc.stdout)
    assert "real-time factor" in proc.stderr  # the run's line goes to stderr
    assert doc["machine"]["cores"] >= 1 and re.fullmatch(r"\d{4}-\d\d-\d\d", doc["machine"]["date"])
    recorded, unrecorded = doc["runs"]  # the recording cost: the same mode without the recorder
    assert recorded["mode"] == unrecorded["mode"] == "composed" and recorded["recorded"] and not unrecorded["recorded"]
    assert recorded["real_time_factor"] > recorded["real_time_factor_with_startup"] > 0
    assert doc["recording_cost"][0]["recorded_over_unrecorded"] > 0
    # the physics alone (no ROS) costs less than the graph's frame: the overhead is above 1
    physics = doc["physics_ms_per_frame"]["mean"]
    (overhead,) = doc["overhead"]
    assert 0 < physics < recorded["ms_per_frame"] and overhead["graph_over_physics"] > 1
