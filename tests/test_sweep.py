"""``wavedriver sweep`` on real dask clusters with real graph runs (m1_only, 5 s simulated per point).

Launches are counted from outside the sweep: every ``wavedriver launch`` makes one
``wavedriver-run-*`` log directory under TMPDIR, and each sweep here runs with a TMPDIR of its own.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from conftest import REPO, fresh_ros_env
from wavedriver_sim.batch.sweep import grid_points, parse_grid, parse_seeds
from wavedriver_sim.errors import InputError
from wavedriver_sim.graph.launch.plan import BLAS_THREAD_VARS

pytestmark = pytest.mark.graph

SWEEP = [sys.executable, "-m", "wavedriver_sim.cli.sweep"]
ONE_BLAS_THREAD = dict.fromkeys(BLAS_THREAD_VARS, "1")
GRID = ["m1_only", "--grid", "m1_metrology_loop.gain=0.5,1.1", "--duration", "5"]


def sweep_env(tmp: Path) -> dict[str, str]:
    env = fresh_ros_env()
    tmp.mkdir(parents=True, exist_ok=True)
    env["TMPDIR"] = str(tmp)
    return env


def launches(tmp: Path) -> int:
    return len(list(tmp.glob("wavedriver-run-*")))


def run_sweep(out: Path, tmp: Path, *args: str, timeout: float = 600) -> tuple[subprocess.CompletedProcess, dict]:
    proc = subprocess.run([*SWEEP, *args, "--out", str(out), "--json", "--no-progress"], env=sweep_env(tmp),
                          capture_output=True, text=True, timeout=timeout, cwd=REPO)
    doc = json.loads(proc.stdout) if proc.stdout.strip() else {}
    return proc, doc


def figures(doc: dict) -> list:
    """Every point's params, seed, status and analysis without the bag path (which names the DIR)."""
    return [(p["params"], p["seed"], p["status"], {k: v for k, v in (p["analysis"] or {}).items() if k != "bag"})
            for p in doc["points"]]


@pytest.fixture(scope="module")
def local_sweep(tmp_path_factory):
    root = tmp_path_factory.mktemp("local")
    proc, doc = run_sweep(root / "out", root / "tmp", *GRID, "--workers", "2")
    assert proc.returncode == 0, proc.stderr
    return root, doc


@pytest.fixture(scope="module")
def dask_cluster(tmp_path_factory):
    """``dask scheduler`` and ``dask worker --nworkers 2`` processes on loopback, shared by this module's
    engine runs (``--scheduler``); yields (address, the workers' TMPDIR).  Single-threaded BLAS, as a
    LocalCluster's workers have it."""
    root = tmp_path_factory.mktemp("cluster")
    env = {**sweep_env(root / "tmp"), **ONE_BLAS_THREAD}
    bindir = Path(sys.executable).parent
    sched_file = root / "scheduler.json"
    scheduler = _start([str(bindir / "dask"), "scheduler", "--host", "127.0.0.1", "--port", "0",
                        "--dashboard-address", "127.0.0.1:0", "--scheduler-file", str(sched_file)],
                       env, root / "scheduler.log")
    worker = None
    try:
        deadline = time.monotonic() + 60
        while not sched_file.exists() and time.monotonic() < deadline and scheduler.poll() is None:
            time.sleep(0.2)
        assert sched_file.exists(), (root / "scheduler.log").read_text()
        address = json.loads(sched_file.read_text())["address"]
        assert address.startswith("tcp://127.0.0.1:")
        worker = _start([str(bindir / "dask"), "worker", address, "--host", "127.0.0.1", "--nworkers", "2",
                         "--nthreads", "1", "--dashboard-address", "127.0.0.1:0"], env, root / "worker.log")
        from dask.distributed import Client
        with Client(address, timeout="20s") as client:
            client.wait_for_workers(2, timeout=60)
        yield address, root / "tmp"
    finally:
        for p in (worker, scheduler):
            if p is not None:
                _stop(p)
    assert scheduler.poll() is not None and (worker is None or worker.poll() is not None)


def test_two_point_sweep_on_a_local_cluster(local_sweep):
    root, doc = local_sweep
    assert doc["engine"]["workers"] == 2 and doc["engine"]["scheduler"].startswith("tcp://127.0.0.1:")
    assert launches(root / "tmp") == 2
    assert [p["params"] for p in doc["points"]] == [{"m1_metrology_loop.gain": 0.5}, {"m1_metrology_loop.gain": 1.1}]
    for p in doc["points"]:
        assert p["status"] == "ok" and p["error"] is None and not p["cached"] and p["wall_s"] > 0
        loop = p["analysis"]["loops"]["science"]
        assert loop["n_frames"] == 50 and 0 < loop["closed_loop_wfe_pm"] < loop["open_loop_wfe_pm"]
    wfe = [p["analysis"]["loops"]["science"]["closed_loop_wfe_pm"] for p in doc["points"]]
    assert wfe[0] != wfe[1]  # the swept gain reached the loop
    out = root / "out"
    rows = (out / "results.csv").read_text().strip().splitlines()
    assert rows[0].startswith("m1_metrology_loop.gain,seed,status") and len(rows) == 3
    assert (out / "wfe_vs_params.png").stat().st_size > 10_000
    assert json.loads((out / "results.json").read_text())["points"] == doc["points"]
    assert not list((out / "bags").iterdir())  # no --keep-bags
    # each point's report, written by its worker from its analysis, though its bag is gone; linked from index.html
    index = (out / "index.html").read_text()
    for p in doc["points"]:
        assert p["report"] == f"reports/{p['key']}.html" and (out / p["report"]).stat().st_size > 50_000
        assert f'href="{p["report"]}"' in index
        assert "data:image/png;base64," in (out / p["report"]).read_text()
        assert p["analysis"]["etf"]["science/segment"]["measured"]["ratio"] is None  # records: no curves
    assert rows[0].split(",")[-2:] == ["report", "analysis"]


def test_rerun_reads_the_cache_and_launches_nothing(local_sweep):
    root, previous = local_sweep
    for attempt in range(3):
        tmp = root / f"tmp-rerun-{attempt}"
        proc, doc = run_sweep(root / "out", tmp, *GRID)
        assert proc.returncode == 0, proc.stderr
        if launches(tmp) == 0:
            break
        # a miss is allowed only when the sources changed since the previous run (the working tree is
        # shared with other editors): then every point that ran names a new code version
        ran = {p["code_version"] for p in doc["points"] if not p["cached"]}
        assert ran.isdisjoint(p["code_version"] for p in previous["points"]), "cache miss at an unchanged code version"
        previous = doc
    else:
        pytest.fail("the sources changed during every rerun")
    assert all(p["cached"] for p in doc["points"])
    assert doc["engine"] == {"scheduler": None, "workers": 0}
    assert figures(doc) == figures(previous)


def _start(argv: list[str], env: dict, log: Path) -> subprocess.Popen:
    with open(log, "wb") as fh:
        return subprocess.Popen(argv, env=env, stdout=fh, stderr=subprocess.STDOUT, start_new_session=True)


def _stop(proc: subprocess.Popen) -> None:
    """SIGTERM the process group (the worker's nanny and its worker process), SIGKILL if it lingers."""
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGTERM)
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()


def test_same_sweep_on_dask_scheduler_and_worker_processes(local_sweep, dask_cluster, tmp_path):
    _, first = local_sweep
    address, worker_tmp = dask_cluster
    before = launches(worker_tmp)
    proc, doc = run_sweep(tmp_path / "out", tmp_path / "tmp", *GRID, "--scheduler", address)
    assert proc.returncode == 0, proc.stderr
    assert doc["engine"] == {"scheduler": address, "workers": 2}
    assert launches(worker_tmp) == before + 2 and launches(tmp_path / "tmp") == 0  # the workers launched them
    assert figures(doc) == figures(first)


def test_a_failing_point_is_recorded_and_the_others_complete(dask_cluster, tmp_path):
    # controller nn without nn_weights passes the parameter tables (an empty path is allowed) and is
    # refused by the loop node when the graph starts: a run-time failure of one point
    address, worker_tmp = dask_cluster
    before = launches(worker_tmp)
    proc, doc = run_sweep(tmp_path / "out", tmp_path / "tmp", "m1_only", "--grid",
                          "m1_metrology_loop.controller=nn,integrator", "--duration", "5", "--scheduler", address)
    assert proc.returncode == 1, proc.stderr
    bad, good = doc["points"]
    assert bad["status"] == "failed" and bad["analysis"] is None and "needs nn_weights" in bad["error"]
    assert good["status"] == "ok" and good["error"] is None and good["analysis"]["loops"]["science"]
    assert launches(worker_tmp) == before + 2
    assert len(list((tmp_path / "out" / "cache").iterdir())) == 1  # only the finished point is cached


@pytest.mark.parametrize("args, message", [
    (["--grid", "m1_metrology_loop.gain"], "--grid expects NODE.PARAM=V1,V2"),
    (["--grid", "gain=0.5,1"], "--grid expects NODE.PARAM=V1,V2"),
    (["--grid", "m1_metrology_loop.gain=0.5,,1"], "empty value"),
    (["--grid", "m1_metrology_loop.gainz=0.5,1"], "unknown parameter(s) gainz"),
    (["--grid", "m1_metrology_loop.gain=0.5,3.0"], "m1_metrology_loop.gain = 3.0 is outside the allowed range"),
    (["--grid", "no_such_node.gain=1"], "unknown node(s) no_such_node"),
    (["--grid", "/**.seed=1,2", "--seeds", "3"], "either as --seeds"),
    (["--grid", "m1_metrology_loop.gain=1", "--seeds", "1,x"], "--seeds expects"),
])
def test_bad_grid_exits_2_before_anything_runs(tmp_path, args, message):
    proc = subprocess.run([*SWEEP, "m1_only", *args, "--out", str(tmp_path / "out")], env=sweep_env(tmp_path / "tmp"),
                          capture_output=True, text=True, timeout=120, cwd=REPO)
    assert proc.returncode == 2
    assert message in proc.stderr
    assert not (tmp_path / "out").exists() and launches(tmp_path / "tmp") == 0


def test_grid_is_the_cartesian_product_times_seeds():
    axes = [parse_grid("/**.tau_s=0.001,0.002"), parse_grid("hbdm_loop.controller=integrator,lqg,nn")]
    points = grid_points(axes, parse_seeds("7,8"))
    assert len(points) == 12
    assert points[0].overrides == ("/**.tau_s=0.001", "hbdm_loop.controller=integrator", "/**.seed=7")
    assert points[-1].params == {"/**.tau_s": 0.002, "hbdm_loop.controller": "nn"} and points[-1].seed == 8
    with pytest.raises(InputError, match="twice"):
        grid_points([axes[0], axes[0]], None)


TRADE_TINY = ["trade", "lgs-wfs", "--frames", "40", "--mv-min", "-4", "--mv-max", "4", "--mv-step", "8", "--seeds", "2",
              "--chop-amplitudes", "4,8", "--pixels-per-pupil", "26"]
TIMINGS = ("wall_time_s", "images_wall_time_s", "subframes_per_s", "timing_s")


def _without_timings(obj):
    if isinstance(obj, dict):
        return {k: _without_timings(v) for k, v in obj.items() if k not in TIMINGS}
    if isinstance(obj, list):
        return [_without_timings(v) for v in obj]
    return obj


# the coarse BPM on a 1.5 mm taper: on an empty ~/.cache/wavedriver its beam propagations take seconds (the
# coupled-mode method's cost does not shrink with the taper; engine plumbing is what this test checks)
TRADE_PL_TINY = ["trade", "pl", "--frames", "50", "--mv-min", "0", "--mv-max", "8", "--mv-step", "8",
                 "--f-numbers", "5,6", "--coarse", "--lantern-method", "bpm", "--lantern", "few-mode",
                 "--taper-length-mm", "1.5"]


@pytest.mark.parametrize("study", [TRADE_TINY, TRADE_PL_TINY], ids=["lgs-wfs", "pl"])
def test_trade_on_the_engine_equals_the_serial_run(dask_cluster, tmp_path, study):
    # the cluster's workers run single-threaded BLAS, so the serial run (and the parts the engine run
    # keeps in this process) use one BLAS thread too: a sum split over two threads differs in its last bits
    env = {**os.environ, **ONE_BLAS_THREAD, "MPLBACKEND": "Agg", "TMPDIR": str(tmp_path)}
    name = "trade_lgs_wfs.json" if study[1] == "lgs-wfs" else "trade_pl.json"
    docs = []
    for run, engine in (("serial", ["--serial"]), ("engine", ["--scheduler", dask_cluster[0]])):
        proc = subprocess.run([sys.executable, "-m", "wavedriver_sim.cli", *study, "--out", str(tmp_path / run),
                               *engine], env=env, capture_output=True, text=True, timeout=300, cwd=REPO)
        assert proc.returncode == 0, proc.stderr
        docs.append(_without_timings(json.loads((tmp_path / run / name).read_text())))
    assert docs[0] == docs[1]
    if study[1] == "lgs-wfs":
        assert len(docs[0]["magnitude_sweep"]) == 4 and len(docs[0]["chop_scan"]["straight"]["rows"]) == 2
    else:
        assert len(docs[0]["lantern"]["sensitivity_scan"]["pl-dispersed"]) == 2 and "zwfs" in docs[0]["sweep"]


def _processes_naming(text: str) -> list[str]:
    out = subprocess.run(["ps", "-eo", "pid,args"], capture_output=True, text=True).stdout.splitlines()
    return [line for line in out if text in line and "ps -eo" not in line]


def test_a_point_past_its_timeout_is_stopped_and_recorded(tmp_path):
    out = tmp_path / "out"
    proc, doc = run_sweep(out, tmp_path / "tmp", "m1_only", "--grid", "m1_metrology_loop.gain=1.1", "--duration",
                          "600", "--point-timeout", "3", "--workers", "1")
    assert proc.returncode == 1, proc.stderr
    (point,) = doc["points"]
    assert point["status"] == "failed" and "no result within 3 s wall" in point["error"]
    assert point["wall_s"] < 60
    deadline = time.monotonic() + 20
    while _processes_naming(str(tmp_path)) and time.monotonic() < deadline:
        time.sleep(0.5)
    assert not _processes_naming(str(tmp_path)), "the stopped launch left processes behind"  # launch, composed
