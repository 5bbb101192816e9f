# Set-up and the main jobs. Every target creates the virtual environment it needs.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
# DDS stays on loopback, on a domain id of this run's own.
export ROS_AUTOMATIC_DISCOVERY_RANGE := LOCALHOST
export ROS_DOMAIN_ID ?= $(shell echo $$(( $$$$ % 90 + 5 )))
export PYTHONUNBUFFERED := 1
# Python keeps its compiled modules (__pycache__, git-ignored), where a shell that sets
# PYTHONDONTWRITEBYTECODE would have every process compile them again: each node start its
# monet_ros modules, each pytest worker its rewritten test files (10 s of CPU a worker).
# make test-fast here: 42.3 s with the variable set; without it 45.2 s on a first (cold) run
# and 37.2 s on the next.
unexport PYTHONDONTWRITEBYTECODE

.PHONY: venv test test-fast lint demo bench clean firmware-deps firmware upload

venv: $(STAMP)

$(STAMP): requirements.txt setup.py setup.cfg package.xml requirements-build.txt \
		tools/build_tf2_msgs.sh $(wildcard tools/tf2_msgs/* tools/tf2_msgs/msg/*)
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade 'pip>=23'
	$(BIN)/python -m pip install --quiet -r requirements.txt
	bash tools/build_tf2_msgs.sh $(VENV)
	$(BIN)/python -m pip install --quiet --no-deps -e .
	touch $(STAMP)

# The whole suite on pytest-xdist workers, each on a ROS domain of its own (test/conftest.py):
# whole files to a worker, the longest files first. Much of the suite waits on node processes, so
# 4 workers on the two cores beat 2 and 3 (2026-12-23: 13 min against 21 and 19, on a loaded
# machine; 24 min in one process). PYTEST_WORKERS=N picks another count, 0 runs it in-process.
PYTEST_WORKERS ?= 4
xdist = $(if $(filter 0,$(1)),,-n $(1) --dist loadfile --no-loadscope-reorder)

test: $(STAMP) firmware-deps
	$(BIN)/python -m pytest $(call xdist,$(PYTEST_WORKERS)) test

# The edit loop's tier: everything but the tests marked slow (nodes, stacks, processes, seconds).
# Short CPU-bound tests: one worker a core (each worker collects the whole suite first).
FAST_WORKERS ?= 2
test-fast: $(STAMP) firmware-deps
	$(BIN)/python -m pytest $(call xdist,$(FAST_WORKERS)) -m 'not slow' test

lint: $(STAMP)
	$(BIN)/python -m pytest test/test_code_style.py test/test_layering.py

demo: $(STAMP)
	$(BIN)/monet-ros demo

# Every section, kept on file as bench_results/<CPU model>_<date>/bench.json (never overwritten:
# a second run that day is bench-2.json); BENCH_ARGS adds options, e.g. --note 'machine shared'.
bench: $(STAMP)
	$(BIN)/monet-ros bench --results bench_results $(BENCH_ARGS)

# The Arduino firmware (firmware/): Debian packages (installed when missing and root), the
# Nano build (build/firmware/monet_nano.elf, .hex) and flashing through avrdude.
firmware-deps:
	@bash tools/install_firmware_deps.sh

firmware: firmware-deps
	$(MAKE) -C firmware/monet_nano

# make upload PORT=/dev/ttyUSB0 [BOARD_SUB=atmega328old for a Nano with the old bootloader]
upload: firmware
	@test -n "$(PORT)" || { echo 'make upload PORT=/dev/ttyUSB0: name the Nano'"'"'s port' >&2; exit 1; }
	$(MAKE) -C firmware/monet_nano upload MONITOR_PORT=$(PORT)

clean:
	rm -rf $(VENV) build install log *.egg-info
