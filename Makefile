# `make test` is the one command CI and developers run: it creates .venv if needed,
# installs the project with its dev extra, lints and runs the tests.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: test lint demo bench clean

$(BIN)/python:
	$(PY) -m venv $(VENV)

$(STAMP): $(BIN)/python pyproject.toml setup.py mavhealth/filters/_core.c
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[dev]'
	touch $(STAMP)

lint: $(STAMP)
	$(BIN)/ruff check .

test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/python -m pytest -q

demo: $(STAMP)
	$(BIN)/mavhealth demo

bench: $(STAMP)
	$(BIN)/python -m bench.paper_scenarios
	$(BIN)/python -m bench.speed

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache
