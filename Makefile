# `make test` is the one command CI and developers run: it creates .venv if needed,
# installs the project with its dev extra, lints and runs the tests.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
# the sources mypyc compiles (MODULES in mavhealth/_native.py): an edit to one rebuilds the install, or the
# package would run its Python source (mavhealth/_native.py says why)
NATIVE_SOURCES := $(shell $(PY) -c "import ast; t = ast.parse(open('mavhealth/_native.py').read()); \
	print(*[m.replace('.', '/') + '.py' for n in t.body if isinstance(n, ast.Assign) \
	and getattr(n.targets[0], 'id', '') == 'MODULES' for m in ast.literal_eval(n.value)])")

.PHONY: test lint typecheck demo bench clean

$(BIN)/python:
	$(PY) -m venv $(VENV)

$(STAMP): $(BIN)/python pyproject.toml setup.py mavhealth/filters/_core.c mavhealth/sinks/mcap/_fixed.c mavhealth/_native.py $(NATIVE_SOURCES)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[dev]'
	touch $(STAMP)

lint: $(STAMP)
	$(BIN)/ruff check .

# what mypyc requires of the modules it compiles (the install runs the same check)
typecheck: $(STAMP)
	$(BIN)/python -m mypy $(NATIVE_SOURCES)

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
