# refcart in containers: a zenohd router, the REST service, one tracker and simulated carts.
#
#   REFCART_TOKEN=$(openssl rand -hex 16) docker compose up --build --scale sim=5
#
# Every refcart process connects to zenohd over TCP (no multicast scouting anywhere). Each sim container
# names its cart after its hostname (the container id), so `--scale sim=N` gives N distinct robots,
# and starts it at a grid slot derived from a hash of that name (`refcart sim --pose-from-id`).
# The service listens on 127.0.0.1:${REFCART_PORT:-8000} of the host; its goal log is in the `data` volume.
# See docs/deploy-compose.md.

x-refcart: &refcart
  build: .
  image: refcart:latest
  restart: unless-stopped
  environment: &env
    REFCART_PREFIX: refcart
  depends_on:
    zenohd:
      condition: service_healthy

services:
  zenohd:
    image: eclipse/zenoh:1.10.2  # same release as the eclipse-zenoh Python package (constraints.txt)
    restart: unless-stopped
    command: ["--listen", "tcp/0.0.0.0:7447", "--no-multicast-scouting", "--rest-http-port", "8000"]
    healthcheck:
      # the REST plugin answers once the router runs (busybox wget of the alpine-based image)
      test: ["CMD-SHELL", "wget -q -O /dev/null 'http://127.0.0.1:8000/@/*/router' || exit 1"]
      interval: 5s
      timeout: 3s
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
    ports:
      - "127.0.0.1:${REFCART_PORT:-8000}:8000"
    volumes:
      - data:/data
    healthcheck:
      test: ["CMD", "python", "-m", "refcart.healthcheck", "http", "http://127.0.0.1:8000/readyz"]
      interval: 5s
      timeout: 4s
      retries: 12
      start_period: 20s

  tracker:
    <<: *refcart
    command: ["tracker", "--connect", "tcp/zenohd:7447"]
    healthcheck:
      test: ["CMD", "python", "-m", "refcart.healthcheck", "zenoh", "refcart/alive/tracker/*",
             "--connect", "tcp/zenohd:7447"]
      interval: 10s
      timeout: 8s
      retries: 6
      start_period: 15s

  sim:
    <<: *refcart
    # one simulated cart per container, named after the container's hostname, its start pose derived from it
    entrypoint: ["sh", "-c"]
    command: ["exec refcart sim --robot \"sim-$${HOSTNAME}\" --pose-from-id --connect tcp/zenohd:7447"]
    healthcheck:
      test: ["CMD-SHELL", "python -m refcart.healthcheck zenoh \"refcart/alive/robot/sim-$${HOSTNAME}\" --connect tcp/zenohd:7447"]
      interval: 10s
      timeout: 8s
      retries: 6
      start_period: 15s
    depends_on:
      zenohd:
        condition: service_healthy
      tracker:
        condition: service_healthy

volumes:
  data:
