# WaveDriver with a faint LGS (mV +3, as bright as a bright science star): the 100 Hz loop is
# photon-noise limited, so the analysis shows a white noise floor in the closed-loop residual PSD
# and sigma_n above sigma_10 -- the reason the paper needs an LGS brighter than mV ~ -3.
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
    f0_hz: 2.0
    alpha: -2.0
lgs_wfs:
  ros__parameters:
    lgs_mv: 3.0
pl_wfs:
  ros__parameters:
    ngs_mv: 5.0
hbdm_loop:
  ros__parameters:
    # The segment loop's 1D optimum for this LGS's noise (12.2 pm per mode per frame, measured on a
    # 20 s run): python -m wavedriver_control.studies.loop_defaults --bag <faint_lgs bag>.  Tip/tilt/focus
    # and the M1 loop: the node defaults (the same rates, input and sensors as 'default').
    gain: 1.07
    leak: 0.9755
