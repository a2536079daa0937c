<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS (rclpy) profile shipped with cbfkit-mj: UDP on 127.0.0.1 only, no shared memory.

  Use it with FASTRTPS_DEFAULT_PROFILES_FILE=/path/to/fastdds_lo.xml (Fast DDS 2.14, ROS 2 Jazzy;
  the bridge and simrobot commands set it with their loopback network option). Measured: with only
  ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, Fast DDS still announces the external interface's
  address and sends discovery multicast out of it; with this profile every packet stays on lo,
  and a Cyclone DDS participant pinned to lo (cyclonedds_lo.xml) meets it.
-->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <transport_descriptors>
      <transport_descriptor>
        <transport_id>udp_loopback</transport_id>
        <type>UDPv4</type>
        <interfaceWhiteList>
          <address>127.0.0.1</address>
        </interfaceWhiteList>
      </transport_descriptor>
    </transport_descriptors>
    <participant profile_name="loopback_only" is_default_profile="true">
      <rtps>
        <userTransports>
          <transport_id>udp_loopback</transport_id>
        </userTransports>
        <useBuiltinTransports>false</useBuiltinTransports>
      </rtps>
    </participant>
  </profiles>
</dds>
