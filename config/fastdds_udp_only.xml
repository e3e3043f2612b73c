<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS profile: UDPv4 only, no shared-memory transport.

  Why: Fast DDS joins processes it takes to be on one machine through shared memory
  (/dev/shm). Processes on one kernel that are separate "hosts" on the network (network
  namespaces, some containers) share /dev/shm, so traffic between them would bypass the
  network. test/test_multihost.py loads this profile for the fault tests: cutting a
  host's link must cut its traffic. On real separate computers it changes nothing.
  Fast DDS 2.13+ (Jazzy) does the same with FASTDDS_BUILTIN_TRANSPORTS=UDPv4.
    export FASTRTPS_DEFAULT_PROFILES_FILE=$(ros2 pkg prefix formation_ros)/share/formation_ros/config/fastdds_udp_only.xml
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>formation_udp_only</transport_id>
        <type>UDPv4</type>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="formation_udp_only" is_default_profile="true">
      <rtps>
        <userTransports>
          <transport_id>formation_udp_only</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
      </rtps>
    </participant>
  </profiles>
</dds>
