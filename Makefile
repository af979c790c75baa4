# cablecal: set-up, demo pipeline, tests, benchmarks.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
DEMO   ?= out/demo
CONFIG ?= configs/default.toml
export XLA_FLAGS ?= --xla_cpu_multi_thread_eigen=true
export PYTHONUNBUFFERED := 1
# pytest-xdist processes of `make test` (each takes one test file at a time)
TEST_WORKERS ?= 2

.PHONY: install demo test test-fast test-slow test-profile bench ledger ledger-check lint clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[dev]'
	touch $(STAMP)

install: $(STAMP)

## demo: simulate three payloads, fit 17 kg, transfer to 33 kg with 20 samples (beside
## scratch and linear), fit 33 kg on all rows, identify the robot's physics from 300 rows of
## 33 kg and fit 20 rows on top of it, evaluate on a held-out set, export a table, verify it in
## closed loop, and print one summary table (with the physics-only row).
demo: $(STAMP)
	@mkdir -p $(DEMO)/results
	$(BIN)/cablecal simulate --config $(CONFIG) --payload 5 --payload 17 --payload 33 \
	    --samples 2000 --sampling sobol --seed 0 --out $(DEMO)/sim
	$(BIN)/cablecal simulate --config $(CONFIG) --payload 33 --samples 1000 \
	    --sampling uniform --seed 1 --out $(DEMO)/test --prefix test
	$(BIN)/cablecal fit $(DEMO)/sim/sim_17kg.csv --out $(DEMO)/models/m17
	$(BIN)/cablecal fit $(DEMO)/sim/sim_33kg.csv --out $(DEMO)/models/m33_transfer_n20 \
	    --init $(DEMO)/models/m17 --samples 20 --seed 0
	$(BIN)/cablecal fit $(DEMO)/sim/sim_33kg.csv --out $(DEMO)/models/m33_scratch_n20 \
	    --samples 20 --seed 0
	$(BIN)/cablecal fit $(DEMO)/sim/sim_33kg.csv --out $(DEMO)/models/m33_full
	$(BIN)/cablecal identify $(DEMO)/sim/sim_33kg.csv --config $(CONFIG) --samples 300 \
	    --folds 0 --frame none --out $(DEMO)/robot_33kg.toml
	$(BIN)/cablecal evaluate $(DEMO)/robot_33kg.toml $(DEMO)/test/test_33kg.csv --json \
	    > $(DEMO)/results/physics_33kg.json
	$(BIN)/cablecal fit $(DEMO)/sim/sim_33kg.csv --out $(DEMO)/models/m33_physics_n20 \
	    --physics $(DEMO)/robot_33kg.toml --samples 20 --seed 0
	for m in m33_transfer_n20 m33_scratch_n20 m33_physics_n20 m33_full; do \
	    $(BIN)/cablecal evaluate $(DEMO)/models/$$m $(DEMO)/test/test_33kg.csv --json \
	        > $(DEMO)/results/$$m.json || exit 1; done
	$(BIN)/cablecal evaluate $(DEMO)/models/m33_transfer_n20 $(DEMO)/test/test_33kg.csv \
	    --plot $(DEMO)/errors_33kg_transfer_n20.png > /dev/null
	$(BIN)/cablecal export $(DEMO)/models/m33_full --out $(DEMO)/table_33kg.csv --config $(CONFIG)
	$(BIN)/cablecal verify $(DEMO)/table_33kg.csv --config $(CONFIG) --payload 33 \
	    --model $(DEMO)/models/m33_full --samples 1000 --seed 2 --json \
	    > $(DEMO)/results/closed_loop_m33_full.json
	$(BIN)/cablecal summary $(DEMO)/results/*.json
	@echo "demo artefacts in $(DEMO)/ (datasets, models, table_33kg.csv, results/*.json, plot)"
	$(BIN)/cablecal report $(DEMO)/models/m33_full $(DEMO)/robot_33kg.toml \
	    --data $(DEMO)/sim/sim_33kg.csv --test $(DEMO)/test/test_33kg.csv \
	    --table $(DEMO)/table_33kg.csv --verify $(DEMO)/results/closed_loop_m33_full.json \
	    --out $(DEMO)/report.html
	@echo "report: $(DEMO)/report.html"

## test: every test but those marked slow (what .ci/run runs); test-fast: the inner loop, the
## tests marked fast (unit tests, the CLI contract and refusals, small physics; <= 90 s on 2
## cores with a cold compile cache). Each run ends with its ten slowest tests and the total.
test: $(STAMP)
	$(BIN)/python -m pytest -q -n $(TEST_WORKERS) --dist loadfile --durations=10 -m "not slow"

test-fast: $(STAMP)
	$(BIN)/python -m pytest -q -n $(TEST_WORKERS) --dist loadfile --durations=10 -m "fast and not slow"

## test-slow: the long runs `make test` leaves out (the 32,768-world settle chunk, the tests of
## over 30 s in a full run, listed in benchmarks/RESULTS.md); run before a release
test-slow: $(STAMP)
	$(BIN)/python -m pytest -q --durations=10 -m slow

## test-profile: `make test` with every test's wall and CPU seconds and the XLA compilations it
## caused recorded (tests/compile_profile.py), then summed by file, test and compiled function
PROFILE ?= out/test-profile
test-profile: $(STAMP)
	rm -rf $(PROFILE)
	CABLECAL_TEST_PROFILE=$(abspath $(PROFILE)) $(MAKE) test
	$(BIN)/python benchmarks/test_profile.py $(PROFILE) --json $(PROFILE)/summary.json

bench: $(STAMP)
	$(BIN)/python benchmarks/simulate_bench.py --quick
	$(BIN)/python benchmarks/fit_bench.py --quick

## ledger: the accuracy ledger (benchmarks/ledger.py, <= 15 min on 2 cores) compared with the
## committed baseline; ledger-check: its quick subset (<= 4 min), before a change to learn/,
## identify/ or sim/ lands.
ledger: $(STAMP)
	$(BIN)/python benchmarks/ledger.py
	$(BIN)/python benchmarks/ledger_check.py --run benchmarks/ledger.json

ledger-check: $(STAMP)
	$(BIN)/python benchmarks/ledger_check.py --quick

lint: $(STAMP)
	$(BIN)/ruff check cablecal tests benchmarks
	$(BIN)/ruff format --check cablecal tests benchmarks

clean:
	rm -rf out .pytest_cache .ruff_cache
