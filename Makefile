# Two commands for a fresh machine: `make demo` and `make test`. Two installs in one venv: `make
# demo` needs the runtime and the simulator's extras only (`.[sim]`: no torch, as in the docker
# image); `make test` adds training, the secure mode's PKI and the test tools (`.[dev]`).
PY ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
DEMO_STAMP := $(VENV)/.installed-demo
# the shipped model when there is one, else the strongest baseline
DEMO_POLICY ?= $(if $(wildcard models/ddqn.onnx),ddqn,lawnmower)

# the ground station's browser test needs a chromium: Debian's, installed here when we may (root);
# without it that test skips and says why
CHROMIUM := $(firstword $(shell command -v chromium chromium-browser 2>/dev/null))
STATION ?= 127.0.0.1:8080

.PHONY: demo test test-kernels lint format bench clean compose-test chromium

$(BIN)/pip:
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip

$(DEMO_STAMP): pyproject.toml | $(BIN)/pip
	$(BIN)/pip install -q -e '.[sim]'
	touch $(DEMO_STAMP)

$(STAMP): pyproject.toml | $(BIN)/pip
	$(BIN)/pip install -q -e '.[dev]'
	touch $(STAMP) $(DEMO_STAMP)

# the live view at http://$(STATION)/ while the swarm searches (0.15 s a step: a pace to watch), and
# 30 s after the end
demo: $(DEMO_STAMP)
	$(BIN)/usv-swarm swarm --vehicles 5 --scenario paper-c2 --policy $(DEMO_POLICY) --out out/demo \
	  --step-period 0.15 --station $(STATION) --linger 30

chromium:
ifeq ($(CHROMIUM),)
	@if [ "$$(id -u)" = 0 ]; then \
	  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium >/dev/null \
	    || echo "chromium could not be installed: the station's browser test will skip"; \
	else echo "no chromium and not root: the station's browser test will skip (apt-get install chromium)"; fi
endif

test: $(STAMP) chromium
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .
	$(BIN)/python -m pytest

# the ONNX and trainer tests once more under a second CPU kernel set: torch's portable kernels
# and onnxruntime's default thread pool (rounding differs from the vectorised kernels)
test-kernels: $(STAMP)
	ATEN_CPU_CAPABILITY=default USV_SWARM_ORT_THREADS=0 $(BIN)/python -m pytest tests/trainer tests/test_cli.py tests/test_install.py

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

format: $(STAMP)
	$(BIN)/ruff format .
	$(BIN)/ruff check --fix .

bench: $(STAMP)
	$(BIN)/python bench/env_throughput.py
	$(BIN)/python bench/runtime_bench.py
	$(BIN)/python bench/station_bench.py

clean:
	rm -rf $(VENV) out .pytest_cache

compose-test: $(STAMP)
	PY=$(BIN)/python bash scripts/compose_test.sh
