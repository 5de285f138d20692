# Two commands do all the set-up: `make train` and `make test` (see README).
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: install train test benchmark results clean

$(STAMP): pyproject.toml
	@# Offscreen rendering (MUJOCO_GL=egl) needs EGL and Mesa's software drivers.
	@ldconfig -p | grep -q 'libEGL.so.1 ' || { command -v apt-get >/dev/null && [ "$$(id -u)" = 0 ] && \
		apt-get update -qq && apt-get install -y -qq libegl1 libgl1-mesa-dri >/dev/null; } || \
		echo "warning: libEGL not found; rendering needs libegl1 + libgl1-mesa-dri (or MUJOCO_GL=osmesa with libosmesa6)"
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

## Paper 3's network-policy results (docs/results.md and its figures): tasks x gps, mdgps x 3 seeds.
results: $(STAMP)
	$(BIN)/python benchmarks/results.py --write docs/results.md

clean:
	rm -rf $(VENV) runs
