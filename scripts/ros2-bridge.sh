#!/usr/bin/env bash
# Build (once) and cache zenoh-bridge-ros2dds from robots/ros2/bridge.
#
#   bash scripts/ros2-bridge.sh        # prints the binary's absolute path last
#
# The binary is cached outside the clone, keyed by a hash of the sources:
#   ${REFCART_CACHE:-$HOME/.cache/refcart}/ros2-bridge/<key>/zenoh-bridge-ros2dds
# When it already exists this is a no-op (well under a second). A cold build
# takes ~10-25 min on 2 cores; it runs under `nice -n 19` with
# REFCART_BUILD_JOBS (default 2) jobs. Build output goes to stderr.
set -euo pipefail

root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
src="$root/robots/ros2/bridge"
cache="${REFCART_CACHE:-$HOME/.cache/refcart}/ros2-bridge"
key="$(cat "$src/Cargo.lock" "$src/Cargo.toml" "$src/src/main.rs" | sha256sum | cut -c1-16)"
bin="$cache/$key/zenoh-bridge-ros2dds"

if [[ ! -x "$bin" ]]; then
  {
    mkdir -p "$cache"
    # Serialise concurrent cold runs; the second one finds the binary ready.
    exec 9>"$cache/.lock"
    flock 9
    if [[ ! -x "$bin" ]]; then
      # cyclors (CycloneDDS inside the plugin) needs cmake, a C compiler and
      # libclang (bindgen).
      missing=()
      for pkg in cmake libclang-dev pkg-config gcc g++ make; do
        dpkg -s "$pkg" >/dev/null 2>&1 || missing+=("$pkg")
      done
      if ((${#missing[@]})); then
        echo "ros2-bridge: installing ${missing[*]}"
        apt-get update -qq
        DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends "${missing[@]}"
      fi
      if ! command -v cargo >/dev/null && [[ -x "$HOME/.cargo/bin/cargo" ]]; then
        export PATH="$HOME/.cargo/bin:$PATH"
      fi
      command -v cargo >/dev/null || { echo "ros2-bridge: cargo not found" ; exit 1; }
      echo "ros2-bridge: building $key (slow: ~10-25 min on 2 cores)"
      start=$SECONDS
      CARGO_TARGET_DIR="$cache/target" nice -n 19 \
        cargo build --release --locked -j "${REFCART_BUILD_JOBS:-2}" \
        --manifest-path "$src/Cargo.toml"
      echo "ros2-bridge: built in $((SECONDS - start)) s"
      mkdir -p "$cache/$key"
      cp "$cache/target/release/zenoh-bridge-ros2dds" "$bin.tmp"
      mv "$bin.tmp" "$bin"
    fi
  } >&2
fi
echo "$bin"
