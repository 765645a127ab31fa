<?xml version="1.0" encoding="UTF-8" ?>
<!-- Optional Fast DDS profile for ROS 2 processes in tests, via
       FASTDDS_DEFAULT_PROFILES_FILE=robots/ros2/bridge/fastdds-fast-heartbeat.xml
     Reliable writers heartbeat every 100 ms instead of Fast DDS's 3 s. The bridge
     learns ROS node names from the TRANSIENT_LOCAL topic ros_discovery_info and
     only gets that sample on a heartbeat, so this cuts its discovery of a ROS
     node from ~3-5 s to ~0.5-1.5 s on loopback. -->
<dds xmlns="http://www.eprosima.com">
  <profiles>
    <data_writer profile_name="refcart_fast_heartbeat" is_default_profile="true">
      <times>
        <heartbeat_period><sec>0</sec><nanosec>100000000</nanosec></heartbeat_period>
      </times>
    </data_writer>
  </profiles>
</dds>
