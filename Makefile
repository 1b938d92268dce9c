# Two commands do everything on a fresh machine: `make demo` and `make test`.
# Both create .venv and install the wheels on first use and reuse them afterwards.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
OUT ?= results/demo
# The demo and the tests discover nodes on this host only unless the caller chose a range
# (e.g. `ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET make demo`; docs/security.md).
ROS_AUTOMATIC_DISCOVERY_RANGE ?= LOCALHOST
export ROS_AUTOMATIC_DISCOVERY_RANGE

.PHONY: demo test bench venv clean

venv: $(STAMP)

$(STAMP): requirements.txt requirements-ros.txt requirements-test.txt setup.py
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -r requirements.txt -r requirements-ros.txt -r requirements-test.txt
	touch $(STAMP)

demo: $(STAMP)
	$(PY) -m coord_nn_control.launcher --out $(OUT)

test: $(STAMP)
	$(PY) -m pytest

# The benchmark suite (minutes; not part of `make test`): table on stdout, JSON in results/,
# the machine, date and table in docs/benchmarks.md.
bench: $(STAMP)
	$(PY) -m benchmarks --out results/bench.json --docs docs/benchmarks.md

clean:
	rm -rf $(VENV) results build install log
