# ltv-mpc: every target creates and uses .venv idempotently.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
export MPLBACKEND := Agg

.PHONY: demo test bench lint typecheck notebooks docs-figures docs-results clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

$(STAMP): pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet -e ".[dev,solvers,baseline]"
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/ltv-mpc simulate nominal --out runs/demo

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/mypy

typecheck: lint

test: $(STAMP)
	$(BIN)/python tools/check_notebooks.py notebooks
	$(BIN)/ruff check .
	$(BIN)/mypy
	LTV_MPC_FAST=1 $(BIN)/python -m pytest -q

bench: $(STAMP)
	$(BIN)/ltv-mpc bench --json runs/bench/bench.json --out runs/bench

notebooks: $(STAMP)
	$(BIN)/python -m pip install --quiet -e ".[notebooks]"
	$(BIN)/jupyter lab notebooks

docs-figures: $(STAMP)
	$(BIN)/python tools/docs_figures.py docs

# docs/benchmark.md from the saved benchmark JSON (copy a run's --json output there first)
docs-results: $(STAMP)
	$(BIN)/python -m sim.bench.report docs/results/bench.json docs/benchmark.md

clean:
	rm -rf $(VENV) runs .pytest_cache .mypy_cache .ruff_cache
