# ltv-mpc: every target creates and uses .venv idempotently.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
export MPLBACKEND := Agg

.PHONY: demo test bench lint typecheck layers docs notebooks docs-figures docs-results bench-record envelope-data docs-envelope docs-scale fleet-scaling fleet-scaling-doc far-starts far-starts-doc tail-record tail-doc campaign-tail-record campaign-tail-doc clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

$(STAMP): pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet -e ".[dev,solvers,baseline]"
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/ltv-mpc simulate nominal --out runs/demo --force

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/mypy
	$(BIN)/lint-imports

layers: $(STAMP)
	$(BIN)/lint-imports

# API reference from the numpydoc docstrings; any pdoc warning is an error. Matplotlib's font
# cache is built first: on a fresh machine it runs fc-list, which pdoc refuses during import.
docs: $(STAMP)
	$(BIN)/python -c "import matplotlib.font_manager"
	$(BIN)/python -W error -m pdoc -d numpy -o build/api ltv_mpc terminal_sets sim

typecheck: lint

test: $(STAMP)
	$(BIN)/python tools/check_notebooks.py notebooks
	$(BIN)/ruff check .
	$(BIN)/mypy
	$(BIN)/lint-imports
	$(MAKE) --no-print-directory docs
	LTV_MPC_FAST=1 $(BIN)/python -m pytest -q

bench: $(STAMP)
	$(BIN)/ltv-mpc bench --json runs/bench/bench.json --out runs/bench

notebooks: $(STAMP)
	$(BIN)/python -m pip install --quiet -e ".[notebooks]"
	$(BIN)/jupyter lab notebooks

# Runs the paper's scenarios, saves their summaries in docs/results/, renders README + docs;
# renders docs/benchmark.md from the saved benchmark JSON (`make bench-record` refreshes it).
docs-results: $(STAMP)
	$(BIN)/python tools/docs_results.py run
	$(BIN)/python -m sim.bench.report docs/results/bench.json docs/benchmark.md

# The record carries the TinyMPC anchor: tinympc goes in without its dependencies (pyproject.toml).
bench-record: $(STAMP)
	$(BIN)/python -m pip install --quiet --no-deps tinympc
	$(BIN)/ltv-mpc bench --json docs/results/bench.json --out runs/bench
	$(BIN)/python -m sim.bench.report docs/results/bench.json docs/benchmark.md

# Fleet scaling (2, 4, 8, 16 agents): measured into docs/results/fleet-scaling.json, rendered
# into docs/fleets.md (fleet-scaling-doc renders only, from the saved JSON).
fleet-scaling: $(STAMP)
	$(BIN)/python -m sim.bench.fleet --pairs 1 2 4 8 --repeats 5 --duration 4 \
		--evict-mb 2 8 32 --json docs/results/fleet-scaling.json
	$(BIN)/python -m sim.bench.fleet --render docs/results/fleet-scaling.json docs/fleets.md

fleet-scaling-doc: $(STAMP)
	$(BIN)/python -m sim.bench.fleet --render docs/results/fleet-scaling.json docs/fleets.md

# Bounds in the QP's plans far from the origin, absolute coordinates against deviations:
# measured into docs/results/far-starts.json, rendered into docs/tuning.md (-doc: render only).
far-starts: $(STAMP)
	$(BIN)/python -m benchmarks.far_starts --json docs/results/far-starts.json
	$(BIN)/python -m benchmarks.far_starts --render docs/results/far-starts.json docs/tuning.md

# The hybrid's previous start: its first hold after two handovers, as every later one.
FIRST_HOLD_AFTER_2 = '{"name":"osqp_ipm, first hold after 2 handovers","solver":"osqp_ipm","settings":{"ipm_hold_after_setup":2}}'
# Issue 16's tail: the quadcopter's steps in `wind` under the candidates, side by side, into
# docs/results/tail.json, rendered into docs/tuning.md ("Cutting the tail"; -doc: render only).
TAIL_CANDIDATES = '{"name":"osqp (the previous default)","solver":"osqp"}' \
	'{"name":"osqp_ipm (default)","solver":"osqp_ipm"}' '{"name":"ipm","solver":"ipm"}' \
	$(FIRST_HOLD_AFTER_2) \
	'{"name":"ipm, cold start","solver":"ipm","settings":{"warm_start":false}}' \
	'{"name":"osqp_ipm, no hold","solver":"osqp_ipm","settings":{"ipm_hold":0}}' \
	'{"name":"osqp_ipm, hold 2 doubling to 32","solver":"osqp_ipm","settings":{"ipm_hold":2,"ipm_hold_max":32}}' \
	'{"name":"osqp_ipm, hold 4 without doubling","solver":"osqp_ipm","settings":{"ipm_hold":4,"ipm_hold_max":4}}' \
	'{"name":"osqp_ipm, no hold, cold interior point","solver":"osqp_ipm","settings":{"ipm_hold":0,"ipm":{"warm_start":false}}}' \
	'{"name":"osqp_ipm, inner polytope","solver":"osqp_ipm","terminal":"polytope"}' \
	'{"name":"osqp, eps_rel=1e-2","solver":"osqp","settings":{"eps_rel":1e-2}}'
TAIL_BOAT_CANDIDATES = '{"name":"osqp (the previous default)","solver":"osqp"}' \
	'{"name":"osqp_ipm (default)","solver":"osqp_ipm"}' '{"name":"ipm","solver":"ipm"}' \
	$(FIRST_HOLD_AFTER_2) \
	'{"name":"osqp_ipm, hold 2 doubling to 32","solver":"osqp_ipm","settings":{"ipm_hold":2,"ipm_hold_max":32}}' \
	'{"name":"osqp_ipm, hold 4 without doubling","solver":"osqp_ipm","settings":{"ipm_hold":4,"ipm_hold_max":4}}'
tail-record: $(STAMP)
	OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 $(BIN)/python -m sim.bench.tail --rounds 5 --json docs/results/tail.json $(TAIL_CANDIDATES)
	OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 $(BIN)/python -m sim.bench.tail --agent boat --rounds 5 --json docs/results/tail-boat.json $(TAIL_BOAT_CANDIDATES)
	$(MAKE) --no-print-directory tail-doc

tail-doc: $(STAMP)
	$(BIN)/python -m sim.bench.tail --render docs/results/tail.json docs/tuning.md
	$(BIN)/python -m sim.bench.tail --render docs/results/tail-boat.json docs/tuning.md --block tail-boat

# The landers' step times over the campaign's gusts, backend against backend (long: 94 runs x 3).
campaign-tail-record: $(STAMP)
	OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 $(BIN)/python -m benchmarks.campaign_tail --runs 200 --candidate $(FIRST_HOLD_AFTER_2) --json docs/results/campaign-tail.json
	$(BIN)/python -m benchmarks.campaign_tail --render docs/results/campaign-tail.json docs/tuning.md

campaign-tail-doc: $(STAMP)
	$(BIN)/python -m benchmarks.campaign_tail --render docs/results/campaign-tail.json docs/tuning.md

far-starts-doc: $(STAMP)
	$(BIN)/python -m benchmarks.far_starts --render docs/results/far-starts.json docs/tuning.md

# The disturbance envelope of the paper's wind setup: some 400 runs (long), saved as JSON.
envelope-data: $(STAMP)
	$(BIN)/ltv-mpc envelope wind --directions 8 --seeds 2 --tolerance 1 --duration 15 \
		--out runs/envelope --json docs/envelope/envelope.json

# docs/envelope.md and its polar plot from the saved JSON (seconds).
docs-envelope: $(STAMP)
	$(BIN)/python tools/docs_envelope.py docs

# The measured blocks of docs/scale.md from docs/scale-throughput.json (benchmarks.campaign_throughput).
docs-scale: $(STAMP)
	$(BIN)/python tools/docs_scale.py docs

docs-figures: $(STAMP)
	$(BIN)/python tools/docs_figures.py docs

# docs/benchmark.md from the saved benchmark JSON (copy a run's --json output there first)
clean:
	rm -rf $(VENV) runs build .pytest_cache .mypy_cache .ruff_cache
