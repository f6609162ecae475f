"""Time-domain simulation of the M1 + HBDM pair on the segment modes: the graph's physics without ROS.

The telescope is :class:`wavedriver_sim.physics.telescope_model.TelescopeModel` (the graph's own: subframe
disturbance, exact ZOH with fractional latency, drift, HBDM range); the loops are the nodes' own control laws
(:mod:`wavedriver_control.controllers.offload` over :class:`~wavedriver_control.controllers.loop.LoopController`); the
sensors are the truth plus white Gaussian noise (the LGS WFS: the residual's segment modes plus
``hbdm_noise_pm`` per base frame; the metrology: the M1 error plus ``metrology_noise_pm`` per M1 frame).
Used to check :mod:`wavedriver_control.model.two_stage` (the lifted model) in the time domain, and for the drift and
stroke-limit cases the linear model cannot describe.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from wavedriver_control.controllers.loop import LoopController, loop_timing
from wavedriver_control.controllers.offload import HbdmSegmentStage, M1Stage
from wavedriver_control.model.two_stage import Architecture, TwoStageDesign, TwoStageGains
from wavedriver_sim.physics.conventions import BAND_MIN_HZ
from wavedriver_sim.physics.psd import band_integral, one_sided_psd
from wavedriver_sim.physics.telescope_model import N_TTF, TelescopeConfig, TelescopeModel

NOISE_STREAM = 11  # the sensors' noise: default_rng((seed, NOISE_STREAM)), apart from the telescope's streams


@dataclass
class SimResult:
    """Frame series of one run (m): residual and HBDM command at the base rate, M1 command at the M1 rate."""

    residual: np.ndarray      # (n_frames, n_modes) frame means of the segment-mode residual
    hbdm_command: np.ndarray  # (n_frames, n_modes)
    m1_command: np.ndarray    # (n_m1_frames, n_modes)
    base_rate_hz: float
    m1_rate_hz: float

    def residual_pm(self, skip_s: float = 0.0, f_min: float | None = None) -> float:
        """Per-mode rms (pm) of the residual: the band integral of its mode-averaged one-sided PSD from f_min (default
        max(1/600 s, 1/duration)) to Nyquist, as ``wavedriver analyze`` integrates."""
        x = self.residual[int(round(skip_s * self.base_rate_hz)):]
        dt = 1.0 / self.base_rate_hz
        f, p = one_sided_psd(x, dt, axis=0)
        f_lo = max(BAND_MIN_HZ, 1.0 / (x.shape[0] * dt)) if f_min is None else f_min
        return float(np.sqrt(np.mean(band_integral(f, p, f_lo, 0.5 / dt)))) * 1e12

    def stroke_pm(self, skip_s: float = 0.0) -> float:
        """rms of the HBDM segment command over modes and frames (pm), mean included."""
        x = self.hbdm_command[int(round(skip_s * self.base_rate_hz)):]
        return float(np.sqrt(np.mean(x**2))) * 1e12

    def peak_stroke_pm(self, skip_s: float = 0.0) -> float:
        return float(np.max(np.abs(self.hbdm_command[int(round(skip_s * self.base_rate_hz)):]))) * 1e12


def simulate(design: TwoStageDesign, gains: TwoStageGains, arch: Architecture | str, *, n_modes: int = 16,
             duration_s: float = 60.0, seed: int = 1, subframes: int = 10, drift_pm_per_s: float = 0.0,
             stroke_pm: float = 0.0, metrology_drift_pm_per_s: float = 0.0) -> SimResult:
    """Run the pair for ``duration_s`` on ``n_modes`` segment modes (m rms, SI inside; pm at the arguments).

    ``drift_pm_per_s``: the segments drift (the telescope's ``segment_drift_m_per_s``); ``stroke_pm``: the HBDM's
    range; ``metrology_drift_pm_per_s``: the metrology itself drifts (a sensor error: every mode's reading grows at
    that rate, same sign), which only the metrology-driven M1 follows.
    """
    arch = Architecture.parse(arch) if isinstance(arch, str) else arch
    cfg = TelescopeConfig(
        n_segment_modes=n_modes, base_rate_hz=design.hbdm_rate_hz, subframes=subframes, m1_ratio=design.ratio,
        hbdm=True, tau_s=design.tau_s, duration_s=duration_s, seed=seed, segment_wfe_m=design.wfe_in_pm * 1e-12,
        ttf_wfe_m=0.0, f0_hz=design.f0_hz, alpha=design.alpha, band_max_hz=design.band_max_hz,
        segment_drift_m_per_s=drift_pm_per_s * 1e-12, hbdm_stroke_m=stroke_pm * 1e-12)
    tel = TelescopeModel(cfg)
    rng = np.random.default_rng((seed, NOISE_STREAM))
    hbdm = HbdmSegmentStage(
        LoopController("integrator", n_modes, loop_timing(design.tb, design.tau_s), gain=gains.hbdm_gain,
                       leak=gains.hbdm_leak), design.ratio, compensation=arch.compensation,
        stroke_m=stroke_pm * 1e-12)
    m1 = M1Stage(arch.mode, LoopController("integrator", n_modes, loop_timing(design.t1, design.tau_s),
                                           gain=gains.m1_gain, leak=gains.m1_leak))
    n = tel.n_frames
    residual, command = np.empty((n, n_modes)), np.empty((n, n_modes))
    m1_cmd = np.empty((n // design.ratio, n_modes))
    sigma, sigma1 = design.hbdm_noise_pm * 1e-12, design.metrology_noise_pm * 1e-12
    offload: dict[int, np.ndarray] = {}
    zeros_ttf = np.zeros(N_TTF)
    while not tel.done:
        out = tel.step()
        k = out.frame
        residual[k] = out.residual[:n_modes]
        m1_now = None
        if out.m1_frame is not None:  # the M1 loop answers first: the split HBDM needs its command
            assert out.m1_error is not None  # with every M1 frame
            metrology = out.m1_error + sigma1 * rng.standard_normal(n_modes)
            metrology += metrology_drift_pm_per_s * 1e-12 * (out.m1_frame + 1) * design.t1
            m1_now, _ = m1.step(metrology, offload.pop(out.m1_frame, None))
            tel.apply_m1(out.m1_frame, m1_now)
            m1_cmd[out.m1_frame] = m1_now
        measured = out.residual[:n_modes] + sigma * rng.standard_normal(n_modes)
        c, done = hbdm.step(k, measured, m1_command=m1_now)
        offload.update(done)
        command[k] = c
        tel.apply_hbdm(k, np.r_[c, zeros_ttf])
    return SimResult(residual, command, m1_cmd, design.hbdm_rate_hz, design.m1_rate_hz)
