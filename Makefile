# SwiftTrack: `make run` (main job on the embedded synthetic dataset), `make test`.
PY ?= python3
VENV ?= .venv
BIN := $(VENV)/bin

.PHONY: install run test test-slow test-all lint clean

$(BIN)/python:
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip

# Installed again only when pyproject.toml changes (the stamp is newer otherwise).
$(VENV)/.installed: pyproject.toml | $(BIN)/python
	# torch is pinned below 2.14 so pip takes the CPU wheel (see README for CUDA builds).
	$(BIN)/pip install -q -e ".[dev,cluster]"
	touch $@

install: $(VENV)/.installed

run: install
	$(BIN)/python src/reproduce.py

# The suite without the tests marked slow (minutes); CI (.ci/run) runs both halves.
test: install
	$(BIN)/python -m pytest -q -m "not slow"

test-slow: install
	$(BIN)/python -m pytest -q -m slow

test-all: install
	$(BIN)/python -m pytest -q

lint: install
	$(BIN)/ruff check src tests benchmarks reports hydra_plugins
	$(BIN)/ruff format --check src tests benchmarks reports hydra_plugins

clean:
	rm -rf outputs multirun .pytest_cache
