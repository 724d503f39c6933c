# The two set-up commands of a fresh machine: `make demo` and `make test`.
# Each creates .venv when it is missing and installs torch 2.13.0 first: on this
# machine that is a local CPU wheel, while a bare `torch` pulls GBs of CUDA wheels.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
DEMO_DIR ?= demo-out

.PHONY: setup test test-fast demo lint clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q torch==2.13.0
	$(BIN)/python -m pip install -q -e '.[dev]'
	touch $(STAMP)

setup: $(STAMP)

test: $(STAMP)
	$(BIN)/python -m pytest -q

test-fast: $(STAMP)
	$(BIN)/python -m pytest -q -m 'not slow'

lint: $(STAMP)
	$(BIN)/ruff check src tests benchmarks examples

demo: $(STAMP)
	DEMO_DIR=$(DEMO_DIR) bash examples/demo.sh

clean:
	rm -rf $(DEMO_DIR) .pytest_cache
