# Two commands for a fresh machine: `make demo` and `make test`.
PY ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
# the shipped model when there is one, else the strongest baseline
DEMO_POLICY ?= $(if $(wildcard models/ddqn.onnx),ddqn,lawnmower)

.PHONY: demo test lint format bench clean compose-test

$(STAMP): pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/pip install -q -e '.[dev]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/usv-swarm swarm --vehicles 5 --scenario paper-c2 --policy $(DEMO_POLICY) --out out/demo

test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/python -m pytest

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

format: $(STAMP)
	$(BIN)/ruff format .
	$(BIN)/ruff check --fix .

bench: $(STAMP)
	$(BIN)/python bench/env_throughput.py
	$(BIN)/python bench/runtime_bench.py

clean:
	rm -rf $(VENV) out .pytest_cache

compose-test: $(STAMP)
	PY=$(BIN)/python bash scripts/compose_test.sh
