# The two commands of the README:
#   make demo   -- one simulated MultiSCOPE trial: prints its errors, writes trial.png
#   make test   -- the test suite
# Both create .venv and install the project into it on first use.
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

$(STAMP): pyproject.toml
	@command -v $(PYTHON) >/dev/null 2>&1 || { echo "error: $(PYTHON) not found (set PYTHON=...)"; exit 2; }
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[sim,bags,calib,test,bench]'
	touch $(STAMP)

.PHONY: demo test bench install
install: $(STAMP)

demo: $(STAMP)
	$(BIN)/multiscope trial --tool wrench --random-offset --seed 0 --picture trial.png --json trial.json

test: $(STAMP)
	$(BIN)/python -m pytest -q -n 2 tests

bench: $(STAMP)
	$(BIN)/python benchmarks/qp_throughput.py
	$(BIN)/python benchmarks/trial_speed.py
