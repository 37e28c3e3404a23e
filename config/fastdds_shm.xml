<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS profile of grasp_cell: a shared-memory transport with a 16 MB segment, so a
  640x480 RGB-D frame travels through shared memory (~2.5 ms) instead of falling back to
  fragmented UDP (~12.6 ms with the default 512 KB segment). UDPv4 stays for discovery and
  for peers on other hosts. Use it with:
    export FASTRTPS_DEFAULT_PROFILES_FILE=$(ros2 pkg prefix grasp_cell)/share/grasp_cell/config/fastdds_shm.xml
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>grasp_cell_shm</transport_id>
      <type>SHM</type>
      <segment_size>16777216</segment_size>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>grasp_cell_udp</transport_id>
      <type>UDPv4</type>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="grasp_cell_participant" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>grasp_cell_shm</transport_id>
        <transport_id>grasp_cell_udp</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
