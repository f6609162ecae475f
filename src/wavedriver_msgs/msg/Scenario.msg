# The resolved parameters of a run, published once by the telescope when the run starts (latched).

std_msgs/Header header      # stamp: simulated time the run starts (0)
string name                 # scenario name (file stem)
string parameters_json      # JSON: shared and per-node parameters, and the derived clocking
