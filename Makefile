# svo-infer: `make demo` runs the main job on bundled sample data; `make test` runs the tests.
# Every target creates .venv and installs into it when missing.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
export PYTHONHASHSEED := 0
export OMP_NUM_THREADS ?= 2
export MPLBACKEND := Agg

.PHONY: venv demo test test-fast test-statistical test-full bench lint format sample clean

venv: $(STAMP)

$(STAMP): pyproject.toml constraints.txt
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -c constraints.txt -e ".[dev]"
	$(BIN)/python -m ipykernel install --sys-prefix --name python3 >/dev/null
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/svo-infer data inspect svo_infer/sample_data/merge/ngsim_merge.txt
	$(BIN)/svo-infer data inspect svo_infer/sample_data/highd/01_tracks.csv
	$(BIN)/svo-infer track svo_infer/sample_data/merge/ngsim_merge.txt --vehicles 2,1 --sampler grid \
		--actions longitudinal --reward svo_infer/sample_data/merge/reward.json --out demo_out/merge
	@echo "demo: the merge case-study figure is demo_out/merge/svo_track.png, the (time, α) heat map demo_out/merge/svo_heatmap.png"

# the tests run on JOBS worker processes (pytest-xdist), one thread each
JOBS ?= 2
PYTEST := OMP_NUM_THREADS=1 $(BIN)/python -m pytest -q -n $(JOBS)

test: $(STAMP)
	$(PYTEST) tests

# the developer's inner loop: every unit, no statistical check, no end-to-end run
test-fast: $(STAMP)
	$(PYTEST) -m "not statistical and not integration" tests

# SBC, recovery, calibration (tests/statistical/ and the tests marked slow), reduced sizes
test-statistical: $(STAMP)
	$(PYTEST) -m statistical tests

test-full: $(STAMP)
	$(PYTEST) --runslow tests

bench: $(STAMP)
	$(BIN)/python benchmarks/run_all.py --out benchmarks/results.md

sample: $(STAMP)
	$(BIN)/python scripts/make_sample_data.py

# the import contracts (.importlinter: layers, svo_infer never imports diffusion) and ruff's rules
lint: $(STAMP)
	$(BIN)/lint-imports
	$(BIN)/ruff check svo_infer diffusion tests examples benchmarks scripts experiments

format: $(STAMP)
	$(BIN)/ruff format svo_infer diffusion tests examples benchmarks scripts
	$(BIN)/ruff check --fix svo_infer diffusion tests examples benchmarks scripts

clean:
	rm -rf $(VENV) demo_out .pytest_cache
