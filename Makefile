# Quick start: `make serve` (set up + serve the bundled default model), `make test` (set up + run the tests).
PY ?= python3
VENV ?= .venv
BIN := $(VENV)/bin

.PHONY: serve test setup setup-dev lint

$(BIN)/python:
	$(PY) -m venv $(VENV)
	$(BIN)/pip install --upgrade pip

setup: $(BIN)/python
	$(BIN)/pip install -e . -e ./client

setup-dev: $(BIN)/python
	$(BIN)/pip install -e '.[train,dev,ray]' -e ./client

serve: setup
	$(BIN)/diffnav serve

test: setup-dev
	$(BIN)/ruff check .
	$(BIN)/pytest -q

lint: setup-dev
	$(BIN)/ruff check .
