# Two commands on a fresh machine: `make demo` (the main job on the embedded synthetic default)
# and `make test`. Both create .venv themselves, installing through requirements.lock so that a
# machine without a GPU gets the CPU build of torch and never a multi-GB CUDA one.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed-stamp

.PHONY: setup demo test lint format bench clean

$(STAMP): pyproject.toml requirements.lock
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -c requirements.lock -e '.[dev,foundation]'
	touch $(STAMP)

setup: $(STAMP)

demo: setup
	$(BIN)/cops-sweep demo

lint: setup
	$(BIN)/ruff check cops tests benchmarks
	$(BIN)/ruff format --check cops tests benchmarks
	$(BIN)/mypy

format: setup
	$(BIN)/ruff format cops tests benchmarks
	$(BIN)/ruff check --fix cops tests benchmarks

test: lint
	$(BIN)/python -m pytest

bench: setup
	$(BIN)/python -m benchmarks

clean:
	rm -rf $(VENV) cops-runs .pytest_cache .mypy_cache .ruff_cache
