# bgloco: every target is idempotent. `make demo` and `make test` do all set-up.
SHELL := /bin/bash
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
LCM_FILES := $(wildcard lcm_types/*.lcm)
PYTEST_ARGS ?=

.PHONY: venv messages test test-slow spy demo bench train-deps clean-messages help
DEMO_OUT := out/demo

help:
	@echo "make demo        set up (venv, LCM bindings) and run the main job headless"
	@echo "make test        set up and run the test suite (slow and bench marks excluded)"
	@echo "make test-slow   the slow suites"
	@echo "make spy         lcm-spy with every bgloco type"
	@echo "make bench       benchmarks, JSON in out/bench.json"
	@echo "make train-deps  add the training extra (torch CPU, stable-baselines3) to the venv"

venv: $(STAMP)
.venv: $(STAMP)

$(STAMP): requirements.txt requirements-dev.txt constraints.txt pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --disable-pip-version-check -q -r requirements.txt -r requirements-dev.txt -c constraints.txt
	$(PY) -m pip install --disable-pip-version-check -q --no-deps -e .
	@touch $@

# The Python LCM bindings are generated from lcm_types/ (not committed).
messages: messages/bglcm/__init__.py
messages/bglcm/__init__.py: $(LCM_FILES) $(STAMP)
	rm -rf messages/bglcm
	$(VENV)/bin/lcm-gen -p --ppath messages $(LCM_FILES)

test: $(STAMP) messages
	$(PY) -m pytest -m "not slow and not bench" $(PYTEST_ARGS)

test-slow: $(STAMP) messages
	$(PY) -m pytest -m "slow" $(PYTEST_ARGS)

spy: $(STAMP) messages
	$(VENV)/bin/bgloco spy

# The main job, headless: Tello crossing random validation course 2025 (four stairs up, a platform, a gap;
# estimator + scripted planner + convex MPC + WBIC, from emulated sensors only) in lockstep; summary + log,
# read back. The scripted planner crosses only some random courses (README, results): this is one it crosses.
demo: $(STAMP) messages
	@mkdir -p $(DEMO_OUT)
	$(VENV)/bin/bgloco sim --robot tello --course random --seed 2025 --mode lockstep --duration 30 --controller walk \
		--planner scripted --speed 0.5 \
		--log $(DEMO_OUT)/demo.lcmlog --summary-json $(DEMO_OUT)/summary.json
	$(VENV)/bin/bgloco log summary $(DEMO_OUT)/demo.lcmlog

bench: $(STAMP) messages
	@mkdir -p out
	$(VENV)/bin/bgloco bench sim --robot tello --duration 10 --json out/bench_sim.json

train-deps: $(STAMP)
	$(PY) -m pip install --disable-pip-version-check -q -r requirements-train.txt

clean-messages:
	rm -rf messages/bglcm
