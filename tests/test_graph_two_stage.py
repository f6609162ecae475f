"""The M1 and HBDM loops in the node graph: the default offload + split pair against the HBDM alone, and the drift."""
from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("rclpy")

from graph_runs import FAST_NGS, launch, read_bag  # noqa: E402
from wavedriver_sim.bag.analysis import analyse  # noqa: E402

pytestmark = pytest.mark.graph

SHORT = ["--duration", "8", "--composed", *FAST_NGS]
# a fast drift and a range the HBDM alone reaches within a short run (the drift scenario's is 10 pm/s over 120 s)
DRIFT = ["--duration", "20", "--composed", *FAST_NGS, "--set", "telescope.segment_drift_pm_per_s=50.0"]


@pytest.fixture(scope="module")
def pair_and_alone(tmp_path_factory):
    from conftest import fresh_ros_env
    root = tmp_path_factory.mktemp("two_stage")
    for name, extra in (("pair", []), ("alone", ["--set", "m1_metrology_loop.mode=off"])):
        run = launch(fresh_ros_env(), root / name, "default", *SHORT, *extra)
        assert run.returncode == 0, run.stderr
    return read_bag(root / "pair"), read_bag(root / "alone")


def test_the_offloading_pair_has_the_hbdm_alone_residual_and_less_stroke(pair_and_alone):
    """Split: HBDM + M1 = the HBDM controller's total correction, so the residual is the HBDM-alone run's frame by
    frame (to rounding); the M1 takes part of the correction (the HBDM holds less)."""
    pair, alone = pair_and_alone
    res_pair, res_alone = (b.streams["/telescope/residual"].values for b in (pair, alone))
    np.testing.assert_allclose(res_pair, res_alone, rtol=0, atol=1e-9 * np.std(res_alone))
    m1 = pair.streams["/m1/command"].values
    assert np.std(m1) > 30e-12 and np.all(alone.streams["/m1/command"].values == 0)
    offload = pair.streams["/hbdm/offload"]
    assert offload.n_frames == pair.streams["/m1/command"].n_frames and offload.n_modes == m1.shape[1]
    s_pair, s_alone = analyse(pair).strokes["hbdm"], analyse(alone).strokes["hbdm"]
    assert s_pair.rms < 0.92 * s_alone.rms, (s_pair.rms, s_alone.rms)


def test_on_a_drift_the_hbdm_alone_saturates_and_the_offloaded_one_does_not(tmp_path, ros_env):
    """50 pm/s for 20 s, 500 pm range: alone the HBDM reaches its range; offloaded it holds ~ v Ts / gain."""
    for name, extra in (("pair", []), ("alone", ["--set", "m1_metrology_loop.mode=off"])):
        run = launch(ros_env, tmp_path / name, "drift", *DRIFT, *extra)
        assert run.returncode == 0, run.stderr
    pair, alone = (analyse(read_bag(tmp_path / name)) for name in ("pair", "alone"))
    hp, ha = pair.strokes["hbdm"], alone.strokes["hbdm"]
    assert ha.limit == pytest.approx(500e-12) and ha.at_limit > 0.2 and ha.mean_last > 450e-12
    assert hp.at_limit < 1e-3 and hp.mean_last < 20e-12 and abs(hp.drift_rate) < 0.5e-12
    seg = {n: r.loops["hbdm"].groups["segment"].closed_wfe for n, r in (("pair", pair), ("alone", alone))}
    assert seg["alone"] > 5 * seg["pair"], seg
