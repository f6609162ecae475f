# No WaveDriver: the M1 laser-metrology loop alone at 10 Hz (1.5 ms latency) against the
# Potier-like input.  The paper's finding: bandwidth error keeps it above sigma_10.
/**:
  ros__parameters:
    duration_s: 600.0
    seed: 1
    subframes: 10
    tau_s: 0.0015
    hbdm_rate_hz: 0.0
    m1_rate_hz: 10.0
    pupil: eac1
telescope:
  ros__parameters:
    segment_wfe_in_pm: 100.0
    ttf_wfe_in_pm: 100.0
    f0_hz: 2.0
    alpha: -2.0
m1_metrology_loop:
  ros__parameters:
    # gain/leak: the node defaults, the 1D optimum at 10 Hz with this metrology noise, stable with the
    # budget's margins on the exact discrete loop (python -m wavedriver_control.studies.loop_defaults:
    # g 0.651, l 0.579; 68.4 pm on the loop's frames).  The paper's grid rule (./wavedriver budget:
    # g 1.16, l 0.46, 64 pm) admits that pair with an exact gain margin of 1.29, below its own 2.5.
    controller: integrator
    metrology_noise_pm: 1.0
