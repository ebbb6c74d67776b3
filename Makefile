# sb3_mapd developer commands. Every target creates the virtual environment on first use.
# `make train` needs only the base install (torch and the package); `make test` / `make lint` install the dev extra,
# which includes JAX and JaxMARL for the SMAX tests (about 1 GB, a few minutes, once).
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
BASE_STAMP := $(VENV)/.installed-base
DEV_STAMP := $(VENV)/.installed-dev

.PHONY: install train test test-all lint format clean

$(BASE_STAMP): setup.cfg pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --upgrade pip
	# The CPU wheel first: a bare torch requirement would pull a multi-GB CUDA build.
	$(BIN)/python -m pip install torch==2.13.0
	$(BIN)/python -m pip install -e .
	touch $(BASE_STAMP)

$(DEV_STAMP): $(BASE_STAMP)
	$(BIN)/python -m pip install -e ".[dev]"
	touch $(DEV_STAMP)

# everything a developer needs: the package, the test and lint tools and every optional dependency
install: $(DEV_STAMP)

train: $(BASE_STAMP)
	$(BIN)/python -m sb3_mapd train

# the unit and integration tests (under 3 minutes on 2 cores); test-all adds the end-to-end tests marked slow
# (notebooks, wheel, Ray, tune, SMAX training). Both run on two processes, each test module on one of them.
PYTEST := $(BIN)/python -m pytest -q -n 2 --dist loadscope

test: $(DEV_STAMP)
	$(PYTEST) -m "not benchmark and not slow"

test-all: $(DEV_STAMP)
	$(PYTEST) -m "not benchmark"

lint: $(DEV_STAMP)
	$(BIN)/ruff check sb3_mapd tests benchmarks
	$(BIN)/ruff format --check sb3_mapd tests benchmarks

format: $(DEV_STAMP)
	$(BIN)/ruff check --fix sb3_mapd tests benchmarks
	$(BIN)/ruff format sb3_mapd tests benchmarks

clean:
	rm -rf $(VENV) build *.egg-info runs
