# The two commands of the README: `make run` (main job) and `make test` (whole test suite).
# Both create or refresh the virtual environment in .venv first.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: run test lint bench clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e ".[dev]" --config-settings editable_mode=compat
	touch $(STAMP)

# The main job: design a foraging controller from scratch (no --initial: a race of random designs, then the local
# search with D_WIS ranking each neighbourhood), score it on 30 fresh seeds beside two AutoMoDe-Chocolate elites
# (947, and 1225, the best in ARGoS), and write runs/demo/search.rrd. It takes about 5 minutes on 2 cores
# (measured: 5:09 wall, recording included); benchmarks/demo_settings.py measures these settings over 10 seeds.
DEMO_BUDGET := 1000
ELITE = "$$(grep '^--fsm-config $(1) ' tests/data/chocolate_foraging_elites.txt)"

run: $(STAMP)
	rm -rf runs/demo
	$(BIN)/pfsm search --mission foraging --budget $(DEMO_BUDGET) --seed 1 --out runs/demo --rrd runs/demo/search.rrd \
		--compare $(call ELITE,947) --compare $(call ELITE,1225)

test: $(STAMP)
	$(BIN)/python -m pytest

lint: $(STAMP)
	$(BIN)/ruff check .

clean:
	rm -rf $(VENV) build *.egg-info
