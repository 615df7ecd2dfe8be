# Two commands: `make demo` runs the main job, `make test` runs the tests.
# Both create .venv and install into it first if needed.
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
OUT ?= results/demo
export ROS_AUTOMATIC_DISCOVERY_RANGE ?= LOCALHOST
export MPLBACKEND ?= Agg

.PHONY: demo test test-fast venv bench reproduce clean

venv: $(STAMP)

$(STAMP): requirements.txt setup.py setup.cfg package.xml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -r requirements.txt
	$(BIN)/python -m pip install --quiet --no-deps --no-build-isolation -e .
	touch $(STAMP)

demo: $(STAMP)
	rm -rf $(OUT)
	$(BIN)/delaystab run --params-file config/demo.yaml --out $(OUT)

test: $(STAMP)
	$(BIN)/python -m pytest -q -p no:cacheprovider test

# The math-only tests: no ROS graph, no process, no wall clock, no linter (test/conftest.py
# fails a test here that starts one unmarked).
test-fast: $(STAMP)
	$(BIN)/python -m pytest -q -p no:cacheprovider -m "not graph and not slow and not linter" test

bench: $(STAMP)
	$(BIN)/python benchmarks/bench_speed.py
	$(BIN)/python benchmarks/bench_engine.py
	$(BIN)/python benchmarks/bench_graph.py
	$(BIN)/python benchmarks/bench_wall_load.py

reproduce: $(STAMP)
	$(BIN)/delaystab reproduce --out docs/reproduce

clean:
	rm -rf $(VENV) build install log results
