# The ros2 profile's bridge where eclipse/zenoh-bridge-ros2dds cannot be pulled: the zenoh-bridge-ros2dds
# binary of scripts/ros2-bridge.sh (robots/ros2/bridge, the zenohd release) on the debootstrapped base.
# Built by scripts/compose.sh (`make compose-up ROS2=1`) as refcart-ros2-bridge:latest; its context is a
# directory holding the binary only.
ARG REFCART_PYTHON_IMAGE=refcart-base:bookworm
FROM ${REFCART_PYTHON_IMAGE}
COPY zenoh-bridge-ros2dds /usr/local/bin/zenoh-bridge-ros2dds
# The pinned minimal bridge has upstream's flags but --no-multicast-scouting: the entry point drops that one
# flag (the generated config, session.zsecrets's ros2-bridge.bridge.json5, has multicast scouting off)
RUN printf '%s\n' '#!/bin/sh' \
      'for a do shift; [ "$a" = --no-multicast-scouting ] && continue; set -- "$@" "$a"; done' \
      'exec /usr/local/bin/zenoh-bridge-ros2dds "$@"' > /usr/local/bin/bridge-entrypoint \
    && chmod 755 /usr/local/bin/bridge-entrypoint && zenoh-bridge-ros2dds --version
ENTRYPOINT ["/usr/local/bin/bridge-entrypoint"]
