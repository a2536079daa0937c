<?xml version="1.0" encoding="UTF-8"?>
<!--
  Cyclone DDS configuration shipped with cbfkit-mj: all traffic stays on the loopback interface.

  - Pinned to `lo`: without this Cyclone picks the first external interface and never meets a
    Fast DDS (rclpy) peer kept on localhost by ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST.
  - Multicast off: discovery is unicast to 127.0.0.1, probing the well-known participant ports
    (participant indices 0..MaxAutoParticipantIndex), which is also where Fast DDS listens.
    (At start-up Cyclone still sends one 16-byte multicast probe with TTL 0 out of lo.)
  - A Fast DDS peer is met only if it announces a 127.0.0.1 locator: run it with
    FASTRTPS_DEFAULT_PROFILES_FILE=cbfkit_mj/data/fastdds_lo.xml (ROS_AUTOMATIC_DISCOVERY_RANGE=
    LOCALHOST alone makes Fast DDS announce the external address, unreachable from lo).
  Use it with  CYCLONEDDS_URI=file:///path/to/cyclonedds_lo.xml  (the DDS transport sets it
  itself when the variable is unset).
-->
<CycloneDDS xmlns="https://cdds.io/config"
            xmlns:xsi="http://www.w3.org/2001/XMLSchema-instance"
            xsi:schemaLocation="https://cdds.io/config https://raw.githubusercontent.com/eclipse-cyclonedds/cyclonedds/master/etc/cyclonedds.xsd">
  <Domain Id="any">
    <General>
      <Interfaces>
        <NetworkInterface name="lo"/>
      </Interfaces>
      <AllowMulticast>false</AllowMulticast>
      <DontRoute>true</DontRoute>
    </General>
    <Discovery>
      <ParticipantIndex>auto</ParticipantIndex>
      <MaxAutoParticipantIndex>32</MaxAutoParticipantIndex>
      <Peers>
        <Peer address="127.0.0.1"/>
      </Peers>
    </Discovery>
  </Domain>
</CycloneDDS>
