<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS profile used by every process of adaptive_lio_sam (scripts/setup points
  FASTRTPS_DEFAULT_PROFILES_FILE at it).
  - A 16 MB shared-memory segment: a VLP-16 cloud info is about 1 MB and an HDL-64 cloud
    4 MB, far above the default 512 KB segment, which pushes them onto fragmented UDP
    (about 12 ms latency, and lost messages under best-effort QoS).
  - UDP restricted to the loopback interface, so that nothing leaves the machine; together
    with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST discovery stays on 127.0.0.1.
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>shm_16mb</transport_id>
      <type>SHM</type>
      <segment_size>16777216</segment_size>
      <maxMessageSize>16000000</maxMessageSize>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>udp_loopback</transport_id>
      <type>UDPv4</type>
      <interfaceWhiteList>
        <address>127.0.0.1</address>
      </interfaceWhiteList>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="adaptive_lio_sam_participant" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>shm_16mb</transport_id>
        <transport_id>udp_loopback</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
