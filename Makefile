# Two commands for a fresh clone: `make reproduce` and `make test`.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
QUICK_OUT ?= runs/quick

.PHONY: setup test lint reproduce bench clean

setup: $(STAMP)

$(STAMP): pyproject.toml requirements.lock
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -c requirements.lock -e '.[dev]'
	touch $(STAMP)

lint: setup
	$(BIN)/ruff check src tests benchmarks
	$(BIN)/ruff format --check src tests benchmarks

test: lint
	$(BIN)/pytest -q

# Until `robot-embed reproduce` lands (issue 4), the stages that exist: data and its figure.
reproduce: setup
	$(BIN)/robot-embed generate --preset quick --out $(QUICK_OUT)/data
	$(BIN)/robot-embed visualize data --data $(QUICK_OUT)/data --out $(QUICK_OUT)/data_distribution.png

bench: setup
	$(BIN)/python benchmarks/bench_generate.py

clean:
	rm -rf $(VENV) runs
