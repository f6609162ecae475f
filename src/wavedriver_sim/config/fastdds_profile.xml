<?xml version="1.0" encoding="UTF-8" ?>
<!-- Fast DDS defaults for WaveDriver's processes (wavedriver_sim.graph.dds_env sets FASTRTPS_DEFAULT_PROFILES_FILE to
     this file unless it is already set).  Many participants start within a second of each other on loopback:
     - initial announcements every 0.1 s for 3 s (Fast DDS: 5 every 0.1 s, then one per 3 s lease announcement),
       so a participant that starts after another's first burst is discovered in 0.1 s, not 3 s;
     - reliable writers send a heartbeat every 0.1 s (Fast DDS: 3 s), so wait_for_all_acked returns once the
       readers have the samples, not at the next 3 s heartbeat.
     Transports, discovery range (ROS_AUTOMATIC_DISCOVERY_RANGE) and every ROS QoS policy stay as rmw_fastrtps sets
     them.  Other RMW implementations ignore this file. -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <participant profile_name="wavedriver_participant" is_default_profile="true">
    <rtps>
      <builtin>
        <discovery_config>
          <initialAnnouncements>
            <count>30</count>
            <period><sec>0</sec><nanosec>100000000</nanosec></period>
          </initialAnnouncements>
        </discovery_config>
      </builtin>
    </rtps>
  </participant>
  <data_writer profile_name="wavedriver_writer" is_default_profile="true">
    <times>
      <heartbeatPeriod><sec>0</sec><nanosec>100000000</nanosec></heartbeatPeriod>
    </times>
  </data_writer>
</profiles>
