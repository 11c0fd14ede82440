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

.PHONY: all setup test run run-stages bench sample-data calibrate-sample check-diagnosis clean help verify fuzz \
	bias-study

all: run

help:
	@echo "make run    - set up and run the whole pipeline on $(SESSION) into $(OUT)/"
	@echo "make test   - set up and run the tests"
	@echo "make bench  - run the benchmarks, print JSON"
	@echo "make calibrate-sample - choose the sample session's in-situ plate against paper Table 1 (~6 min)"
	@echo "make check-diagnosis - proof of pipeline diagnose: limits vs oracle, null grid (~42 min; rewrites docs/diagnose.md tables)"
	@echo "make bias-study - peak-estimator bias over the models' pulse shapes (docs/screening.md table, ~1 min)"
	@echo "make fuzz   - malformed-input corpus (2000 damaged C3Ds + broken sessions) through pipeline ingest; JSON summary"
	@echo "make run SESSION=path OUT=path [CONFIG=file] - any session; make stage-<name> - one stage"
	@echo "make verify - re-derive $(OUT)/archive.h5 from the raw inputs and compare"

# The install goes through uv (from PyPI, installed by pip into the venv first): about 10 s
# on a machine without caches where pip takes about 30 s for the same versions. If uv cannot
# be had or fails, pip does the install as before (UV=0 forces pip).
UV ?= 1
$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	if [ "$(UV)" = 1 ] && $(BIN)/python -m pip install -q uv \
		&& $(BIN)/python -m uv pip install -q --python $(BIN)/python -e '.[test]'; then :; else \
		$(BIN)/python -m pip install -q --upgrade pip \
		&& $(BIN)/python -m pip install -q -e '.[test]'; fi
	touch $(STAMP)

setup: $(STAMP)

# Two workers on the two cores; a test file stays on one worker (its fixtures are built once).
test: $(STAMP)
	PIPELINE_PROGRESS=0 $(BIN)/python -m pytest -q -n 2 --dist loadfile

bench: $(STAMP)
	@PIPELINE_PROGRESS=0 $(BIN)/python -m benchmarks

sample-data: $(STAMP)
	$(BIN)/pipeline synth --out sample_data/session --seed 2017 --force

# The sample session's in-situ plate against the paper's Table 1 only (pipeline.synth.calibrate;
# ~6 min): writes the record sample_data/calibration.json; the chosen values are then typed
# into pipeline/synth/effects.py (SAMPLE_PLATE_IN_SITU), and tests check the two agree.
calibrate-sample: $(STAMP)
	$(BIN)/python -m pipeline.synth.calibrate --out sample_data/calibration.json

# The peak-estimator bias study (pipeline.workflows.bias_study): linear, bilinear and
# two-body child x the five heights on the datasheet plate, 64 sampling phases each; prints
# the Markdown table docs/screening.md quotes.
bias-study: $(STAMP)
	@PIPELINE_PROGRESS=0 $(BIN)/python -m pipeline.workflows.bias_study

# Proof of `pipeline diagnose` (issue 16): every effect x strengths 0.2-1 x 3 seeds with the
# oracle (and, where the oracle detects every session at 0.2, 0.1 and 0.05: --bracket),
# a 30-session null grid, pairs, unregistered effects; prints the tables and
# rewrites the marked block of docs/diagnose.md (one line per case on stderr).
check-diagnosis: $(STAMP)
	PIPELINE_PROGRESS=0 $(BIN)/pipeline diagnose-check --strengths 0.2,0.35,0.5,0.7,1 --seeds 3 --pair-seeds 3 \
		--jobs 2 --docs docs/diagnose.md --json > check-diagnosis.json

# Malformed-input corpus (issue 12): damaged C3Ds mixed with good trials and broken session
# folders through `pipeline ingest`; prints a JSON summary, exits 1 on any violation.
fuzz: $(STAMP)
	@$(BIN)/python tests/corpus.py --cases 2000 --out $(OUT)/fuzz

clean:
	rm -rf $(OUT)

# ----------------------------------------------------------------------------- make run
# One target per stage: the stamp file $(OUT)/.stamps/<stage>, written by the stage itself
# (`pipeline run --only <stage>` rewrites it whenever the stage ends ran, current or "not
# available"). Each stamp depends on the session's files (ingest), the package sources of
# that stage, the previous stage's stamp and the config file, so a second `make run` with
# nothing changed does nothing, and touching one input reruns only what depends on it
# (each rerun stage still skips itself inside if its archive inputs are unchanged).
PIPELINE ?= $(BIN)/pipeline
CONFIG ?=
STAMPS := $(OUT)/.stamps
RUN_ARGS := $(if $(CONFIG),--config $(CONFIG))
SESSION_FILES := $(shell find $(SESSION) -type f ! -name truth.json ! -name '.*' 2>/dev/null | sort)
BASE_SRC := pyproject.toml $(CONFIG) $(wildcard pipeline/*.py pipeline/io/archive.py \
	pipeline/stages/_*.py) pipeline/workflows/run.py
INGEST_SRC := $(filter-out pipeline/io/archive.py pipeline/io/mcaplog.py,$(wildcard pipeline/io/*.py))
MODEL_SRC := $(shell find pipeline/model -name '*.py' 2>/dev/null | sort)
DSP_SRC := $(shell find pipeline/dsp -name '*.py' 2>/dev/null | sort)
# the report (pipeline/reporting/html.py) draws with every reporting module; the floors
# step writes its Fig. 9 PNGs with reporting/floors.py
REPORT_SRC := $(shell find pipeline/reporting -name '*.py' 2>/dev/null | sort)
FLOORS_FIG_SRC := $(wildcard pipeline/reporting/floors.py pipeline/reporting/plotting.py)
stage_src = $(wildcard pipeline/stages/$(1).py)
# One line per stage while make runs; on a failure the summary table (then make stops).
stage_cmd = $(PIPELINE) run $(SESSION) --out $(OUT) --only $(1) --brief $(RUN_ARGS) \
	|| { $(PIPELINE) run-summary --out $(OUT); exit 1; }

# Which session and which config file the stamps belong to: each key file is rewritten (at
# parse time) only when SESSION or CONFIG differ from the last run into this OUT, so
# switching sessions reruns the session's stages and switching configs reruns all.
ifneq ($(filter all run run-stages verify reproduction stage-% $(STAMPS)/%,$(or $(MAKECMDGOALS),all)),)
set_key = $(shell mkdir -p $(STAMPS) && { test "$$(cat $(STAMPS)/$(1) 2>/dev/null)" = "$(2)" \
	|| echo "$(2)" > $(STAMPS)/$(1); })
_keys := $(call set_key,session-key,$(abspath $(SESSION)))$(call set_key,config-key,$(if \
	$(CONFIG),$(abspath $(CONFIG)),defaults))
endif

# The same summary table as `pipeline run` (stage, status, time, key result, warnings),
# read from the stamps, printed even when make had nothing to do.
# The stages run JOBS at a time (make -j, default 2: this machine's cores) wherever their
# prerequisites allow: the floors study and the kernels' compilation beside the session's
# stages (sensitivity after the floors study), predict beside identify, validate beside
# diagnose. Two stages never rewrite archive.h5 at once: each writer holds the archive's
# lock (out/.archive.lock, pipeline.workflows.run.archive_lock) for the whole stage, or,
# for predict, sensitivity and validate, only while it rewrites the archive. A stage
# waiting for the lock holds its job slot: the order-only prerequisites below are chosen
# so that such a wait never keeps the session's next stage from starting.
JOBS ?= 2
run:
	@$(MAKE) --no-print-directory -j$(JOBS) run-stages
	@$(PIPELINE) run-summary --out $(OUT)

run-stages: $(STAMPS)/export $(STAMPS)/tables $(STAMPS)/report

# Each kernel family a run uses is compiled (or loaded from the numba cache) by its own
# process beside ingest ... represent, which need none (pipeline/workflows/warm.py): on a
# fresh clone that is about 70 s of compilation the later stages would otherwise pay in
# turn. The marks live in the numba cache folder and are redone when the kernel changes.
# The families compile one after the other in one job slot (order-only: exact after fast,
# injury after exact; the floors study, which uses the fast path, after all three), so the
# session's stages keep the other slot: two compilations at once took both slots and held
# screen back for about 50 s on a fresh clone.
WARM := $(NUMBA_CACHE_DIR)/.warm
$(WARM)-fast $(WARM)-generic: $(STAMP) pipeline/model/kernel.py
$(WARM)-injury: $(STAMP) pipeline/model/injury.py | $(WARM)-exact
$(WARM)-exact: $(STAMP) pipeline/model/exact.py | $(WARM)-fast
KERNEL_WARM ?= $(BIN)/python -m pipeline.workflows.warm
$(WARM)-%:
	@mkdir -p $(NUMBA_CACHE_DIR)
	@$(KERNEL_WARM) $*
	@touch $@

stage-%: $(STAMPS)/%
	@:

$(STAMPS)/ingest: $(STAMP) $(STAMPS)/session-key $(STAMPS)/config-key $(BASE_SRC) \
		$(INGEST_SRC) $(call stage_src,ingest) $(SESSION_FILES)
	$(call stage_cmd,ingest)
$(STAMPS)/screen: $(STAMPS)/ingest $(call stage_src,screen) $(DSP_SRC)
	$(call stage_cmd,screen)
$(STAMPS)/peaks: $(STAMPS)/screen $(call stage_src,peaks)
	$(call stage_cmd,peaks)
$(STAMPS)/represent: $(STAMPS)/peaks $(call stage_src,represent)
	$(call stage_cmd,represent)
$(STAMPS)/identify: $(STAMPS)/represent $(call stage_src,identify) $(MODEL_SRC) \
		| $(WARM)-fast $(WARM)-exact
	$(call stage_cmd,identify)
$(STAMPS)/validate: $(STAMPS)/identify $(call stage_src,validate) $(MODEL_SRC)
	$(call stage_cmd,validate)
# validate and diagnose both rewrite archive.h5: validate computes beside diagnose and
# waits for the lock only to write.
$(STAMPS)/diagnose: $(STAMPS)/identify $(call stage_src,diagnose) $(MODEL_SRC) | $(WARM)-exact
	$(call stage_cmd,diagnose)
# predict (the held-out proof) reads represent and peaks: it computes beside identify and
# takes the archive's lock only to write /predict
$(STAMPS)/predict: $(STAMPS)/represent $(call stage_src,predict) $(MODEL_SRC) | $(WARM)-fast \
		$(WARM)-exact $(WARM)-injury
	$(call stage_cmd,predict)
# tables reads validate and diagnose (and rewrites archive.h5 under the lock). Here and
# below diagnose is named before validate: make -j starts the first of them when only one
# job slot is free, and diagnose is the longer one.
$(STAMPS)/tables: $(STAMPS)/diagnose $(STAMPS)/validate $(call stage_src,tables) \
		$(wildcard schemas/tables.schema.json)
	$(call stage_cmd,tables)
# sensitivity reads only /session (and the manifest's heights): it computes beside the
# session's stages and takes the archive's lock only to write /sensitivity. It follows the
# floors study in that study's job slot (order-only), so that it never takes the slot of
# screen, peaks or represent (a stage waiting for the lock still holds its slot).
$(STAMPS)/sensitivity: $(STAMPS)/ingest $(call stage_src,sensitivity) $(MODEL_SRC) \
		| $(WARM)-fast $(STAMPS)/floors
	$(call stage_cmd,sensitivity)
$(STAMPS)/floors: $(STAMP) $(STAMPS)/config-key $(BASE_SRC) $(call stage_src,floors) $(MODEL_SRC) \
		$(FLOORS_FIG_SRC) | $(WARM)-fast $(WARM)-exact $(WARM)-injury
	$(call stage_cmd,floors)
$(STAMPS)/export: $(STAMPS)/diagnose $(STAMPS)/validate $(call stage_src,export) \
		pipeline/io/mcaplog.py pipeline/stages/_mcap_channels.py $(wildcard schemas/mcap/*.json) \
		| $(STAMPS)/tables
	$(call stage_cmd,export)
$(STAMPS)/report: $(STAMPS)/diagnose $(STAMPS)/validate $(STAMPS)/tables $(STAMPS)/floors \
		$(STAMPS)/predict $(STAMPS)/sensitivity $(REPORT_SRC)
	$(call stage_cmd,report)

verify: $(STAMPS)/report
	$(PIPELINE) verify $(OUT)/archive.h5

# docs/reproduction.md from the sample run's archives (generated numbers, not typed).
.PHONY: reproduction
reproduction: run
	$(PIPELINE) reproduction $(OUT)/archive.h5 --floors $(OUT)/floors.h5 --out docs/reproduction.md
