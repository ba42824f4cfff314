# Two commands for a fresh clone: `make reproduce` and `make test`.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
QUICK_OUT ?= runs/quick
# Real MJCF models for the tests (their heavy dependencies are never installed or imported).
MJCF_TEST_DATA := gymnasium dm_control robosuite

.PHONY: setup test lint reproduce bench clean

setup: $(STAMP)

$(STAMP): pyproject.toml requirements.lock
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -c requirements.lock -e '.[dev]'
	$(BIN)/python -m pip install --quiet --no-deps -c requirements.lock $(MJCF_TEST_DATA)
	@# The viewer's browser test drives Debian's Chromium (Playwright downloads no browser);
	@# without root or apt-get the test is skipped with its reason.
	@command -v chromium >/dev/null || { [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null && \
		apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq chromium \
		>/dev/null; } || echo "chromium not installed: the viewer's browser test will be skipped"
	touch $(STAMP)

lint: setup
	$(BIN)/ruff check src tests benchmarks scripts
	$(BIN)/ruff format --check src tests benchmarks scripts

test: lint
	$(BIN)/pytest -q

# The paper's pipeline at the quick scale: data, runs, figures, report.{md,html,json}.
reproduce: setup
	$(BIN)/robot-embed reproduce --preset quick --out $(QUICK_OUT)

# Slower measurements, not part of `make test`: first every benchmark at its smallest sizes.
bench: setup
	$(BIN)/pytest -q -m benchmark
	$(BIN)/python benchmarks/bench_generate.py --robots 50 --targets-per-robot 2000
	$(BIN)/python benchmarks/bench_train.py --data $(QUICK_OUT)/data

clean:
	rm -rf $(VENV) runs
