# refcart — the two commands: `make run` and `make test`.
SHELL := /bin/bash
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
# Debian packages the test suite needs (installed by `make test` when missing): the browser of the
# dashboard tests, docker-compose to validate and run the compose file, iproute2 for the network
# namespaces of the ROS 2 and multi-host tests, docker.io and debootstrap for the containerised fleet
# (tests/deploy/test_compose.py, `make compose-up`), mosquitto (the MQTT broker of the VDA 5050 tests and
# `refcart up --vda5050`), nodejs (the VDA 5050 master of the interop tests, `make vda5050-master`). The
# bridge's build needs (cmake, libclang-dev) are installed by scripts/ros2-bridge.sh itself.
APT_PACKAGES := chromium docker-compose iproute2 docker.io debootstrap mosquitto nodejs
PYTEST_ARGS ?=
PYTEST_JOBS ?= 2

SIMS ?= 3

.PHONY: install run test lint bench system-deps ros2-bridge ros2-venv vda5050-master clean compose-up compose-down

$(STAMP): pyproject.toml constraints.txt
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -c constraints.txt -e '.[test]'
	@touch $(STAMP)

install: $(STAMP)

# `make run` is `refcart up`; `make run UP_ARGS=--vda5050` also starts the MQTT broker and the VDA 5050
# adapter of every cart (docs/vda5050.md), and prints the master's login.
UP_ARGS ?=
run: install
	$(BIN)/refcart up $(UP_ARGS)

system-deps:
	@missing=""; for p in $(APT_PACKAGES); do dpkg -s $$p >/dev/null 2>&1 || missing="$$missing $$p"; done; \
	if [ -n "$$missing" ]; then \
	  echo "installing Debian packages:$$missing"; \
	  SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
	  $$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq --no-install-recommends $$missing; \
	fi

# zenoh-bridge-ros2dds from robots/ros2/bridge (pinned Cargo.toml/Cargo.lock), built once and cached in
# ~/.cache/refcart/ros2-bridge/ (about 10 min cold on 2 cores, instant when warm); prints its path last.
ros2-bridge:
	@bash scripts/ros2-bridge.sh

# The ROS 2 (Kilted, Fast DDS) Python venv for the ROS interop tests, cached in ~/.cache/refcart/ros2-venv.
ros2-venv:
	@bash scripts/ros2-venv.sh

# The third-party VDA 5050 master of tests/vda5050 (vda-5050-lib from npm, pinned by its package-lock.json):
# `npm ci` into tests/vda5050/master/node_modules (gitignored), again only when the lockfile changes; Debian's
# npm is installed first where nodejs came without it.
VDA_MASTER := tests/vda5050/master
$(VDA_MASTER)/node_modules/.package-lock.json: $(VDA_MASTER)/package-lock.json $(VDA_MASTER)/package.json
	@command -v npm >/dev/null || { SUDO=$$( [ "$$(id -u)" = 0 ] || echo sudo ); \
	  $$SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $$SUDO apt-get install -y -qq --no-install-recommends npm; }
	cd $(VDA_MASTER) && npm ci --no-audit --no-fund --loglevel=error

vda5050-master: $(VDA_MASTER)/node_modules/.package-lock.json

# docker-compose.yml on this machine (docs/deploy-compose.md): a dockerd of its own when none answers (data in
# ~/.cache/refcart/docker), the Zenoh secrets, the images (built from a debootstrapped Debian where no
# registry answers), `up` with SIMS sims (ROS2=1: the profile ros2 too, cart7); prints the URL, token and
# viewer config.  compose-down stops it all (and that dockerd); VOLUMES=1 drops the goal log too.
compose-up: install
	@REFCART_PYTHON=$(abspath $(BIN))/python bash scripts/compose.sh up $(SIMS) $(if $(ROS2),--ros2)

compose-down:
	@bash scripts/compose.sh down $(if $(VOLUMES),-v)

lint: install
	$(BIN)/ruff check .
	$(BIN)/lint-imports

# The suite in two parts: every test but the `solo` ones on PYTEST_JOBS workers (pytest-xdist, a module per
# worker: module fixtures such as a `refcart up` are started once), then the `solo` ones (they assert latency
# bounds) alone on the machine. Both parts always run; the target fails if either does.
test: install system-deps ros2-venv ros2-bridge vda5050-master
	$(BIN)/ruff check .
	$(BIN)/lint-imports
	@rc=0; \
	$(BIN)/python -m pytest -n $(PYTEST_JOBS) --dist loadfile -m "not solo" --durations=20 $(PYTEST_ARGS) || rc=$$?; \
	$(BIN)/python -m pytest -m solo --durations=10 $(PYTEST_ARGS) || rc=$$?; \
	exit $$rc

# make bench: every benchmark of bench/run_all.py (its FULL table: bench/lifelong.py at N = 10, 25, 50, 100
# and T = 10 min), then docs/performance.md.
bench: install
	$(BIN)/python -m bench.run_all

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache .hypothesis tests/artifacts
