<?xml version="1.0" encoding="UTF-8" ?>
<!--
  ctrlz: an opt-in Fast DDS profile for a trainer and a supervisor on the SAME machine.

  Fast DDS cuts every sample into pieces no larger than the smallest maxMessageSize of the
  participant's transports; with the default transports (shared memory and UDP) that is UDP's
  64 KB, so a 2 MB checkpoint crosses as ~33 fragments. With shared memory as the only
  transport, and its limit raised, a checkpoint crosses in one piece.

  Use it with: export FASTRTPS_DEFAULT_PROFILES_FILE=<this file> (in every ctrlz process).
  Cost: the process can no longer talk to other machines (no UDP). Processes without this
  profile on the same machine still interoperate over shared memory.
  Measured by: python -m benchmarks.bench_transport (the README's benchmark table).
-->
<profiles xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <transport_descriptors>
    <transport_descriptor>
      <transport_id>ctrlz_shm</transport_id>
      <type>SHM</type>
      <!-- room for a 16 MB message and the descriptors of the ones still in flight -->
      <segment_size>33554432</segment_size>
      <maxMessageSize>16777216</maxMessageSize>
    </transport_descriptor>
  </transport_descriptors>
  <participant profile_name="ctrlz_shm_only" is_default_profile="true">
    <rtps>
      <userTransports>
        <transport_id>ctrlz_shm</transport_id>
      </userTransports>
      <useBuiltinTransports>false</useBuiltinTransports>
    </rtps>
  </participant>
</profiles>
