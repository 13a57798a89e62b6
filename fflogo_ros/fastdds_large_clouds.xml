<?xml version="1.0" encoding="UTF-8" ?>
<!-- fflogo's Fast DDS profile for 5-15 MB point clouds (VGA, 720p): 4 MB send / listen socket buffers. Give it to
     the camera driver's process (the publisher's side is what counts) and the node:
     FASTRTPS_DEFAULT_PROFILES_FILE=$(python -m fflogo_ros.dds). `fflogo replay` and the tests apply it to both sides
     unless a profile is set. Measured in BENCHMARKS.md ("Large clouds that arrive"): 100 % of 720p clouds received
     with it on the publisher, 80.5-89 % without; also with the kernel's rmem_max / wmem_max at 208 kB. -->
<dds xmlns="http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles">
  <profiles>
    <participant profile_name="fflogo_large_clouds" is_default_profile="true">
      <rtps>
        <sendSocketBufferSize>4194304</sendSocketBufferSize>
        <listenSocketBufferSize>4194304</listenSocketBufferSize>
      </rtps>
    </participant>
  </profiles>
</dds>
