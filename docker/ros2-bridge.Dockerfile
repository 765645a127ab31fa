# The ros2 profile's bridge where eclipse/zenoh-bridge-ros2dds cannot be pulled: the zenoh-bridge-ros2dds
# binary of scripts/ros2-bridge.sh (robots/ros2/bridge, the zenohd release) on the debootstrapped base.
# Built by scripts/compose.sh (`make compose-up ROS2=1`) as refcart-ros2-bridge:latest; its context is a
# directory holding the binary only.
ARG REFCART_PYTHON_IMAGE=refcart-base:bookworm
FROM ${REFCART_PYTHON_IMAGE}
COPY zenoh-bridge-ros2dds /usr/local/bin/zenoh-bridge-ros2dds
RUN zenoh-bridge-ros2dds --version
ENTRYPOINT ["zenoh-bridge-ros2dds"]
