<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS profile without shared memory: UDPv4 on the loopback interface only, so every
  sample crosses the kernel's loopback (the comparison for Fast DDS's built-in transports,
  which add shared memory between processes of one machine). Select it with
    FASTRTPS_DEFAULT_PROFILES_FILE=config/fastdds_udp_loopback.xml
  (monet-ros bench's stack section; docs/performance.md has the figures).
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>monet_udp_loopback</transport_id>
      <type>UDPv4</type>
      <interfaceWhiteList>
        <address>127.0.0.1</address>
      </interfaceWhiteList>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="monet_ros_udp_loopback" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>monet_udp_loopback</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
