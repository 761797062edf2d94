<?xml version="1.0" encoding="UTF-8" ?>
<!--
  Fast DDS profile for camera images on one machine (bag replay -> localizer).
  With the default 512 KB shared-memory segment, bursts of three 640x400 RGB images
  (768 KB each) overflow it and best-effort subscribers lose most frames. This profile gives
  the shared-memory transport a 32 MB segment and keeps UDP for traffic between machines.
  Use it with: export FASTRTPS_DEFAULT_PROFILES_FILE=<share>/bevrender_ros/config/fastdds_large_images.xml
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>shm_large_segment</transport_id>
      <type>SHM</type>
      <segment_size>33554432</segment_size>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>udp_default</transport_id>
      <type>UDPv4</type>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="bevrender_large_images" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>shm_large_segment</transport_id>
        <transport_id>udp_default</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
