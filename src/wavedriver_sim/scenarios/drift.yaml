# The default WaveDriver case plus a slow segment drift and a limited HBDM range: what the M1 loop is for.
# Every segment mode drifts at 10 pm/s (sign per mode from the seed: 1.2 nm in 2 minutes, a thermal
# transient; illustrative, not from the paper) and the HBDM's segment modes stop at +-500 pm (illustrative;
# 5x the stationary HBDM stroke, 100 pm rms with M1 off).  With M1 off the HBDM holds the whole drift and
# saturates after ~50 s; with the default offload (M1 integrates what the HBDM holds) it holds about
# v Ts / gain = 1.2 pm of it.  Compare: ./wavedriver launch drift --set m1_metrology_loop.mode=off
#
# Based on: the paper's WaveDriver case: EAC1-like pupil, Potier-like input (100 pm rms per mode,
# f0 = 2 Hz, alpha = -2), a 100 Hz high-bandwidth DM driven by a ZWFS LGS WFS at mV -5 and
# offloaded to the 10 Hz M1 loop, photonic-lantern NGS WFS at mV 5 for tip/tilt/focus, 1.5 ms
# latency; 2 minutes.  ROS 2 parameter-file format; '/**' holds the parameters every node shares.
/**:
  ros__parameters:
    duration_s: 120.0
    seed: 1
    subframes: 10
    tau_s: 0.0015
    hbdm_rate_hz: 100.0
    m1_rate_hz: 10.0
    pl_rate_hz: 1.0
    pupil: eac1
    hbdm_stroke_pm: 500.0
telescope:
  ros__parameters:
    segment_wfe_in_pm: 100.0
    ttf_wfe_in_pm: 100.0
    f0_hz: 2.0
    alpha: -2.0
    segment_drift_pm_per_s: 10.0
lgs_wfs:
  ros__parameters:
    wfs: zwfs
    lgs_mv: -5.0
pl_wfs:
  ros__parameters:
    wfs: pl-dispersed
    ngs_mv: 5.0
m1_metrology_loop:
  ros__parameters:
    # Woofer-tweeter offload (python -m wavedriver_control.studies.two_stage, the joint tuning of the pair): the M1 loop
    # integrates the HBDM's mean segment position over each M1 frame (hbdm/offload) and the HBDM applies its total
    # correction minus the M1 command (hbdm_loop.m1_compensation split), so the M1 moves the low-frequency part of
    # the correction from the HBDM to M1 without touching the residual: the segment residual is the HBDM-alone
    # loop's, and the HBDM's stroke drops (model: 82 pm rms against 100 pm with M1 off).  Gain: the largest with
    # the budget's margins (gain margin 2.5) on the M1 loop, the HBDM's stroke falling up to it; leak 1: a pure
    # integrator, so M1 takes all of a drift (drift.yaml).  The previous series pair (M1 on its own metrology,
    # detuned to 0.3 / 0.99) gave 13.6 pm against 11.1 pm with M1 off (60 s runs, seed 1).
    controller: integrator
    mode: offload
    gain: 0.824
    leak: 1.0
    metrology_noise_pm: 1.0
hbdm_loop:
  ros__parameters:
    # gain/leak (segments, 100 Hz) and ttf_gain/ttf_leak (1 Hz): the node defaults, each sub-loop's 1D
    # optimum for this scenario's rate, input and WFS noise (python -m wavedriver_control.model.loop_defaults); with
    # the split the HBDM's segment loop is the whole loop, so its single-loop optimum is the joint one
    controller: integrator
    ttf_from_pl: true
    m1_compensation: split
