"""ROS 2 robots as refcart carts: ``refcart ros2`` (see ``docs/ros2.md``).

- :mod:`.adapter`: the per-robot link (pose, commands, liveliness, silence, bad input, fencing);
- :mod:`.msgs`: the ROS messages through ``rosbags`` (CDR), DDS type names, RIHS01 hashes;
- :mod:`.tf`: the TF buffer composing ``map -> odom -> base_link``;
- :mod:`.transport`: ``bridge`` (zenoh-bridge-ros2dds) and ``rmw_zenoh`` (native) transports;
- :mod:`.rmw_zenoh`: rmw_zenoh's keys, attachment and liveliness tokens;
- :mod:`.cli`: the ``refcart ros2`` command;
- ``diffdrive_node.py``: a standalone rclpy diff-drive robot (runs in a ROS 2 environment, not here);
- ``bridge/``: the test build of zenoh-bridge-ros2dds.
"""
