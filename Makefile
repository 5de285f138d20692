# Two commands do all the set-up: `make train` and `make test` (see README).
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

COMPARE := .venv-compare
SB3_JSON := runs/compare/trpo_vs_sb3.json

.PHONY: install lock train test benchmark results compare clean

$(STAMP): pyproject.toml requirements.lock
	@# Offscreen rendering (MUJOCO_GL=egl) needs EGL and Mesa's software drivers.
	@ldconfig -p | grep -q 'libEGL.so.1 ' || { command -v apt-get >/dev/null && [ "$$(id -u)" = 0 ] && \
		apt-get update -qq && apt-get install -y -qq libegl1 libgl1-mesa-dri >/dev/null; } || \
		echo "warning: libEGL not found; rendering needs libegl1 + libgl1-mesa-dri (or MUJOCO_GL=osmesa with libosmesa6)"
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -c requirements.lock -e '.[test]'
	touch $(STAMP)

install: $(STAMP)

## requirements.lock remade: the newest versions pyproject.toml's ranges allow, in a fresh venv.
lock:
	rm -rf .venv-lock && $(PYTHON) -m venv .venv-lock && .venv-lock/bin/pip install --quiet --upgrade pip
	.venv-lock/bin/pip install --quiet -e '.[test]'
	{ sed -n 1,2p requirements.lock; .venv-lock/bin/pip freeze --exclude-editable; } > requirements.lock.new
	mv requirements.lock.new requirements.lock && rm -rf .venv-lock

## The main job: LQR with the GMM prior on the default task (reacher2d).
train: $(STAMP)
	$(BIN)/policysearch train --out runs/reacher2d-lqr

## The test suite CI runs (slow learning regressions excluded), one worker process per core,
## each taking whole test files (their module fixtures and compiled programs stay in one process).
test: $(STAMP)
	$(BIN)/python -m pytest -q -n auto --dist loadfile

## Timing tables (written into docs/benchmarks.md) and the slow learning regressions.
benchmark: $(STAMP)
	$(BIN)/python benchmarks/iteration_timing.py --write docs/benchmarks.md
	$(BIN)/python -m pytest -q -m slow

## The results page (docs/results.md and its figures): paper 3's tasks x gps, mdgps x 3 seeds, then
## trpo at 1M steps x 3 seeds, beside sb3-contrib, and vine against single path. Finished runs are reused.
results: $(STAMP) $(SB3_JSON)
	$(BIN)/python benchmarks/results.py --write docs/results.md

## trpo timed beside Stable-Baselines3-contrib's TRPO (their own venv: sb3-contrib and CPU torch).
compare: $(COMPARE)/.installed
	$(COMPARE)/bin/python benchmarks/trpo_vs_sb3.py --write $(SB3_JSON)

$(SB3_JSON): | $(COMPARE)/.installed
	$(COMPARE)/bin/python benchmarks/trpo_vs_sb3.py --write $(SB3_JSON)

## The library's own dependencies at the lock's versions; torch and sb3-contrib are pinned in pyproject.toml.
$(COMPARE)/.installed: pyproject.toml requirements.lock
	$(PYTHON) -m venv $(COMPARE)
	$(COMPARE)/bin/pip install --quiet --upgrade pip
	$(COMPARE)/bin/pip install --quiet -c requirements.lock -e '.[compare]'
	touch $@

clean:
	rm -rf $(VENV) $(COMPARE) runs
