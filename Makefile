# wrench — make help lists the targets. Everything runs inside .venv, created on first use with python3.11.
PYTHON ?= python3.11
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed-$(shell cat pyproject.toml | sha256sum | cut -c1-12)

.DEFAULT_GOAL := help
.PHONY: help run test lint typecheck bench image clean loadgen

help:  ## list the targets
	@grep -E '^[a-zA-Z_-]+:.*?## ' $(MAKEFILE_LIST) | awk 'BEGIN {FS = ":.*?## "}; {printf "  %-14s %s\n", $$1, $$2}'

$(PY):
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip

$(STAMP): pyproject.toml | $(PY)
	$(PY) -m pip install --quiet -e '.[serve,train,dev]'
	rm -f $(VENV)/.installed-* && touch $@

run: $(STAMP)  ## install and serve the shipped bundles (models/) on 127.0.0.1:8000
	$(VENV)/bin/wrench serve --host 127.0.0.1 --port 8000

test: $(STAMP)  ## install, then ruff and pytest (slow benchmarks excluded)
	$(VENV)/bin/ruff check .
	$(PY) -m pytest -q

typecheck: $(STAMP)  ## mypy over service/ and clients/
	$(VENV)/bin/mypy service clients

bench: $(STAMP)  ## run the quick benchmarks and write benchmarks/RESULTS.md sections
	$(PY) benchmarks/bench_physics.py
	$(PY) benchmarks/bench_sim.py
	$(PY) benchmarks/bench_service.py
	$(PY) benchmarks/bench_restart.py
	$(PY) benchmarks/bench_loadtest.py

loadgen: clients/loadgen/wsload  ## build the C WebSocket load generator (Debian's gcc, no library)

clients/loadgen/wsload: clients/loadgen/wsload.c
	$(CC) -O2 -Wall -Wextra -o $@ $<

image:  ## build the container with podman and start it once (root, a few minutes; not part of make test)
	bash scripts/container_smoke.sh

clean:  ## remove the virtual environment and caches
	rm -rf $(VENV) .pytest_cache .ruff_cache .mypy_cache
