# Quick start: `make demo` and `make test`. Both create .venv from pyproject.toml when it is missing.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed-stamp
PAPER_MISSIONS := mission/gain_k.toml mission/gain_kp.toml mission/gain_kd.toml \
                  mission/case_a.toml mission/case_b.toml mission/case_c.toml mission/case_d.toml

.PHONY: demo test bench simulate clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --disable-pip-version-check -e '.[test]'
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/tiltsitl simulate $(PAPER_MISSIONS) --out out/headless

simulate: demo

test: $(STAMP)
	$(BIN)/python -m pytest -q

bench: $(STAMP)
	$(BIN)/python bench/run.py

clean:
	rm -rf out bench.json .pytest_cache
