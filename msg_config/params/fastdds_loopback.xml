<?xml version="1.0" encoding="UTF-8" ?>
<!-- Fast DDS profile that binds every UDP socket of a participant to 127.0.0.1 (shared memory
     stays on), so that no other host can reach the node even if it knows the address and the
     domain id; use it with FASTRTPS_DEFAULT_PROFILES_FILE (docs/security.md). -->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>udp_loopback</transport_id>
      <type>UDPv4</type>
      <interfaceWhiteList>
        <address>127.0.0.1</address>
      </interfaceWhiteList>
    </transport_descriptor>
    <transport_descriptor>
      <transport_id>shm</transport_id>
      <type>SHM</type>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="coord_nn_control_loopback" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>udp_loopback</transport_id>
        <transport_id>shm</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
