<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS profile for the stack on one machine: shared-memory transport with 4 MiB segments
  (a 640x480 mono8 frame is 300 KiB; Fast DDS's default segment is 512 KiB) beside UDPv4 on
  the loopback interface only (discovery and anything SHM cannot carry). Nothing leaves the
  machine. Select it with
    FASTRTPS_DEFAULT_PROFILES_FILE=config/fastdds_shm.xml
  (monet-ros bench's stack section compares it with Fast DDS's built-in transports and with
  config/fastdds_udp_loopback.xml; docs/performance.md has the figures).
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>monet_shm</transport_id>
      <type>SHM</type>
      <segment_size>4194304</segment_size>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>monet_udp_loopback</transport_id>
      <type>UDPv4</type>
      <interfaceWhiteList>
        <address>127.0.0.1</address>
      </interfaceWhiteList>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="monet_ros_shm" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>monet_shm</transport_id>
        <transport_id>monet_udp_loopback</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
