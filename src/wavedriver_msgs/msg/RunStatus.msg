# Progress of a run, from the node that drives it (the telescope) and the recorder.
# Latched: a late subscriber gets each publisher's newest status.

uint8 STARTING = 0          # configured and activated, frame 0 not simulated yet
uint8 RUNNING = 1           # lockstep in progress
uint8 COMPLETE = 2          # every frame simulated (telescope) / every expected message written (recorder)
uint8 FAILED = 3            # the run stopped on an error; see message

std_msgs/Header header      # stamp: simulated time of the newest completed frame's end
string node                 # fully qualified name of the reporting node
uint8 state                 # STARTING, RUNNING, COMPLETE or FAILED
uint64 frame                # base frames completed
uint64 n_frames             # base frames in the run
float64 duration            # s, simulated length of the run
string message              # human-readable detail (the error when FAILED)
