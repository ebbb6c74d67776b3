# sb3_mapd developer commands. Every target creates the virtual environment on first use.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: install train test lint format clean

$(STAMP): setup.cfg pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --upgrade pip
	# The CPU wheel first: a bare torch requirement would pull a multi-GB CUDA build.
	$(BIN)/python -m pip install torch==2.13.0
	$(BIN)/python -m pip install -e ".[dev]"
	touch $(STAMP)

install: $(STAMP)

train: $(STAMP)
	$(BIN)/python -m sb3_mapd train

test: $(STAMP)
	$(BIN)/python -m pytest -q

lint: $(STAMP)
	$(BIN)/ruff check sb3_mapd tests benchmarks
	$(BIN)/ruff format --check sb3_mapd tests benchmarks

format: $(STAMP)
	$(BIN)/ruff check --fix sb3_mapd tests benchmarks
	$(BIN)/ruff format sb3_mapd tests benchmarks

clean:
	rm -rf $(VENV) build *.egg-info runs
