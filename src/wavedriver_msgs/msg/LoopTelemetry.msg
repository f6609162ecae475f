# Health of one control loop, summarised over the loop frames since the previous message
# (at telemetry_rate_hz; every frame when the loop is slower).

std_msgs/Header header      # stamp: simulated time
string loop_id              # "m1_metrology" or "hbdm"
string controller_type      # "integrator", "lqg", "nn"
uint64 frame                # last loop frame summarised
uint32 n_frames             # loop frames summarised: frame - n_frames + 1 .. frame
float64 rate_hz             # loop frame rate, Hz
float64[] gain              # per-mode gain (integrator) or equivalent; empty if not applicable
float64[] leak              # per-mode leak (integrator); empty if not applicable
float64 measured_rms        # m rms of the measured residual (modes in quadrature, rms over the frames)
float64 command_rms         # m rms of the command (modes in quadrature, rms over the frames)
