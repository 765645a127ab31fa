# refcart in containers: a zenohd router, the REST service, one tracker and simulated carts.
#
#   python3 -m session.zsecrets compose     # once: Zenoh users, passwords and zenohd's ACL in var/compose-zenoh/
#   REFCART_TOKEN=$(openssl rand -hex 16) docker compose up --build --scale sim=5
#
# Zenoh is secure by default (docs/security.md): zenohd authenticates every session (user + generated
# password) and applies per-role access control; each container gets its user in REFCART_ZENOH_USER and
# its password as a compose secret (/run/secrets/zenoh-<user>), never on a command line.  The scaled sims
# share the user "sim", allowed the robot ids sim-* only.  The viewer's client config for the host is
# var/compose-zenoh/viewer.json5 (zenohd is published on 127.0.0.1:${REFCART_ZENOH_PORT:-7447}).
# Every refcart process connects to zenohd over TCP (no multicast scouting anywhere). Each sim container
# names its cart after its hostname (the container id), so `--scale sim=N` gives N distinct robots,
# and starts it at a grid slot derived from a hash of that name (`refcart sim --pose-from-id`).
# The service listens on 127.0.0.1:${REFCART_PORT:-8000} of the host; its goal log is in the `data` volume.
# See docs/deploy-compose.md.
#
# Optional ROS 2 profile (docs/ros2.md): `docker compose --profile ros2 up --build` adds ros2-bridge
# (zenoh-bridge-ros2dds, a client of zenohd as user ros2-bridge, routing /robot7/* only), ros2-robot (the
# rclpy diff-drive robot robots/ros2/diffdrive_node.py in namespace /robot7, in the bridge's network
# namespace, DDS discovery on its loopback only) and ros2-adapter (`refcart ros2`, user ros2-adapter:
# the robot cart7, plus robot7/cmd_vel and robot7/odom).  Without --profile ros2 none of them starts.

# Image names: the public images by default; `make compose-up` (scripts/compose.sh) sets REFCART_PYTHON_IMAGE
# and REFCART_ZENOH_IMAGE to images it builds when no registry can be reached (docs/deploy-compose.md).
x-build: &build
  context: .
  args: &build-args
    REFCART_PYTHON_IMAGE: ${REFCART_PYTHON_IMAGE:-python:3.11-slim}
    PIP_INDEX_URL: ${REFCART_PIP_INDEX_URL:-}

x-refcart: &refcart
  build: *build
  image: refcart:latest
  restart: unless-stopped
  init: true  # PID 1 forwards SIGTERM: a stop takes no 10 s grace period
  networks: [fleet]
  environment: &env
    REFCART_PREFIX: refcart
  depends_on:
    zenohd:
      condition: service_healthy

services:
  zenohd:
    # same release as the eclipse-zenoh Python package (constraints.txt)
    image: ${REFCART_ZENOH_IMAGE:-eclipse/zenoh:1.10.2}
    restart: unless-stopped
    init: true
    networks: [fleet, edge]  # edge: only for its port published on the host's loopback
    # -c: usrpwd dictionary + access control (generated); the REST plugin (unfiltered by the ACL) only
    # on the container's loopback, for the health check
    command: ["-c", "/run/secrets/zenoh-router.json5", "--listen", "tcp/0.0.0.0:7447", "--no-multicast-scouting",
              "--rest-http-port", "127.0.0.1:8000"]
    secrets: [zenoh-router.json5, zenoh-users]
    ports:
      - "127.0.0.1:${REFCART_ZENOH_PORT:-7447}:7447"
    healthcheck:
      # the REST plugin answers once the router runs (busybox wget of the alpine-based image)
      test: ["CMD-SHELL", "wget -q -O /dev/null 'http://127.0.0.1:8000/@/*/router' || exit 1"]
      interval: 2s  # cheap; the first check runs one interval after the start, and the rest waits on it
      timeout: 20s  # generous: a loaded machine takes seconds to exec a check
      retries: 12
      start_period: 5s

  service:
    <<: *refcart
    command: ["serve", "--host", "0.0.0.0", "--port", "8000", "--connect", "tcp/zenohd:7447",
              "--db", "/data/refcart.sqlite3"]
    environment:
      <<: *env
      REFCART_TOKEN: ${REFCART_TOKEN:?set REFCART_TOKEN (a secret) to run the service}
      REFCART_OPEN_READS: ${REFCART_OPEN_READS:-false}
      REFCART_ZENOH_USER: service
      REFCART_ZENOH_PASSWORD_FILE: /run/secrets/zenoh-service
    secrets: [zenoh-service]
    ports:
      - "127.0.0.1:${REFCART_PORT:-8000}:8000"
    networks: [fleet, edge]  # edge: only for its port published on the host's loopback
    volumes:
      - data:/data
    healthcheck:
      test: ["CMD", "python", "-m", "refcart.healthcheck", "http", "http://127.0.0.1:8000/readyz",
             "--timeout", "15"]
      interval: 5s
      timeout: 20s  # a check of an idle service takes 0.1 s; `docker exec` and python alone took 3-8 s at load 30
      retries: 12
      start_period: 20s

  tracker:
    <<: *refcart
    command: ["tracker", "--connect", "tcp/zenohd:7447"]
    environment:
      <<: *env
      REFCART_ZENOH_USER: tracker
      REFCART_ZENOH_PASSWORD_FILE: /run/secrets/zenoh-tracker
    secrets: [zenoh-tracker]
    healthcheck:
      test: ["CMD", "python", "-m", "refcart.healthcheck", "zenoh", "refcart/alive/tracker/*",
             "--connect", "tcp/zenohd:7447"]
      interval: 5s  # the sims wait on it
      timeout: 20s
      retries: 6
      start_period: 15s

  sim:
    <<: *refcart
    # one simulated cart per container, named after the container's hostname, its start pose derived from it
    entrypoint: ["sh", "-c"]
    command: ["exec refcart sim --robot \"sim-$${HOSTNAME}\" --pose-from-id --connect tcp/zenohd:7447"]
    environment:
      <<: *env
      REFCART_ZENOH_USER: sim
      REFCART_ZENOH_PASSWORD_FILE: /run/secrets/zenoh-sim
    secrets: [zenoh-sim]
    healthcheck:
      test: ["CMD-SHELL", "python -m refcart.healthcheck zenoh \"refcart/alive/robot/sim-$${HOSTNAME}\" --connect tcp/zenohd:7447"]
      interval: 10s
      timeout: 20s
      retries: 6
      start_period: 15s
    depends_on:
      zenohd:
        condition: service_healthy
      tracker:
        condition: service_healthy

  # ---- profile ros2: a DDS robot behind zenoh-bridge-ros2dds, served as refcart's cart7 ----
  ros2-bridge:
    profiles: ["ros2"]
    # the zenohd release (REFCART_ROS2_BRIDGE_IMAGE: an equivalent, docker/ros2-bridge.Dockerfile)
    image: ${REFCART_ROS2_BRIDGE_IMAGE:-eclipse/zenoh-bridge-ros2dds:1.10.2}
    restart: unless-stopped
    networks: [fleet]
    # -c: client mode, user ros2-bridge and its password, ros2dds allow-list /robot7/.* (generated secret)
    command: ["-c", "/run/secrets/zenoh-ros2-bridge.json5", "-m", "client", "-e", "tcp/zenohd:7447",
              "--no-multicast-scouting"]
    environment: &ros2-dds
      ROS_DOMAIN_ID: "0"
      ROS_DISTRO: kilted  # the bridge assumes iron without it
      # SUBNET on both sides: run in containers, LOCALHOST on both found nothing (the bridge's CycloneDDS
      # needs its static localhost peer, robots/ros2/bridge/README.md); the DDS discovery of the two then
      # also reaches the bridge's interface on the internal `fleet` network, where nothing else speaks DDS
      ROS_AUTOMATIC_DISCOVERY_RANGE: SUBNET
    secrets: [zenoh-ros2-bridge.json5]
    depends_on:
      zenohd:
        condition: service_healthy

  ros2-robot:
    profiles: ["ros2"]
    # REFCART_ROS2_IMAGE: an equivalent with `python3` and rclpy (docker/ros2-robot.Dockerfile)
    image: ${REFCART_ROS2_IMAGE:-ros:kilted-ros-base}
    restart: unless-stopped
    # shares the bridge's network namespace: DDS between the two stays on that loopback, the robot has no
    # network of its own (nothing else on the compose network sees its DDS traffic)
    network_mode: "service:ros2-bridge"
    # the image's entrypoint sources /opt/ros/kilted; the node imports rclpy and the messages, no refcart
    command: ["python3", "/opt/refcart/robots/ros2/diffdrive_node.py", "--namespace", "/robot7",
              "--cmd-type", "twist_stamped"]
    environment: *ros2-dds
    volumes:
      - ./robots/ros2/diffdrive_node.py:/opt/refcart/robots/ros2/diffdrive_node.py:ro
    depends_on: [ros2-bridge]

  ros2-adapter:
    <<: *refcart
    profiles: ["ros2"]
    build:
      <<: *build
      args:
        <<: *build-args
        REFCART_EXTRAS: ros2  # rosbags, the CDR codecs of `refcart ros2`
    image: refcart-ros2:latest
    command: ["ros2", "--robot", "cart7=/robot7", "--cmd-type", "twist_stamped", "--transport", "bridge",
              "--connect", "tcp/zenohd:7447"]
    environment:
      <<: *env
      REFCART_ZENOH_USER: ros2-adapter
      REFCART_ZENOH_PASSWORD_FILE: /run/secrets/zenoh-ros2-adapter
    secrets: [zenoh-ros2-adapter]
    healthcheck:
      # the robot token exists only while the ROS robot's odometry is fresh: robot, bridge and adapter work
      test: ["CMD", "python", "-m", "refcart.healthcheck", "zenoh", "refcart/alive/robot/cart7",
             "--connect", "tcp/zenohd:7447"]
      interval: 10s
      timeout: 20s
      retries: 6
      start_period: 20s
    depends_on:
      zenohd:
        condition: service_healthy
      ros2-bridge:
        condition: service_started

# fleet: every container, internal (no route off it: the containers reach each other only); edge: the
# zenohd and service containers too, as Docker publishes ports only from a network with a gateway
networks:
  fleet:
    internal: true
  edge:

volumes:
  data:

# written by `python3 -m session.zsecrets compose [--out DIR]` (REFCART_ZENOH_SECRETS=DIR for another place)
secrets:
  zenoh-router.json5:  # zenoh reads a config file by its extension
    file: ${REFCART_ZENOH_SECRETS:-./var/compose-zenoh}/router.json5
  zenoh-users:
    file: ${REFCART_ZENOH_SECRETS:-./var/compose-zenoh}/users.txt
  zenoh-service:
    file: ${REFCART_ZENOH_SECRETS:-./var/compose-zenoh}/service.password
  zenoh-tracker:
    file: ${REFCART_ZENOH_SECRETS:-./var/compose-zenoh}/tracker.password
  zenoh-sim:
    file: ${REFCART_ZENOH_SECRETS:-./var/compose-zenoh}/sim.password
  zenoh-ros2-bridge.json5:  # profile ros2: the bridge's whole config (it holds the bridge's password)
    file: ${REFCART_ZENOH_SECRETS:-./var/compose-zenoh}/ros2-bridge.bridge.json5
  zenoh-ros2-adapter:
    file: ${REFCART_ZENOH_SECRETS:-./var/compose-zenoh}/ros2-adapter.password
