# sb3-bdqn: `make pendulum` (the main job) and `make test` set themselves up in .venv on first use.
SHELL := /bin/bash
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
LINT_PATHS := sb3_bdqn tests research benchmarks examples scripts
PYTEST_ARGS ?=

.PHONY: setup pendulum test study sb3-tests lint format type docs clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	# The CPU build of torch that lies on this machine's disk, before anything can ask for a CUDA build
	$(PY) -m pip install --quiet torch==2.13.0
	$(PY) -m pip install --quiet -e ".[tests,docs]"
	touch $(STAMP)

setup: $(STAMP)

## Main job: train and evaluate BDQN on the thesis' Swing-Up Pendulum (progress bar, TensorBoard log, PNG plot)
pendulum: $(STAMP)
	$(PY) -m sb3_bdqn.quickstart --out runs/quickstart

## The test suite (what CI runs)
test: $(STAMP)
	$(PY) -m pytest -n 2 $(PYTEST_ARGS)

## A study of the research from this clone: make study ARGS="model-complexity --profile smoke" (python -m research)
ARGS ?= --list
study: $(STAMP)
	$(PY) -m research $(ARGS)

## SB3's own DQN tests with BDQN in DQN's place (downloads SB3's source distribution once; not part of `test`)
sb3-tests: $(STAMP)
	$(PY) scripts/run_sb3_suite.py -- $(PYTEST_ARGS)

lint: $(STAMP)
	$(PY) -m ruff check $(LINT_PATHS)
	$(PY) -m ruff format --check $(LINT_PATHS)

format: $(STAMP)
	$(PY) -m ruff format $(LINT_PATHS)
	$(PY) -m ruff check --fix $(LINT_PATHS)

type: $(STAMP)
	$(PY) -m mypy sb3_bdqn research --exclude research/tests/

docs: $(STAMP)
	$(PY) -m sphinx -n -W --keep-going -b html docs docs/_build/html

clean:
	rm -rf docs/_build .pytest_cache .ruff_cache .mypy_cache
