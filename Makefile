# Set-up and the main jobs. Every target creates the virtual environment it needs.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
# DDS stays on loopback, on a domain id of this run's own.
export ROS_AUTOMATIC_DISCOVERY_RANGE := LOCALHOST
export ROS_DOMAIN_ID ?= $(shell echo $$(( $$$$ % 90 + 5 )))
export PYTHONUNBUFFERED := 1

.PHONY: venv test lint demo bench clean firmware-deps firmware upload

venv: $(STAMP)

$(STAMP): requirements.txt setup.py setup.cfg package.xml requirements-build.txt \
		tools/build_tf2_msgs.sh $(wildcard tools/tf2_msgs/* tools/tf2_msgs/msg/*)
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade 'pip>=23'
	$(BIN)/python -m pip install --quiet -r requirements.txt
	bash tools/build_tf2_msgs.sh $(VENV)
	$(BIN)/python -m pip install --quiet --no-deps -e .
	touch $(STAMP)

test: $(STAMP) firmware-deps
	$(BIN)/python -m pytest test

lint: $(STAMP)
	$(BIN)/python -m pytest test/test_code_style.py test/test_layering.py

demo: $(STAMP)
	$(BIN)/monet-ros demo

bench: $(STAMP)
	$(BIN)/monet-ros bench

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
