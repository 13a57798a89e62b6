<?xml version="1.0" encoding="UTF-8" ?>
<!-- fflogo's Fast DDS profile: 4 MB UDP socket buffers, so that 5-15 MB point clouds (VGA, 720p) are not lost in
     fragments the kernel drops while the node is busy. The node applies it when no profile is set
     (FASTRTPS_DEFAULT_PROFILES_FILE / FASTDDS_DEFAULT_PROFILES_FILE); the kernel caps the sizes at
     net.core.rmem_max / wmem_max. Measured in BENCHMARKS.md ("Socket buffers"). -->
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
