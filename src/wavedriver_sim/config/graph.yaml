# The WaveDriver node graph: every node and every topic, declared once.
#
# Nodes are started and activated in the order listed (the recorder first, the telescope, which
# owns the clock and starts frame 0, last).  `when: wavedriver` = only when hbdm_rate_hz > 0.
# `scheduling: batch` = the launcher starts the node's process under Linux's SCHED_BATCH policy (separate
# processes only): the same share of the CPU, but its wake-ups (a /clock tick every frame, every recorded
# message) do not preempt the node that is running.  Given to the nodes off the every-frame lockstep path
# telescope -> lgs_wfs -> hbdm_loop: the recorder, lgs_spacecraft (publishes its states ahead) and the M1 and
# PL loops (every 10th / 100th frame).  `normal` (the default) is SCHED_OTHER.
#
# Topics: names are relative to the graph's namespace (`./wavedriver launch --namespace NS` puts
# them under /NS).  `per` = the loop frame the topic comes with: base (every telescope frame: the
# HBDM frame, or the M1 frame without WaveDriver), m1, pl (photonic-lantern frame), run (once per
# run), none (no fixed count); `every: telemetry` = one message per telemetry window of that loop
# (telemetry_rate_hz).  `consumers`: the nodes the topic feeds (its publisher waits for them before
# the run starts).  `when: node[param]` = only while the producer's boolean parameter is true.
# `qos`: one of the classes of the `qos` section below (default lockstep).
# `producer`: the publishing node (or a list of them; `external` = a node outside the graph, e.g. a user's).  `record`: written to the bag by default.
# `applies` (a topic the clock node consumes): the telescope's corrector the command drives (m1 or hbdm).
#
# Roles: the parts of the run that other code finds through the manifest, each named once.
#   nodes:  clock (owns /clock and the frames, activated last), recorder (writes the bag, stopped last)
#   topics: clock (/clock, every frame), scenario (the run's parameters), status (run_status: progress,
#           COMPLETE, FAILED), diagnostics (every node's health once per wall second; optional: a manifest
#           without it runs without reports), and what the analysis reads: open_loop, closed_loop, m1_error,
#           ngs_residual, lgs_measurement, pl_measurement, m1_measurement, hbdm_command, m1_command

# QoS classes (the nodes, the recorder and the lifecycle manager build their profiles from these):
#   lockstep   nothing is dropped, a late subscriber gets no backlog
#   latched    a late subscriber gets the newest fact
#   telemetry  the ROS 2 default for readers
#   clock      rclpy's time source subscribes best-effort, depth 1
#   diagnostics  several producers at about 1 Hz of wall time: reliable (the recorder keeps every report) and
#              transient-local depth 1, so a late subscriber (ros2 topic echo, Foxglove opened mid-run) gets each
#              node's newest report at once; readers asking for volatile (the usual /diagnostics tools) match too
# Every VOLATILE publisher of the graph keeps at least the last 1000 samples for a reliable reader that lags.
qos:
  lockstep: {reliability: reliable, durability: volatile, depth: 1000}
  latched: {reliability: reliable, durability: transient_local, depth: 1}
  telemetry: {reliability: reliable, durability: volatile, depth: 10}
  clock: {reliability: reliable, durability: volatile, depth: 1}
  diagnostics: {reliability: reliable, durability: transient_local, depth: 1}

nodes:
  recorder:
    package: wavedriver_sim
    executable: recorder
    module: wavedriver_sim.bag.recorder
    class: RecorderNode
    role: recorder
    scheduling: batch
  lgs_spacecraft:
    package: wavedriver_sim
    executable: lgs_spacecraft
    module: wavedriver_sim.graph.nodes.lgs_spacecraft
    class: LgsSpacecraftNode
    scheduling: batch
    when: wavedriver
  lgs_wfs:
    package: wavedriver_wfs
    executable: lgs_wfs
    module: wavedriver_wfs.nodes.lgs_wfs
    class: LgsWfsNode
    when: wavedriver
  pl_wfs:
    package: wavedriver_wfs
    executable: pl_wfs
    module: wavedriver_wfs.nodes.pl_wfs
    class: PlWfsNode
    scheduling: batch
    when: wavedriver
  m1_metrology_loop:
    package: wavedriver_control
    executable: m1_metrology_loop
    module: wavedriver_control.nodes.m1_metrology_loop
    class: M1MetrologyLoop
    scheduling: batch
  hbdm_loop:
    package: wavedriver_control
    executable: hbdm_loop
    module: wavedriver_control.nodes.hbdm_loop
    class: HbdmLoop
    when: wavedriver
  telescope:
    package: wavedriver_sim
    executable: telescope
    module: wavedriver_sim.graph.nodes.telescope
    class: TelescopeNode
    role: clock

topics:
  clock:
    type: rosgraph_msgs/msg/Clock
    role: clock
    producer: telescope
    per: base
    qos: clock
    record: false
  scenario:
    type: wavedriver_msgs/msg/Scenario
    role: scenario
    producer: telescope
    per: run
    qos: latched
  run_status:
    type: wavedriver_msgs/msg/RunStatus
    role: status
    producer: [telescope, recorder]
    per: none
    qos: latched
  diagnostics:
    # diagnostic_msgs/DiagnosticArray from every node, stamped in simulated time, every diagnostics_period_s of
    # wall time (its figures are wall-time measurements: they differ run to run, the physics topics do not)
    type: diagnostic_msgs/msg/DiagnosticArray
    role: diagnostics
    producer: [recorder, lgs_spacecraft, lgs_wfs, pl_wfs, m1_metrology_loop, hbdm_loop, telescope]
    per: none
    qos: diagnostics
  telescope/disturbance:
    type: wavedriver_msgs/msg/ModalCoefficients
    role: open_loop
    producer: telescope
    per: base
  telescope/residual:
    type: wavedriver_msgs/msg/ModalCoefficients
    role: closed_loop
    producer: telescope
    consumers: [lgs_wfs]
    per: base
  telescope/m1_error:
    type: wavedriver_msgs/msg/ModalCoefficients
    role: m1_error
    producer: telescope
    consumers: [m1_metrology_loop, lgs_spacecraft]
    per: m1
  telescope/ngs_residual:
    type: wavedriver_msgs/msg/ModalCoefficients
    role: ngs_residual
    producer: telescope
    consumers: [pl_wfs]
    per: pl
    when: wavedriver
  lgs/state:
    type: wavedriver_msgs/msg/LgsState
    producer: lgs_spacecraft
    consumers: [lgs_wfs]
    per: base
  lgs_wfs/measurement:
    type: wavedriver_msgs/msg/WfsMeasurement
    role: lgs_measurement
    producer: lgs_wfs
    consumers: [hbdm_loop]
    per: base
  lgs_wfs/image:
    type: sensor_msgs/msg/Image
    producer: lgs_wfs
    per: base
    when: lgs_wfs[publish_image]
  pl_wfs/measurement:
    type: wavedriver_msgs/msg/WfsMeasurement
    role: pl_measurement
    producer: pl_wfs
    consumers: [hbdm_loop]
    per: pl
  hbdm/command:
    type: wavedriver_msgs/msg/ActuatorCommand
    role: hbdm_command
    applies: hbdm
    producer: hbdm_loop
    consumers: [telescope]
    per: base
  hbdm/offload:
    # the HBDM's segment-mode position averaged over each M1 frame (m rms; frame = the M1 frame): what the M1
    # loop integrates in m1_metrology_loop.mode offload (woofer-tweeter offload); published one base frame before
    # the M1 frame ends (the position of its last base frame is set by the command before it)
    type: wavedriver_msgs/msg/ModalCoefficients
    producer: hbdm_loop
    consumers: [m1_metrology_loop]
    per: m1
  hbdm/telemetry:
    type: wavedriver_msgs/msg/LoopTelemetry
    producer: hbdm_loop
    per: base
    every: telemetry
    qos: telemetry
  m1/command:
    # also read by the HBDM loop: with hbdm_loop.m1_compensation split it applies its total correction minus the
    # M1 command in effect at the same instant
    type: wavedriver_msgs/msg/ActuatorCommand
    role: m1_command
    applies: m1
    producer: m1_metrology_loop
    consumers: [telescope, hbdm_loop]
    per: m1
  m1/measurement:
    type: wavedriver_msgs/msg/WfsMeasurement
    role: m1_measurement
    producer: m1_metrology_loop
    per: m1
  m1/telemetry:
    type: wavedriver_msgs/msg/LoopTelemetry
    producer: m1_metrology_loop
    per: m1
    every: telemetry
    qos: telemetry
