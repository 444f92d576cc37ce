# Quick start: `make demo` and `make test`. Both create .venv from pyproject.toml when it is missing.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed-stamp

.PHONY: demo test test-slow bench fuzz clean

# --no-compile: no byte-code for the whole of the dependencies at install time (pymavlink's dialects, scipy,
# matplotlib, dask: most of the install's CPU time); Python writes it for the modules that are imported, once
$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --disable-pip-version-check --no-compile -e '.[test]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/python -m gcs.demo --speed 10 --out out

# the quick suite: every test not marked slow (tests/conftest.py says what that mark means)
test: $(STAMP)
	$(BIN)/python -m pytest -q -n auto --dist loadfile --no-loadscope-reorder -m "not slow"

# the long tests: flights of many simulated seconds, MAVSDK and MAVProxy sessions, a fresh install, a dask
# cluster. CI runs them after `make test` (.ci/run); the two together are the whole suite
test-slow: $(STAMP)
	$(BIN)/python -m pytest -q -n auto --dist loadfile --no-loadscope-reorder -m slow

bench: $(STAMP)
	$(BIN)/python -m bench

fuzz: $(STAMP)
	$(BIN)/python -m bench.fuzz --seconds 90 --seed 1

clean:
	rm -rf out bench.json .pytest_cache
