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

# The main job: a short local search in the foraging mission, from FSM 947 (an AutoMoDe-Chocolate
# elite), ranking each neighbourhood with D_WIS; writes runs/demo/search.rrd (open: rerun runs/demo/search.rrd).
DEMO_FSM := --nstates 3 --s0 0 --rwm0 15 --n0 4 --n0x0 1 --c0x0 4 --p0x0 9 --w0x0 3.03 --n0x1 1 --c0x1 3 --p0x1 1 \
	--w0x1 3.88 --n0x2 1 --c0x2 5 --p0x2 0.65 --n0x3 1 --c0x3 2 --p0x3 0.13 --s1 1 --n1 1 --n1x0 1 --c1x0 4 --p1x0 6 \
	--w1x0 2.09 --s2 0 --rwm2 53 --n2 4 --n2x0 0 --c2x0 0 --p2x0 0.35 --n2x1 0 --c2x1 1 --p2x1 0.82 --n2x2 1 --c2x2 3 \
	--p2x2 6 --w2x2 5.73 --n2x3 0 --c2x3 2 --p2x3 0.42
DEMO_ARGS := --mission foraging --budget 120 --runs 10 --top-k 3 --invisible-slots 1 --neighbours 20 --test-runs 10 --workers 2 --seed 1

run: $(STAMP)
	rm -rf runs/demo
	$(BIN)/pfsm search $(DEMO_ARGS) --initial "$(DEMO_FSM)" --out runs/demo --rrd runs/demo/search.rrd

test: $(STAMP)
	$(BIN)/python -m pytest

lint: $(STAMP)
	$(BIN)/ruff check .

clean:
	rm -rf $(VENV) build *.egg-info
