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
    (cost,) = doc["recording_cost"]
    assert cost["recorded_over_unrecorded"] == cost["pair_ratios"][0] == \
        recorded["real_time_factor"] / unrecorded["real_time_factor"]
    assert cost["interval"] is None  # one pair says nothing about the median's spread
    # the physics alone (no ROS) costs less than the graph's frame: the overhead is above 1
    physics = doc["physics_ms_per_frame"]["mean"]
    (overhead,) = doc["overhead"]
    assert 0 < physics < recorded["ms_per_frame"] and overhead["graph_over_physics"] > 1


def test_median_interval_holds_the_median_as_often_as_it_says(monkeypatch):
    import numpy as np

    monkeypatch.syspath_prepend(str(REPO / "benchmarks"))
    from graph import median_interval

    assert median_interval([1.0, 2.0, 3.0, 4.0]) is None  # 4 pairs cannot reach 90 %
    low, high, coverage = median_interval([5.0, 1.0, 4.0, 2.0, 3.0])
    assert (low, high) == (1.0, 5.0) and coverage == 1 - 2 / 32
    rng = np.random.default_rng(3)
    for n in (5, 8, 12):  # a skewed distribution, median log(2): the interval holds it at least as often as claimed
        hits, claimed = 0, None
        for _ in range(4000):
            low, high, claimed = median_interval(list(rng.exponential(size=n)))
            hits += low <= np.log(2) <= high
        assert hits / 4000 >= claimed - 0.015
