# Two commands on a fresh machine: `make demo` and `make test`. Both set everything up first.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
PIP    := $(PY) -m pip
# torch is pinned to the CPU build through constraints.txt (pyproject.toml keeps a range for users)
STAMP  := $(VENV)/.installed

.PHONY: install demo test test-slow bench reproduce reproduce-paper docs clean

$(PY):
	$(PYTHON) -m venv $(VENV)
	$(PIP) install --quiet --upgrade pip

$(STAMP): $(PY) pyproject.toml constraints.txt plugins/robustgame-example/pyproject.toml
	$(PIP) install --quiet -c constraints.txt -e ".[dev,sweep]"
	# the example plugin, installed as a user would install theirs: its entry point is how every
	# process (Ray's workers too) finds its scheme and condition; the test suite checks them
	$(PIP) install --quiet --no-deps --no-build-isolation -e plugins/robustgame-example
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(PY) -m robustgame.cli demo

test: $(STAMP)
	$(PY) -m pytest -q

test-slow: $(STAMP)
	$(PY) -m pytest -q --runslow -m slow

bench: $(STAMP)
	$(PY) benchmarks/mpc.py
	$(PY) benchmarks/game.py

# The paper-size experiments, every scheme, seeds 0-4, in one pool of Ray workers on this machine
# (the slowest configuration first, so the short runs fill the CPUs at the end), each sweep in
# runs/reproduce/<config>/ with its summary.md (docs/reproduction.md quotes them).
# reproduce-paper: the paper's two (lane change, ARIMA); reproduce: those and the CV-residual lane
# change (after reproduce-paper, only the residual runs are left to run: finished runs are kept).
SEEDS ?= 0-4
reproduce: $(STAMP)
	$(PY) -m robustgame.cli sweep configs/lane_change_residual.yaml configs/lane_change.yaml configs/arima.yaml \
	    --seeds $(SEEDS) --out runs/reproduce --cpus-per-task 1

reproduce-paper: $(STAMP)
	$(PY) -m robustgame.cli sweep configs/lane_change.yaml configs/arima.yaml \
	    --seeds $(SEEDS) --out runs/reproduce --cpus-per-task 1

docs: $(STAMP)
	$(PIP) install --quiet -c constraints.txt -e ".[dev,sweep,docs]"
	$(PY) -m sphinx -W --keep-going -b html docs docs/_build/html

clean:
	rm -rf $(VENV) docs/_build .pytest_cache
