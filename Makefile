# The few verbs that the README, CI and people use unchanged.
SHELL := /bin/bash
VENV ?= .venv
PY := $(VENV)/bin/python
PIP := $(PY) -m pip
STAMP := $(VENV)/.installed
PORT ?= 8000
WORKERS ?= 1
TEST_WORKERS ?= 2
DATA ?= ./canary-data

.PHONY: run test test-slow lint bench install system-deps clean

# One pip command installs the pinned set (torch==2.13.0 among it, so nothing pulls a CUDA build) and Canary.
$(STAMP): requirements.txt pyproject.toml
	@test -x $(PY) || python3 -m venv $(VENV)
	$(PIP) install --quiet --upgrade pip
	$(PIP) install --quiet -r requirements.txt -e .
	@touch $(STAMP)

install: $(STAMP) system-deps

# Debian packages: a Vulkan device for ManiSkill (Mesa lavapipe >= 24.3), Chromium for the browser tests,
# PostgreSQL and docker-compose for the PostgreSQL tests and the compose-file check.
system-deps:
	@bash scripts/system-deps.sh

run: install
	$(VENV)/bin/canary up --port $(PORT) --workers $(WORKERS) --data $(DATA)

# The suite runs inside a throwaway PostgreSQL cluster on loopback (scripts/test-postgres.sh), so the
# database tests run on SQLite and on PostgreSQL; without PostgreSQL the SQLite half runs and the rest skips.
# It runs in TEST_WORKERS test processes (pytest-xdist, default 2), one test file at a time each: most tests
# wait on servers, workers and sockets, so two keep two cores busy, and whole files keep a module's shared
# server in one process. TEST_WORKERS=0 runs it in this one process.
test: install
	bash scripts/test-postgres.sh $(PY) -m pytest -q -n $(TEST_WORKERS) --dist loadfile

test-slow: install
	$(PY) -m pytest -q -m slow

lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	$(VENV)/bin/mypy canary server workers rl

bench: install
	@for b in bench/bench_*.py; do echo "== $$b"; $(PY) $$b || exit 1; done

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache .mypy_cache
