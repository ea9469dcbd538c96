# Two commands for a fresh machine: `make demo` and `make test`.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
DEV_STAMP := $(VENV)/.installed-dev

.PHONY: demo test lint bench reproduce system-deps clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip

$(STAMP): pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install -q -e .
	touch $@

$(DEV_STAMP): pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install -q -e '.[dev]'
	touch $@ $(STAMP)

# Debian packages the tests need (Xvfb, Mesa's software Vulkan for the Rerun viewer screenshot).
system-deps:
	@bash scripts/install_system_deps.sh

demo: $(STAMP)
	$(BIN)/ftsmc run swingup --out runs/demo --no-progress

test: $(DEV_STAMP) system-deps
	$(BIN)/ruff check .
	$(BIN)/python -m pytest -q

lint: $(DEV_STAMP)
	$(BIN)/ruff check .

bench: $(STAMP)
	$(BIN)/ftsmc bench

reproduce: $(STAMP)
	$(BIN)/ftsmc reproduce --out runs/reproduce

clean:
	rm -rf $(VENV) build dist *.egg-info runs
