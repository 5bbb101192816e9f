# Set-up and the main jobs. Every target creates the virtual environment it needs.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
# DDS stays on loopback, on a domain id of this run's own.
export ROS_AUTOMATIC_DISCOVERY_RANGE := LOCALHOST
export ROS_DOMAIN_ID ?= $(shell echo $$(( $$$$ % 90 + 5 )))
export PYTHONUNBUFFERED := 1

.PHONY: venv test lint demo bench clean

venv: $(STAMP)

$(STAMP): requirements.txt setup.py setup.cfg package.xml requirements-build.txt \
		tools/build_tf2_msgs.sh $(wildcard tools/tf2_msgs/* tools/tf2_msgs/msg/*)
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade 'pip>=23'
	$(BIN)/python -m pip install --quiet -r requirements.txt
	bash tools/build_tf2_msgs.sh $(VENV)
	$(BIN)/python -m pip install --quiet --no-deps -e .
	touch $(STAMP)

test: $(STAMP)
	$(BIN)/python -m pytest test

lint: $(STAMP)
	$(BIN)/python -m pytest test/test_code_style.py test/test_layering.py

demo: $(STAMP)
	$(BIN)/monet-ros demo

bench: $(STAMP)
	$(BIN)/monet-ros bench

clean:
	rm -rf $(VENV) build install log *.egg-info
