"""Telescope model: frame averages, zero-order hold with a fractional latency, M1 frames."""
from __future__ import annotations

import numpy as np
import pytest

from wavedriver_sim.errors import InputError
from wavedriver_sim.physics.telescope_model import TelescopeConfig, TelescopeModel

pytestmark = pytest.mark.unit


def config(**changes) -> TelescopeConfig:
    base = dict(n_segment_modes=6, base_rate_hz=100.0, subframes=10, m1_ratio=5, hbdm=True, tau_s=1.5e-3,
                duration_s=1.0, seed=3, segment_wfe_m=100e-12, ttf_wfe_m=50e-12, f0_hz=2.0, alpha=-2.0)
    return TelescopeConfig(**{**base, **changes})


def test_open_loop_residual_is_the_frame_averaged_disturbance():
    model = TelescopeModel(config())
    out = model.step()
    np.testing.assert_allclose(out.residual, model.disturbance[:10].mean(axis=0), rtol=1e-6)
    np.testing.assert_array_equal(out.residual, out.disturbance)


def test_every_frame_is_its_own_subframes_mean_across_the_blocks_of_frame_means(monkeypatch):
    import wavedriver_sim.physics.telescope_model as telescope_model

    monkeypatch.setattr(telescope_model, "FRAMES_PER_MEAN_BLOCK", 7)  # 100 frames: 14 blocks and a short last one
    model = TelescopeModel(config())
    for k in range(model.n_frames):
        out = model.step()
        np.testing.assert_array_equal(out.disturbance, model.disturbance[10 * k:10 * (k + 1)].mean(axis=0, dtype=float))


def test_command_takes_effect_tau_after_the_frame_and_is_held():
    model = TelescopeModel(config())
    model.step()
    command = np.full(9, 1e-9)
    model.apply_hbdm(0, command)
    out = model.step()  # frame 1 sees the command for Ts - tau of its Ts
    held = out.disturbance - out.residual
    np.testing.assert_allclose(held, command * (1 - 1.5e-3 / 0.01), rtol=1e-9)
    model.apply_hbdm(1, command)
    out = model.step()  # fully held over frame 2
    np.testing.assert_allclose(out.disturbance - out.residual, command, rtol=1e-9)


def test_m1_frames_average_the_segment_error_and_m1_corrects_only_segments():
    model = TelescopeModel(config())
    outs = [model.step() for _ in range(5)]
    assert [o.m1_frame for o in outs] == [None] * 4 + [0]
    np.testing.assert_allclose(outs[-1].m1_error, model.disturbance[:50, :6].mean(axis=0), rtol=1e-6)
    model.apply_m1(0, np.full(6, 2e-9))
    out = model.step()
    np.testing.assert_allclose((out.disturbance - out.residual)[:6], 2e-9 * (1 - 0.15), rtol=1e-9)
    np.testing.assert_array_equal((out.disturbance - out.residual)[6:], 0.0)


def test_ngs_frames_average_the_tip_tilt_focus_residual_over_their_exposure():
    model = TelescopeModel(config(ngs_ratio=4))
    outs = []
    for _ in range(8):
        outs.append(model.step())
        model.apply_hbdm(outs[-1].frame, np.full(9, 1e-11))
    assert [o.ngs_frame for o in outs] == [None, None, None, 0, None, None, None, 1]
    for o, frames in ((outs[3], outs[:4]), (outs[7], outs[4:])):
        np.testing.assert_allclose(o.ngs_residual, np.mean([f.residual[6:] for f in frames], axis=0), rtol=1e-12)
    assert TelescopeModel(config()).step().ngs_frame is None  # no NGS sensor: never


def test_bad_commands_and_runs_are_refused():
    model = TelescopeModel(config())
    with pytest.raises(InputError, match="HBDM command has 3 modes"):
        model.apply_hbdm(0, np.zeros(3))
    with pytest.raises(InputError, match="shorter than one M1 frame"):
        TelescopeModel(config(duration_s=0.01))
