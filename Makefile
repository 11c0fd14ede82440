# Impact biomechanics pipeline. `make run` and `make test` set themselves up.
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
SESSION ?= sample_data/session
OUT ?= out
export PIPELINE_PROGRESS ?= 1
export NUMBA_CACHE_DIR ?= $(CURDIR)/.venv/numba-cache

.PHONY: all setup test run bench sample-data check-diagnosis clean help

all: run

help:
	@echo "make run    - set up and run the whole pipeline on $(SESSION) into $(OUT)/"
	@echo "make test   - set up and run the tests"
	@echo "make bench  - run the benchmarks, print JSON"

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[test]'
	touch $(STAMP)

setup: $(STAMP)

test: $(STAMP)
	PIPELINE_PROGRESS=0 $(BIN)/python -m pytest -q

bench: $(STAMP)
	PIPELINE_PROGRESS=0 $(BIN)/python -m benchmarks

sample-data: $(STAMP)
	$(BIN)/pipeline synth --out sample_data/session --seed 2017 --force

clean:
	rm -rf $(OUT)
