# One reconstructed wavefront-sensor frame.

std_msgs/Header header      # stamp: simulated time at the end of the exposure
string sensor_id            # which sensor, e.g. "lgs_wfs", "pl_wfs", "m1_metrology"
string wfs_type             # model: "zwfs", "pcwfs", "mzwfs", "pl-achromatic", "pl-dispersed", "linear",
                            # "laser_metrology" (white sensing noise, photons_per_frame 0)
uint64 frame                # frame index of this sensor (0-based)
string basis                # basis id of coefficients (see ModalCoefficients.basis)
uint32 first_mode           # basis index of coefficients[0]
float64[] coefficients      # reconstructed modal coefficients, m rms (with the sensor's noise)
float64[] noiseless_coefficients  # the same frame reconstructed without photon noise, m rms; empty unless requested
float64 photons_per_frame   # photons detected by the sensor in this frame
float64 exposure_time       # s
bool photon_noise           # true when Poisson noise was applied to the detector image
