# Two commands do all the set-up: `make train` and `make test` (see README).
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: train test benchmark bench-slow clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[test]'
	touch $(STAMP)

install: $(STAMP)

## The main job: LQR with the GMM prior on the default task (reacher2d).
train: $(STAMP)
	$(BIN)/policysearch train --out runs/reacher2d-lqr

## The test suite CI runs (slow learning regressions excluded).
test: $(STAMP)
	$(BIN)/python -m pytest -q

## Timing tables (written into docs/benchmarks.md) and the slow learning regressions.
benchmark: $(STAMP)
	$(BIN)/python benchmarks/iteration_timing.py --write docs/benchmarks.md
	$(BIN)/python -m pytest -q -m slow

clean:
	rm -rf $(VENV) runs
