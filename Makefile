# otm — run `make help` for the targets.
PYTHON ?= python3
VENV   ?= .venv
TORCH  ?= torch==2.13.0
TEST_JOBS ?= 2
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.DEFAULT_GOAL := help
.PHONY: help install train filter test test-fast bench accuracy map-benchmark filter-accuracy filter-seeds scaling-filter localization likelihood-free tuning filter-budget update-cost reproduce reproduce-quick config-reference clean

help:  ## list the targets
	@grep -E '^[a-zA-Z_-]+:.*## ' $(MAKEFILE_LIST) | awk 'BEGIN {FS = ":.*## "}; {printf "  make %-16s %s\n", $$1, $$2}'

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q "$(TORCH)"
	$(BIN)/python -m pip install -q -e ".[dev,sweep]"
	touch $(STAMP)

install: $(STAMP)  ## create .venv and install otm (CPU torch pinned; override: make install TORCH=torch)

train: $(STAMP)  ## the default run: OT on the circle, paper case (1), ~2 min on 2 cores
	$(BIN)/otm train $(ARGS)

filter: $(STAMP)  ## the default filter: heading on the circle from one range reading (ARGS="model=s1_dynamic")
	$(BIN)/otm filter $(ARGS)

test: $(STAMP)  ## the whole test suite (what CI runs), on TEST_JOBS workers (default 2)
	$(BIN)/python -m pytest -n $(TEST_JOBS) --dist worksteal

test-fast: $(STAMP)  ## the edit loop: the suite without the tests marked slow
	$(BIN)/python -m pytest -n $(TEST_JOBS) --dist worksteal -m "not slow"

bench: $(STAMP)  ## training-loop speed against a plain eager loop, end-to-end times, scaling (~9 min, compiles included)
	$(BIN)/python benchmarks/bench.py $(ARGS)

accuracy: $(STAMP)  ## docs/accuracy.md: 4 paper transport cases x 3 seeds (~10 min)
	$(BIN)/python scripts/accuracy.py --docs docs/accuracy.md $(ARGS)

map-benchmark: $(STAMP)  ## docs/map-benchmark.md: L2-UVP of every map against known optimal maps, 18 cases x 2 seeds (~1 h; reruns reuse outputs/map-benchmark/)
	$(BIN)/python scripts/map_benchmark.py --seeds 0 1 --docs docs/map-benchmark.md $(ARGS)

filter-accuracy: $(STAMP)  ## docs/filter-accuracy.md: static filters, evaluation seeds, SIR at equal compute
	$(BIN)/python scripts/filter_accuracy.py --docs docs/filter-accuracy.md $(ARGS)

filter-seeds: $(STAMP)  ## docs/filter-seeds.md: the S1 dynamic filter under the evaluation protocol (seeds 1000-1009)
	$(BIN)/python scripts/filter_benchmark.py s1 --docs docs/filter-seeds.md $(ARGS)

scaling-filter: $(STAMP)  ## docs/scaling-filter.md: T^d, d = 1..16 and a coupled d = 8, under the evaluation protocol
	$(BIN)/python scripts/filter_benchmark.py torus --docs docs/scaling-filter.md $(ARGS)

localization: $(STAMP)  ## docs/localization.md: SE(2) localization, N = 100 and 1000, under the evaluation protocol
	$(BIN)/python scripts/filter_benchmark.py localization --docs docs/localization.md $(ARGS)

tuning: $(STAMP)  ## docs/tuning-*.md: settings picked or checked on the tuning seeds (filter.gate, check_calibration, check_margin)
	$(BIN)/python scripts/tune_filter.py --key filter.gate --values 0 1 1.5 2 3 --rank position \
		--docs docs/tuning-se2-landmarks.md $(ARGS) -- model=se2_landmarks 'filter.filters=[gaussian]' \
		filter.simulations=20
	$(BIN)/python scripts/tune_filter.py --key filter.check_calibration --values false true --rank position \
		--docs docs/tuning-check-calibration.md $(ARGS) -- model=se2_landmarks 'filter.filters=[ot]' \
		filter.simulations=4
	$(BIN)/python scripts/tune_filter.py --key filter.check_margin --values 0 1 --rank position \
		--docs docs/tuning-check-margin.md $(ARGS) -- model=se2_landmarks filter.particles=250 \
		'filter.filters=[ot]' filter.simulations=4

likelihood-free: $(STAMP)  ## docs/likelihood-free*.md: SE(2) landmarks, the coupled T^8 and SO(3) with a symmetric marker, from a reading simulator alone
	$(BIN)/python scripts/filter_benchmark.py landmarks --docs docs/likelihood-free.md $(ARGS)
	$(BIN)/python scripts/filter_benchmark.py torus_lf --docs docs/likelihood-free-torus.md $(ARGS)
	$(BIN)/python scripts/filter_benchmark.py marker --docs docs/likelihood-free-so3.md $(ARGS)

filter-budget: $(STAMP)  ## docs/filter-budget.md: accuracy per second, every filter at several budgets (S1; the coupled T^4, T^8, T^16 and T^32 at two couplings, T^16 on three seeds; ~4 h)
	$(BIN)/python scripts/filter_budget.py --docs docs/filter-budget.md $(ARGS)

update-cost: $(STAMP)  ## docs/update-cost.md: the OT filter's cost per update (S1 dynamic, SE(2) localization), before and after the amortised recipes (~8 min)
	$(BIN)/python scripts/update_cost.py --docs docs/update-cost.md $(ARGS)

reproduce: $(STAMP)  ## every figure of the paper's Sec. IV + RESULTS.md (outputs/reproduce/, docs/results.md)
	$(BIN)/python scripts/reproduce.py --docs docs $(ARGS)

reproduce-quick: $(STAMP)  ## the same pipeline at tiny sizes (seconds; checks the wiring)
	$(BIN)/python scripts/reproduce.py --quick $(ARGS)

config-reference: $(STAMP)  ## docs/configuration.md: every key with its default and meaning, from otm/settings.py
	$(BIN)/python scripts/config_reference.py docs/configuration.md

clean:  ## remove caches (keeps .venv and outputs/)
	rm -rf .pytest_cache .hypothesis
	find . -name __pycache__ -not -path './$(VENV)/*' -exec rm -rf {} +
