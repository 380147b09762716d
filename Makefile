# Two commands on a fresh machine: `make run` and `make test`.
PY ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
DEV_STAMP := $(VENV)/.installed-dev

.PHONY: run test test-slow lint bench bench-highway bench-drivers bench-highway-fidelity bench-segments bench-scale bench-targets bench-calibration bench-peers clean

LOG := $(VENV)/install.log
# set-up output goes to $(LOG), and is shown only when a step fails
QUIET = >> $(LOG) 2>&1 || { cat $(LOG); echo "set-up failed (log: $(LOG))"; exit 1; }

$(STAMP): pyproject.toml
	@echo "installing tiebreak into $(VENV) (log: $(LOG))"
	@$(PY) -m venv $(VENV)
	@: > $(LOG)
	@$(BIN)/pip install -q --upgrade pip $(QUIET)
	@$(BIN)/pip install -q -e . $(QUIET)
	@touch $(STAMP)

$(DEV_STAMP): $(STAMP)
	@echo "installing the dev extras (log: $(LOG))"
	@$(BIN)/pip install -q -e '.[dev]' $(QUIET)
	@touch $(DEV_STAMP)

run: $(STAMP)  ## the whole pipeline on the embedded default (env=grid)
	$(BIN)/tiebreak run env=grid

test: $(DEV_STAMP)  ## the default test suite, on 2 worker processes (pytest-xdist)
	$(BIN)/python -m pytest -q -n 2

test-slow: $(DEV_STAMP)  ## the long end-to-end checks (marked slow); .ci/run runs them after make test
	$(BIN)/python -m pytest -q -n 2 -m slow

lint: $(DEV_STAMP)  ## ruff, and the layer contracts of docs/architecture.md (import-linter)
	$(BIN)/ruff check tiebreak tests bench
	$(BIN)/lint-imports

bench: $(STAMP)  ## speed figures, measured side by side in one run
	$(BIN)/python bench/bench_grid.py

bench-scale: $(STAMP)  ## time and peak memory of every stage against grid size, horizon, demos, rollouts
	$(BIN)/python bench/bench_scale.py

bench-targets: $(STAMP)  ## the defaults' speed targets (user maps, generated 60x60, Taxi) beside irl=maxent
	$(BIN)/python bench/bench_scale.py --targets --limit=240

bench-calibration: $(STAMP)  ## the verdict's error: defaults vs exact oracle verdicts on 400 untuned cases (bench/out/calibration.json)
	$(BIN)/python bench/bench_calibration.py --workers 2 --more 90 --extra 100

# imitation 1.0.1 pins gymnasium 0.29 and stable-baselines3 2.2: it gets a venv of its own
PEERS := .venv-peers
$(PEERS)/.installed:
	$(PY) -m venv $(PEERS)
	$(PEERS)/bin/pip install -q --upgrade pip
	$(PEERS)/bin/pip install -q "imitation==1.0.1" "torch==2.13.0" "numpy<2"
	touch $@

bench-peers: $(STAMP) $(PEERS)/.installed  ## tiebreak's MaxEnt IRL vs imitation's MCE IRL on the same MDP and demos
	$(BIN)/python bench/bench_peers.py --peer-python $(PEERS)/bin/python

bench-highway: $(STAMP)  ## the default highway pipeline end to end, timed per stage
	$(BIN)/python bench/bench_highway.py

bench-segments: $(STAMP)  ## segment filtering against filter and ties (bench/out/segments.json)
	$(BIN)/python bench/bench_segments.py

bench-drivers: $(STAMP)  ## the scripted highway drivers over 300 seeds (0-299, tuned on; 1000-1299, not), with and without their lookahead and jam escape
	$(BIN)/python bench/bench_drivers.py --first-seed 0
	$(BIN)/python bench/bench_drivers.py --first-seed 1000

bench-highway-fidelity: $(STAMP)  ## highway user planners against their demonstrations and the drivers' own verdicts, demo seeds 0-9, irl=deep_choice on the Kinematics observation (default) and on the raw observables vs irl=choice vs irl=sampled
	$(BIN)/python bench/bench_highway_fidelity.py

clean:
	rm -rf outputs .pytest_cache
