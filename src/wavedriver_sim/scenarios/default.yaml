# The paper's WaveDriver case: EAC1-like pupil, Potier-like input (100 pm rms per mode,
# f0 = 2 Hz, alpha = -2), M1 laser metrology at 10 Hz, ZWFS LGS WFS at mV -5 driving a
# 100 Hz high-bandwidth DM, photonic-lantern NGS WFS at mV 5 for tip/tilt/focus, 1.5 ms latency,
# 10 minutes.  ROS 2 parameter-file format; '/**' holds the parameters every node shares.
/**:
  ros__parameters:
    duration_s: 600.0
    seed: 1
    subframes: 10
    tau_s: 0.0015
    hbdm_rate_hz: 100.0
    m1_rate_hz: 10.0
    pl_rate_hz: 1.0
    pupil: eac1
telescope:
  ros__parameters:
    segment_wfe_in_pm: 100.0
    ttf_wfe_in_pm: 100.0
    f0_hz: 2.0
    alpha: -2.0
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
    # Detuned from its standalone 1D optimum (the node default g 0.651, l 0.579, see m1_only.yaml): M1
    # and the HBDM correct the same segment modes in series, and the M1 loop's overshoot between 2 and
    # 5 Hz is input the HBDM must then remove (60 s runs, HBDM segment residual without the global
    # piston: 17.3 pm with the node default, 13.6 pm with g 0.3 / l 0.99).  M1 alone still rejects
    # (87 pm closed, 97 pm open).
    controller: integrator
    gain: 0.3
    leak: 0.99
    metrology_noise_pm: 1.0
hbdm_loop:
  ros__parameters:
    # gain/leak (segments, 100 Hz) and ttf_gain/ttf_leak (1 Hz): the node defaults, each sub-loop's 1D
    # optimum for this scenario's rate, input and WFS noise (python -m wavedriver_control.studies.loop_defaults)
    controller: integrator
    ttf_from_pl: true
