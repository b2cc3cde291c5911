PY ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
CONFIG ?= configs/demo.yaml

.PHONY: venv install demo test rebuild-check wheel-check fuzz bench clean

$(BIN)/python:
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip

$(STAMP): $(BIN)/python pyproject.toml constraints.txt
	$(BIN)/pip install -q -c constraints.txt torch==2.13.0
	$(BIN)/pip install -q -c constraints.txt -e ".[test,distributed]"
	touch $(STAMP)

venv: $(BIN)/python
install: $(STAMP)

demo: $(STAMP)
	$(BIN)/gnss-outliers run $(CONFIG)

test: $(STAMP)
	$(BIN)/python -m pytest -q -n $${TEST_WORKERS:-auto} --dist loadfile

rebuild-check: $(STAMP)
	$(BIN)/python -m pytest -q -m rebuild

wheel-check: $(STAMP)
	PY=$(BIN)/python .ci/wheel-check

fuzz: $(STAMP)
	$(BIN)/python -m pytest -q tests/fuzz --fuzz-cases=$${FUZZ_CASES:-10000}

bench: $(STAMP)
	@test -n "$$GNSS_OUTLIERS_DATA" || { echo "set GNSS_OUTLIERS_DATA to the real data directory"; exit 2; }
	$(BIN)/python benchmarks/bench_ingest.py
	$(BIN)/python benchmarks/bench_readers.py
	$(BIN)/python benchmarks/bench_features_all.py
	$(BIN)/python benchmarks/bench_synthetic.py
	$(BIN)/python benchmarks/bench_reference.py
	$(BIN)/python benchmarks/bench_localizer.py
	$(BIN)/python benchmarks/bench_window.py
	$(BIN)/python benchmarks/bench_window.py --sweep
	$(BIN)/python benchmarks/bench_noise_models.py --part isolation
	$(BIN)/python benchmarks/bench_online_flat.py --duration 3600
	$(BIN)/python benchmarks/bench_closed_loop.py
	$(BIN)/python benchmarks/bench_features_scale.py --multiples 1,4,16
	$(BIN)/python benchmarks/bench_models.py --epochs-per-seq 3600
	$(BIN)/python benchmarks/bench_crosseval.py
	$(BIN)/python benchmarks/bench_parallel.py

clean:
	rm -rf $(VENV) artifacts/*/ mlruns
