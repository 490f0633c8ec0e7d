# dpocc: one-command setup, tests, demo. `make help` lists the targets.
SHELL := /bin/bash
.DEFAULT_GOAL := help

PYTHON ?= $(shell command -v python3.11 2>/dev/null || command -v python3 2>/dev/null)
VENV ?= .venv
# Installed before anything that depends on torch: a bare `torch` requirement would pull a
# multi-GB CUDA build. Override for a GPU machine, e.g. TORCH_REQ='torch==2.13.0' with an index.
TORCH_REQ ?= torch==2.13.0
PY := $(VENV)/bin/python
PIP := $(PY) -m pip --disable-pip-version-check
STAMP := $(VENV)/.dpocc-installed
TORCH_REQ_FILE := $(VENV)/.torch-req
PYTEST_ARGS ?=
# make paper DATA=waymo ROOT=<Waymo v2 root>: the paper's study on the Waymo Open Dataset.
DATA ?= sim
ROOT ?=

.PHONY: help setup test test-all lint format demo paper bench gpu-check clean

help: ## list the targets
	@grep -hE '^[a-zA-Z_-]+:.*## ' $(MAKEFILE_LIST) | awk 'BEGIN {FS = ":.*## "}; {printf "  make %-10s %s\n", $$1, $$2}'

$(PY):
	@test -n "$(PYTHON)" || { echo "error: no python3 found; install Python 3.11" >&2; exit 1; }
	@$(PYTHON) -c 'import sys; sys.exit(0 if sys.version_info >= (3, 11) else 1)' || \
		{ echo "error: $(PYTHON) is older than Python 3.11" >&2; exit 1; }
	$(PYTHON) -m venv $(VENV)

# Rewritten only when TORCH_REQ changes, so the stamp below re-runs only then.
$(TORCH_REQ_FILE): FORCE | $(PY)
	@[ "$$(cat $@ 2>/dev/null)" = "$(TORCH_REQ)" ] || echo "$(TORCH_REQ)" > $@

# .[dev] includes the cluster and search extras (pure-Python wheels; torch stays as installed
# first): the default test suite covers them.
$(STAMP): pyproject.toml $(TORCH_REQ_FILE) | $(PY)
	$(PIP) install "$(TORCH_REQ)"
	$(PIP) install -e '.[dev]'
	@touch $@

setup: $(STAMP) ## create .venv and install dpocc (idempotent; fast when nothing changed)

test: setup ## run the default test suite (not the slow tests)
	$(PY) -m pytest -m "not slow" $(PYTEST_ARGS)

test-all: setup ## run every test, slow ones included
	$(PY) -m pytest $(PYTEST_ARGS)

lint: setup ## ruff check and ruff format --check
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .

format: setup ## apply ruff's fixes and formatting
	$(VENV)/bin/ruff check --fix .
	$(VENV)/bin/ruff format .

demo: setup ## the whole study on the embedded simulator, CPU-sized (minutes; resumes)
	$(PY) -m dpocc.pipeline demo

paper: setup ## the whole study at the paper's scale, for a GPU (DATA=waymo ROOT=... for Waymo)
ifeq ($(DATA),waymo)
	@test -n "$(ROOT)" || { echo "error: make paper DATA=waymo needs ROOT=<Waymo v2 root>" >&2; exit 1; }
	$(PY) -m dpocc.pipeline paper out=outputs/paper-waymo \
		'extra_generate=[source=waymo,source.root=$(ROOT)]'
else
	$(PY) -m dpocc.pipeline paper
endif

gpu-check: setup ## on a GPU machine: CUDA tests, a step of each network, 2 min of training, make paper's time (< 8 min)
	$(PY) benchmarks/gpu_check.py --out outputs/gpu_check

bench: setup ## run every benchmark script
	@for b in benchmarks/bench_*.py; do echo "== $$b"; $(PY) $$b || exit 1; done

clean: ## remove the virtual environment and caches
	rm -rf $(VENV) .pytest_cache .ruff_cache .hypothesis

FORCE:
