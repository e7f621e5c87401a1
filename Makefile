# The two README commands: `make demo` (the main job) and `make test` (the whole suite).
# Both create the virtual environment and install the package on a fresh machine.
# `make check` (lint, format check, types, fast tests) and `make test-fast` are for developers
# and CI; CONTRIBUTING.md says what each runs.
PYTHON ?= python3
VENV   ?= .venv
# pytest-xdist workers for the suites: one per core (`make test JOBS=1` runs them in one process);
# --dist loadfile keeps each test file, and its module fixtures, in one worker.
JOBS   ?= auto
BIN     = $(VENV)/bin

.PHONY: demo test test-fast check lint typecheck format bench clean

$(BIN)/.installed: pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[test,dev]'
	touch $@

demo: $(BIN)/.installed
	$(BIN)/bayes-proprio demo

test: $(BIN)/.installed
	$(BIN)/python -m pytest -q -n $(JOBS) --dist loadfile

test-fast: $(BIN)/.installed
	$(BIN)/python -m pytest -q -n $(JOBS) --dist loadfile -m "not slow"

lint: $(BIN)/.installed
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

typecheck: $(BIN)/.installed
	$(BIN)/mypy

check: lint typecheck test-fast

format: $(BIN)/.installed
	$(BIN)/ruff check --fix .
	$(BIN)/ruff format .

bench: $(BIN)/.installed
	$(BIN)/bayes-proprio bench mechanics

clean:
	rm -rf $(VENV) out
