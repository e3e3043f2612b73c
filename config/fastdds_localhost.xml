<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS profile for a convoy of many processes on ONE machine with
  ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST (what the convoy runner, the benchmarks and the
  tests use).

  Why: with LOCALHOST, rmw_fastrtps turns multicast discovery off and gives every
  participant 127.0.0.1 as its initial peer. A participant then announces itself only to
  the discovery ports of the first 32 participant IDs of the domain on this host (RTPS port
  7400 + 250*domain + 10 + 2*id). Participants 33 and up hear from the first 32 but never
  from each other: measured here with 40 processes started one after another, ids 32..39
  each saw 33 nodes instead of 40. A convoy with one process per node has 2N + 3
  participants (robots, simulators, trajectory, clock, runner), so from N = 15 robots on
  some of its nodes silently never meet.

  This profile keeps Fast DDS's built-in transports (shared memory and UDPv4, as without
  it) and only widens the range of initial peers to 120, every participant id a domain's
  250 ports hold. Used by the convoy runner and convoy.launch.py when they start more than
  32 processes, and by bench_scale, unless you set
  FASTRTPS_DEFAULT_PROFILES_FILE (or FASTDDS_DEFAULT_PROFILES_FILE) yourself; for
  `ros2 launch`/`ros2 run` on one machine:
    export FASTRTPS_DEFAULT_PROFILES_FILE=$(ros2 pkg prefix formation_ros)/share/formation_ros/config/fastdds_localhost.xml
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>formation_shm</transport_id>
        <type>SHM</type>
      </transport_descriptor>
      <transport_descriptor>
        <transport_id>formation_udp</transport_id>
        <type>UDPv4</type>
        <maxInitialPeersRange>120</maxInitialPeersRange>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="formation_localhost" is_default_profile="true">
      <rtps>
        <userTransports>
          <transport_id>formation_shm</transport_id>
          <transport_id>formation_udp</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
      </rtps>
    </participant>
  </profiles>
</dds>
