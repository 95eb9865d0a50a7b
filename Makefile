# Each target creates .venv when missing and installs what it needs; stamps make re-runs fast.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin

.PHONY: demo lint test test-slow bench clean

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip

# pip byte-compiles the installed modules one by one; compileall does it on every core (a fresh
# venv with the test extras: 45.6 s -> 30 s, 2 cores, wheels cached). The .pyc files matter: a
# process that imports jax, scipy and cv2 without them starts in 6.7 s instead of 2.5 s.
COMPILE_VENV = $(BIN)/python -m compileall -q -j 0 $(VENV)/lib > /dev/null || true

$(VENV)/.stamp-base: pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet --no-compile -e .
	$(COMPILE_VENV)
	touch $@

$(VENV)/.stamp-test: pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install --quiet --no-compile -e '.[test]'
	$(COMPILE_VENV)
	touch $@ $(VENV)/.stamp-base

demo: $(VENV)/.stamp-base
	$(BIN)/jaxcal demo

# What CI runs before the tests: ruff's lint rules and formatting (configured in pyproject.toml).
LINT_PATHS := jaxcal tests bench examples

lint: $(VENV)/.stamp-test
	$(BIN)/ruff check $(LINT_PATHS)
	$(BIN)/ruff format --check $(LINT_PATHS)

# The suite CI runs (368-574 s of tests, 395-620 s in all, from fresh clones on 2 cores, 2026-12-18; 441 / 471 s on 2026-12-25, 741 tests); long checks are `slow`.
# Tests check answers, not speed: XLA's backend optimisation and its new CPU fusion emitters off
# compile every program (batches too) ~2x faster (one hand_eye: 11.9 s default, 8.9 s at level 0,
# 5.4 s with both off; jaxcal/_compile.py does the same for single problems only).
TEST_XLA_FLAGS := --xla_backend_optimization_level=0 --xla_cpu_use_fusion_emitters=false

# The two test workers share one persistent compilation cache (JAX's, and jaxcal's store of
# single-problem programs), in a fresh folder per run, removed afterwards: a program both workers
# need compiles once (the suite, one run each on 2 cores: 552 s of tests without, 509 s with). A
# cache from an earlier run is never read. Long-lived workers once died inside XLA (cache write,
# compile) at Linux's memory-map limit: tests/conftest.py bounds that.
TEST_ENV = cache=$$(mktemp -d) && trap 'rm -rf "$$cache"' EXIT && XDG_CACHE_HOME="$$cache"

test: $(VENV)/.stamp-test
	$(TEST_ENV) XLA_FLAGS="$(TEST_XLA_FLAGS) $$XLA_FLAGS" $(BIN)/python -m pytest -q -p no:cacheprovider -n 2 --dist loadfile -m "not slow"

test-slow: $(VENV)/.stamp-test
	$(TEST_ENV) XLA_FLAGS="$(TEST_XLA_FLAGS) $$XLA_FLAGS" $(BIN)/python -m pytest -q -p no:cacheprovider -n 2 --dist loadfile -m slow

bench: $(VENV)/.stamp-test
	$(BIN)/python -m bench

clean:
	rm -rf $(VENV) *.egg-info .pytest_cache
