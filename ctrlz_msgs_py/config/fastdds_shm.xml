<?xml version="1.0" encoding="UTF-8" ?>
<!--
  ctrlz: an opt-in Fast DDS profile for a trainer and a supervisor on the SAME machine.

  What it changes is the shared-memory segment: 32 MB, against Fast DDS's 512 KB, so all the
  pieces of a 2 MB checkpoint fit in it at once. Fast DDS cuts a sample into pieces no larger
  than the smallest message limit of the participant's transports. Under
  ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST (which ctrlz sets everywhere) rmw_fastrtps (Jazzy,
  participant.cpp) turns the built-in transports off and ADDS its own shared-memory and UDP
  transports to this profile's, so the limit stays UDP's 64 KB and a 2 MB checkpoint still
  crosses as ~33 pieces. A 512 KB segment cannot hold them all at once; with it, publish -> held
  had a median of 4.3 ms but a worst of 36 ms, against 4.2 ms and 6.5 ms with this one
  (bench_transport with its segment-size option at 524288, idle machine; the README).
  Without LOCALHOST this is the only transport and, with the 16 MB limit below, a checkpoint
  crosses in one piece.

  Use it with: export FASTRTPS_DEFAULT_PROFILES_FILE=<this file> (in every ctrlz process).
  Cost: under LOCALHOST, none beyond the segment's memory (32 MB of /dev/shm per participant).
  Without LOCALHOST the process can no longer talk to other machines (no UDP). Processes without
  this profile on the same machine still interoperate over shared memory.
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
