#!/usr/bin/env bash
# make compose-up [SIMS=N] / make compose-down: the containerised fleet of docker-compose.yml on this machine.
#
#   scripts/compose.sh up [N] [--ros2]  engine (its own dockerd if none answers), Zenoh secrets, images,
#                                 `up -d` with N sims (default 3), with --ros2 the profile ros2 too (cart7),
#                                 then the URL, token and viewer config
#   scripts/compose.sh down [-v]  `down` (-v: the goal log volume too); stops the dockerd `up` started
#                                 once none of its containers runs
#   scripts/compose.sh env        the environment (DOCKER_HOST, image variables) `up` used, for `docker`
#                                 and `docker-compose` by hand: eval "$(scripts/compose.sh env)"
#
# Environment: REFCART_TOKEN (default: generated once, kept in var/compose-token), REFCART_PORT (8000),
# REFCART_ZENOH_PORT (7447), COMPOSE_PROJECT_NAME (refcart; another name, ports and REFCART_ZENOH_SECRETS
# run a second fleet beside the first), REFCART_PYTHON_IMAGE / REFCART_ZENOH_IMAGE (skip the registry
# probe), REFCART_DOCKER_CACHE (~/.cache/refcart/docker), REFCART_DEBIAN_MIRROR (the mirror apt uses).
# See docs/deploy-compose.md.
set -euo pipefail

ROOT=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$ROOT"
CACHE=${REFCART_DOCKER_CACHE:-$HOME/.cache/refcart/docker}
PY=${REFCART_PYTHON:-$ROOT/.venv/bin/python}
[ -x "$PY" ] || PY=$(command -v python3)
export COMPOSE_PROJECT_NAME=${COMPOSE_PROJECT_NAME:-refcart}
export REFCART_PORT=${REFCART_PORT:-8000}
export REFCART_ZENOH_PORT=${REFCART_ZENOH_PORT:-7447}
export REFCART_ZENOH_SECRETS=${REFCART_ZENOH_SECRETS:-$ROOT/var/compose-zenoh}
TOKEN_FILE=${REFCART_TOKEN_FILE:-$ROOT/var/compose-token}
# the engine of our own (only when no engine answers): absolute roots (relative ones make dockerd die)
OWN_SOCK="$CACHE/run/docker.sock"
OWN_PID="$CACHE/run/dockerd.pid"
OWN_STATE="$CACHE/run/host-state"   # what we changed on the host, restored when our dockerd stops
PUBLIC_PYTHON_IMAGE=python:3.11-slim
PUBLIC_ZENOH_IMAGE=eclipse/zenoh:1.10.2
BASE_IMAGE=refcart-base:bookworm        # debootstrapped Debian 12 + a Python venv on PATH
ZENOHD_IMAGE=refcart-zenohd:latest      # the refcart image running session.zenohd
PUBLIC_ROS2_BRIDGE_IMAGE=eclipse/zenoh-bridge-ros2dds:1.10.2
PUBLIC_ROS2_IMAGE=ros:kilted-ros-base
ROS2_BRIDGE_IMAGE=refcart-ros2-bridge:latest   # scripts/ros2-bridge.sh's binary on the base
ROS2_IMAGE=refcart-ros2-robot:latest           # scripts/ros2-venv.sh's wheels on the base
# the legacy builder: docker-compose v1 builds through the API; BuildKit would need Debian's buildx
export DOCKER_BUILDKIT=0 COMPOSE_DOCKER_CLI_BUILD=0

say() { echo "compose: [${SECONDS} s] $*" >&2; }
die() { say "error: $*"; exit 1; }
SUDO=$([ "$(id -u)" = 0 ] || echo sudo)
as_root() { $SUDO "$@"; }

engine_answers() { timeout 20 docker info >/dev/null 2>&1; }

compose() {
  if docker compose version >/dev/null 2>&1; then docker compose "$@"; else docker-compose "$@"; fi
}

install_packages() {  # Debian: the engine, debootstrap and compose v1 when missing
  local missing="" p
  for p in "$@"; do dpkg -s "$p" >/dev/null 2>&1 || missing="$missing $p"; done
  [ -z "$missing" ] && return 0
  command -v apt-get >/dev/null || die "missing:$missing (install a container engine and docker-compose)"
  say "installing Debian packages:$missing"
  as_root apt-get update -qq
  as_root env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends $missing >/dev/null
}

forward_policy() { as_root iptables -S FORWARD 2>/dev/null | sed -n 's/^-P FORWARD //p'; }

own_pid() {  # the PID of our dockerd if it runs
  local pid
  pid=$(cat "$OWN_PID" 2>/dev/null) || return 1
  [ -n "$pid" ] && kill -0 "$pid" 2>/dev/null && echo "$pid"
}

start_own_dockerd() {
  install_packages docker.io
  mkdir -p "$CACHE/data" "$CACHE/exec" "$CACHE/run"
  # dockerd turns on IPv4 forwarding when it is off and then sets the iptables FORWARD policy to DROP,
  # which cuts the bridges of other software on this machine (the network-namespace tests).  Forwarding
  # on beforehand leaves the policy alone; it is put back on `down`.  Whatever happens, a policy that
  # was ACCEPT is ACCEPT again right after the start (docs/deploy-compose.md, "iptables").
  local fwd policy
  fwd=$(cat /proc/sys/net/ipv4/ip_forward)
  policy=$(forward_policy)
  printf 'ip_forward=%s\nforward_policy=%s\n' "$fwd" "$policy" > "$OWN_STATE"
  [ "$fwd" = 1 ] || as_root sh -c 'echo 1 > /proc/sys/net/ipv4/ip_forward'
  say "starting dockerd (data in $CACHE, socket $OWN_SOCK)"
  setsid $SUDO dockerd --host "unix://$OWN_SOCK" --data-root "$CACHE/data" --exec-root "$CACHE/exec" \
    --pidfile "$OWN_PID" >"$CACHE/run/dockerd.log" 2>&1 < /dev/null &
  export DOCKER_HOST="unix://$OWN_SOCK"
  local deadline=$((SECONDS + 90))
  until engine_answers; do
    [ $SECONDS -lt $deadline ] || { tail -5 "$CACHE/run/dockerd.log" >&2; die "dockerd did not answer in 90 s"; }
    sleep 1
  done
  if [ "$policy" = ACCEPT ] && [ "$(forward_policy)" != ACCEPT ]; then
    as_root iptables -P FORWARD ACCEPT
    say "iptables FORWARD policy restored to ACCEPT"
  fi
}

use_engine() {  # DOCKER_HOST of an engine that answers: the user's, else ours (started if need be)
  if [ -z "${DOCKER_HOST:-}" ] && engine_answers; then return 0; fi
  if [ -n "${DOCKER_HOST:-}" ] && [ "$DOCKER_HOST" != "unix://$OWN_SOCK" ]; then
    engine_answers && return 0
    die "DOCKER_HOST=$DOCKER_HOST does not answer"
  fi
  export DOCKER_HOST="unix://$OWN_SOCK"
  engine_answers && return 0
  start_own_dockerd
}

have_image() { docker image inspect "$1" >/dev/null 2>&1; }

pullable() {  # the image is here or can be pulled (a registry that cannot be reached fails, never hangs)
  have_image "$1" && return 0
  say "pulling $1"
  timeout 120 docker pull -q "$1" >/dev/null 2>&1
}

debian_mirror() {  # the Debian mirror apt uses
  [ -n "${REFCART_DEBIAN_MIRROR:-}" ] && { echo "$REFCART_DEBIAN_MIRROR"; return; }
  local m
  m=$(grep -hsE '^(URIs:|deb )' /etc/apt/sources.list /etc/apt/sources.list.d/*.list \
        /etc/apt/sources.list.d/*.sources 2>/dev/null \
      | grep -oE 'https?://[^ ]*/debian/?$|https?://[^ ]*/debian ' | grep -v security | head -1 | tr -d ' ')
  echo "${m:-http://deb.debian.org/debian}"
}

build_base() {  # a python:3.11-slim equivalent from debootstrap, cached as a tarball and as an image
  have_image "$BASE_IMAGE" && return 0
  local tar="$CACHE/base/bookworm-python.tar"
  if [ ! -s "$tar" ]; then
    install_packages debootstrap
    local rootfs="$CACHE/base/rootfs" mirror
    mirror=$(debian_mirror)
    as_root rm -rf "$rootfs"; mkdir -p "$CACHE/base"
    say "debootstrap bookworm from $mirror (once; cached in $CACHE/base)"
    as_root debootstrap --variant=minbase --include=python3,python3-venv,ca-certificates,wget \
      bookworm "$rootfs" "$mirror" > "$CACHE/base/debootstrap.log" 2>&1 \
      || { tail -5 "$CACHE/base/debootstrap.log" >&2; die "debootstrap failed"; }
    as_root chroot "$rootfs" python3 -m venv /opt/python
    as_root rm -rf "$rootfs"/var/cache/apt/archives/*.deb "$rootfs"/var/lib/apt/lists/*
    as_root tar -C "$rootfs" -cf "$tar.tmp" . && mv "$tar.tmp" "$tar"
    as_root rm -rf "$rootfs"
  fi
  say "importing $BASE_IMAGE"
  docker import \
    --change 'ENV PATH=/opt/python/bin:/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin' \
    --change 'ENV LANG=C.UTF-8' --change 'CMD ["python3"]' "$tar" "$BASE_IMAGE" >/dev/null
}

choose_images() {  # the public images where they can be had, else the ones built here
  if [ -z "${REFCART_PYTHON_IMAGE:-}" ]; then
    if pullable "$PUBLIC_PYTHON_IMAGE"; then REFCART_PYTHON_IMAGE=$PUBLIC_PYTHON_IMAGE
    else say "$PUBLIC_PYTHON_IMAGE cannot be pulled: building $BASE_IMAGE"; build_base
      REFCART_PYTHON_IMAGE=$BASE_IMAGE; fi
  fi
  export REFCART_PYTHON_IMAGE
  if [ -z "${REFCART_ZENOH_IMAGE:-}" ]; then
    if pullable "$PUBLIC_ZENOH_IMAGE"; then REFCART_ZENOH_IMAGE=$PUBLIC_ZENOH_IMAGE
    else say "$PUBLIC_ZENOH_IMAGE cannot be pulled: the router runs in $ZENOHD_IMAGE (session.zenohd)"
      REFCART_ZENOH_IMAGE=$ZENOHD_IMAGE; fi
  fi
  export REFCART_ZENOH_IMAGE
}

pick_built() {  # VAR PUBLIC LOCAL BUILD: unless VAR is set, PUBLIC when it can be pulled, else LOCAL, built by
  local var=$1 public=$2 local_image=$3 build=$4  # the function BUILD when it is not here yet
  [ -z "${!var:-}" ] || return 0
  if pullable "$public"; then printf -v "$var" '%s' "$public"; return 0; fi
  printf -v "$var" '%s' "$local_image"
  have_image "$local_image" || "$build"
}

build_ros2_bridge() {  # the bridge image from the cached cargo build of scripts/ros2-bridge.sh
  say "$PUBLIC_ROS2_BRIDGE_IMAGE cannot be pulled: building $ROS2_BRIDGE_IMAGE (scripts/ros2-bridge.sh)"
  local bin ctx="$CACHE/ros2-bridge-context"
  bin=$(bash scripts/ros2-bridge.sh | tail -1)
  [ -x "$bin" ] || die "scripts/ros2-bridge.sh gave no binary"
  rm -rf "$ctx"; mkdir -p "$ctx"; cp "$bin" "$ctx/"
  docker build -q -t "$ROS2_BRIDGE_IMAGE" --build-arg "REFCART_PYTHON_IMAGE=$REFCART_PYTHON_IMAGE" \
    -f docker/ros2-bridge.Dockerfile "$ctx" >/dev/null
  rm -rf "$ctx"
}

build_ros2_robot() {  # the ROS 2 robot image from the pinned wheels of scripts/ros2-venv.sh
  say "$PUBLIC_ROS2_IMAGE cannot be pulled: building $ROS2_IMAGE (the wheels of scripts/ros2-venv.sh)"
  local reqs
  eval "$(grep -m1 '^reqs=' scripts/ros2-venv.sh)"
  docker build -q -t "$ROS2_IMAGE" --build-arg "REFCART_PYTHON_IMAGE=$REFCART_PYTHON_IMAGE" \
    --build-arg "ROS2_REQUIREMENTS=${reqs[*]}" --build-arg "PIP_INDEX_URL=$REFCART_PIP_INDEX_URL" \
    -f docker/ros2-robot.Dockerfile . >/dev/null
}

choose_ros2_images() {  # profile ros2: the bridge and the ROS 2 robot, public or built here
  pick_built REFCART_ROS2_BRIDGE_IMAGE "$PUBLIC_ROS2_BRIDGE_IMAGE" "$ROS2_BRIDGE_IMAGE" build_ros2_bridge
  pick_built REFCART_ROS2_IMAGE "$PUBLIC_ROS2_IMAGE" "$ROS2_IMAGE" build_ros2_robot
  export REFCART_ROS2_BRIDGE_IMAGE REFCART_ROS2_IMAGE
}

build_ca() {  # the machine's extra CA certificates into the build context (gitignored), for pip
  rm -f docker/build-ca/*.crt
  local c
  for c in /usr/local/share/ca-certificates/*.crt /usr/local/share/ca-certificates/*/*.crt; do
    [ -f "$c" ] && cp "$c" docker/build-ca/
  done
  # the index the host's pip uses (never written to a file of the repository)
  export REFCART_PIP_INDEX_URL=${REFCART_PIP_INDEX_URL:-${PIP_INDEX_URL:-$("$PY" -m pip config get global.index-url 2>/dev/null || true)}}
  return 0
}

secrets() {
  local viewer="$REFCART_ZENOH_SECRETS/viewer.json5" rotate=()
  if [ -f "$REFCART_ZENOH_SECRETS/users.txt" ]; then
    grep -q "127.0.0.1:$REFCART_ZENOH_PORT\"" "$viewer" 2>/dev/null && return 1
    rotate=(--rotate)  # another REFCART_ZENOH_PORT: the client configs name the published port
  fi
  PYTHONPATH="$ROOT" "$PY" -m session.zsecrets compose --out "$REFCART_ZENOH_SECRETS" "${rotate[@]}" \
    --client-endpoint "tcp/127.0.0.1:$REFCART_ZENOH_PORT" >/dev/null
}

token() {
  if [ -n "${REFCART_TOKEN:-}" ]; then return; fi
  if [ ! -s "$TOKEN_FILE" ]; then
    mkdir -p "$(dirname "$TOKEN_FILE")"
    (umask 077; "$PY" -c 'import secrets; print(secrets.token_urlsafe(24))' > "$TOKEN_FILE")
  fi
  REFCART_TOKEN=$(cat "$TOKEN_FILE")
  export REFCART_TOKEN
}

up() {
  local sims=3 ros2=0 a
  for a in "$@"; do
    case "$a" in
      --ros2) ros2=1 ;;
      *) [[ "$a" =~ ^[0-9]+$ ]] || die "SIMS must be a number, not '$a'"; sims=$a ;;
    esac
  done
  use_engine
  install_packages docker-compose 2>/dev/null || true
  command -v docker-compose >/dev/null || docker compose version >/dev/null 2>&1 || die "no docker compose"
  token
  local recreate=() profile=()
  secrets && recreate=(--force-recreate)
  choose_images
  build_ca
  say "building the images"
  compose build -q service >/dev/null || compose build service
  if [ "$REFCART_ZENOH_IMAGE" = "$ZENOHD_IMAGE" ]; then
    docker build -q -t "$ZENOHD_IMAGE" -f docker/zenohd.Dockerfile docker >/dev/null
  fi
  if [ "$ros2" = 1 ]; then
    profile=(--profile ros2)
    choose_ros2_images
    compose "${profile[@]}" build -q ros2-adapter >/dev/null || compose "${profile[@]}" build ros2-adapter
  fi
  say "starting the fleet ($sims sims$([ "$ros2" = 1 ] && echo ", profile ros2"))"
  compose "${profile[@]}" up -d --no-build "${recreate[@]}" --scale "sim=$sims" --remove-orphans
  wait_ready $((sims + ros2))
  summary "$sims" "$ros2"
}

wait_ready() {  # the service answers and the sims' carts are online (as `refcart up` waits)
  local want=$1 deadline=$((SECONDS + ${REFCART_COMPOSE_READY_TIMEOUT:-240}))
  until REFCART_TOKEN="$REFCART_TOKEN" "$PY" - "$REFCART_PORT" "$want" <<'EOF'
import json, os, sys, urllib.request
port, want = sys.argv[1], int(sys.argv[2])
req = urllib.request.Request(f"http://127.0.0.1:{port}/v1/robots",
                             headers={"Authorization": "Bearer " + os.environ["REFCART_TOKEN"]})
try:
    robots = json.load(urllib.request.urlopen(req, timeout=3))
except Exception:
    sys.exit(1)
items = robots if isinstance(robots, list) else robots.get("robots", robots.get("items", []))
sys.exit(0 if sum(1 for r in items if r.get("online")) >= want else 1)
EOF
  do
    if [ $SECONDS -ge $deadline ]; then compose ps >&2; die "the fleet is not ready (service, $want carts online)"; fi
    sleep 2
  done
}

summary() {
  local base="http://127.0.0.1:$REFCART_PORT" conf="$REFCART_ZENOH_SECRETS/viewer.json5"
  local prefix=${REFCART_PREFIX:-refcart}
  echo "refcart is up in containers (project $COMPOSE_PROJECT_NAME, engine $DOCKER_HOST): $base/"
  echo "  dashboard: $base/#token=$REFCART_TOKEN"
  echo "  API docs:  $base/docs"
  echo "  token:     $REFCART_TOKEN"
  echo "  carts:     $1 sims (sim-<container id>)$([ "${2:-0}" = 1 ] && echo ", cart7 (ROS 2 robot /robot7 behind the bridge)")"
  echo "  zenoh:     tcp/127.0.0.1:$REFCART_ZENOH_PORT (prefix '$prefix'), authenticated users, access control"
  echo "  viewer:    user viewer, password $(cat "$REFCART_ZENOH_SECRETS/viewer.password") (read-only)"
  echo "  zenoh client config: $conf"
  echo "  subscribe to Zenoh telemetry:"
  echo "    $PY -c \"import zenoh, time; s = zenoh.open(zenoh.Config.from_file('$conf')); s.declare_subscriber('$prefix/*/telemetry', lambda m: print(m.key_expr, m.payload.to_string(), flush=True)); time.sleep(1e9)\""
  echo "  docker:    eval \"\$(scripts/compose.sh env)\"; docker-compose ps"
  echo "  stop:      make compose-down"
}

env_out() {
  use_engine >/dev/null
  token
  echo "export DOCKER_HOST=$DOCKER_HOST COMPOSE_PROJECT_NAME=$COMPOSE_PROJECT_NAME"
  echo "export REFCART_PORT=$REFCART_PORT REFCART_ZENOH_PORT=$REFCART_ZENOH_PORT REFCART_ZENOH_SECRETS=$REFCART_ZENOH_SECRETS"
  echo "export REFCART_TOKEN=$REFCART_TOKEN"
  echo "export REFCART_PYTHON_IMAGE=${REFCART_PYTHON_IMAGE:-$( have_image $BASE_IMAGE && echo $BASE_IMAGE || echo $PUBLIC_PYTHON_IMAGE)}"
  echo "export REFCART_ZENOH_IMAGE=${REFCART_ZENOH_IMAGE:-$( have_image $ZENOHD_IMAGE && echo $ZENOHD_IMAGE || echo $PUBLIC_ZENOH_IMAGE)}"
  echo "export REFCART_ROS2_BRIDGE_IMAGE=${REFCART_ROS2_BRIDGE_IMAGE:-$( have_image $ROS2_BRIDGE_IMAGE && echo $ROS2_BRIDGE_IMAGE || echo $PUBLIC_ROS2_BRIDGE_IMAGE)}"
  echo "export REFCART_ROS2_IMAGE=${REFCART_ROS2_IMAGE:-$( have_image $ROS2_IMAGE && echo $ROS2_IMAGE || echo $PUBLIC_ROS2_IMAGE)}"
}

stop_own_dockerd() {
  local pid
  pid=$(own_pid) || return 0
  if [ -n "$(docker ps -q 2>/dev/null)" ]; then
    say "dockerd $pid still runs other containers: left running"; return 0
  fi
  say "stopping dockerd $pid"
  as_root kill -TERM "$pid"
  local deadline=$((SECONDS + 60))
  while kill -0 "$pid" 2>/dev/null; do
    [ $SECONDS -lt $deadline ] || { as_root kill -KILL "$pid"; break; }
    sleep 0.5
  done
  if [ -f "$OWN_STATE" ]; then  # what start_own_dockerd changed on the host
    local fwd policy
    fwd=$(sed -n 's/^ip_forward=//p' "$OWN_STATE"); policy=$(sed -n 's/^forward_policy=//p' "$OWN_STATE")
    [ -n "$policy" ] && [ "$(forward_policy)" != "$policy" ] && as_root iptables -P FORWARD "$policy"
    [ -n "$fwd" ] && as_root sh -c "echo $fwd > /proc/sys/net/ipv4/ip_forward"
    rm -f "$OWN_STATE"
  fi
}

down() {
  local args=(down --remove-orphans)
  [ "${1:-}" = "-v" ] && args+=(--volumes)
  if [ -z "${DOCKER_HOST:-}" ] && engine_answers; then :
  else
    export DOCKER_HOST=${DOCKER_HOST:-unix://$OWN_SOCK}
    engine_answers || { say "no engine runs: nothing to stop"; return 0; }
  fi
  # the file resolves only with a token; down needs none of the values
  REFCART_TOKEN=${REFCART_TOKEN:-down} compose --profile ros2 "${args[@]}"
  [ "$DOCKER_HOST" = "unix://$OWN_SOCK" ] && stop_own_dockerd
  return 0
}

case "${1:-}" in
  up) shift; up "$@" ;;
  down) shift; down "$@" ;;
  env) env_out ;;
  *) echo "usage: scripts/compose.sh up [SIMS] [--ros2] | down [-v] | env" >&2; exit 2 ;;
esac
