"""Property-based fuzzing of `policysearch train`: whatever flags, values and task options a
user types, the command exits 0 or 2, says what was wrong in at most three lines without a
traceback, and leaves a run directory it refused exactly as it was.

The command runs in this process (`cli.main`), so each example costs an iteration of a short
reacher2d run at most, not a JAX start-up.
"""

from __future__ import annotations

import contextlib
import io
import json
from pathlib import Path

import pytest

hypothesis = pytest.importorskip("hypothesis")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from policysearch import cli  # noqa: E402
from policysearch.run import TrainConfig, train  # noqa: E402

NUMBERS = ["0", "1", "-1", "2", "0.5", "1e-3", "nan", "inf", "-inf", "1e308", "abc", "", "3.5", str(2**63), "1e9"]
FLAGS = {
    "--iterations": ["1", "0", "-3", "x", "2.0"],
    "--seed": ["0", "1", "-1", str(2**63), str(2**64), "s"],
    "--lqr.kl-step": NUMBERS,
    "--lqr.min-step-mult": NUMBERS,
    "--lqr.max-step-mult": NUMBERS,
    "--lqr.samples": ["2", "3", "1", "0", "1000000000", "2.5"],
    "--lqr.dynamics-reg": NUMBERS,
    "--lqr.init-var": NUMBERS,
    "--lqr.init-gain": NUMBERS,
    "--lqr.prior": ["gmm", "none", "gp", ""],
    "--lqr.prior-strength": NUMBERS,
    "--lqr.max-clusters": ["2", "1", "0", "20", "x"],
    "--lqr.buffer-size": ["1", "0", "20", "-2"],
    "--lqr.dual-iters": ["1", "0", "50"],
    "--lqr.reject-shrink": ["0.5", "0", "1", "nan"],
    "--lqr.no-pd": ["reject", "stop", "maybe"],
    "--algo": ["lqr", "nope", "mdgps "],
    "--task": ["reacher2d", "reacher2d-v0", "nope", "gym:Nope-v9", "a:b", "/nonexistent.py:T", ""],
    "--sampler.threads": ["1", "2", "0", "-1"],
    "--bogus-flag": ["1"],
}
TASK_OPTIONS = ["T=5", "T=1", "T=0", "T=x", "T=100000", "wu=inf", "wu=-1", "wp=nan", "alpha=0", "alpha=1e-5",
                "l1=0.2", "frame_skip=0", "nope=1", "noequals", "=3", "wu=", "wu=None"]


@st.composite
def arguments(draw) -> list[str]:
    args = []
    for flag in draw(st.lists(st.sampled_from(sorted(FLAGS)), max_size=4, unique=True)):
        args += [flag, draw(st.sampled_from(FLAGS[flag]))]
    options = draw(st.lists(st.sampled_from(TASK_OPTIONS), max_size=3, unique=True))
    if options:
        args += ["--task-options", *options]
    return args


@pytest.fixture(scope="module")
def existing_run(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("fuzz") / "run"
    train(TrainConfig(task="reacher2d", algo="lqr", iterations=1, seed=0, out=out))
    return out


def _files(d: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(d.iterdir()) if p.is_file() and p.name != ".lock"}


def _run_cli(argv: list[str]) -> tuple[int, str]:
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            cli.main(argv)
            code = 0
        except SystemExit as e:
            code = e.code if isinstance(e.code, int) else (0 if e.code is None else 1)
    return code, err.getvalue()


# derandomize: CI draws the same 40 examples every time (drop it locally for fresh draws).
@settings(max_examples=40, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(args=arguments())
def test_any_train_command_exits_0_or_2_in_a_few_lines(existing_run, args):
    before = _files(existing_run)
    # Resumes to iteration 1 (already done: nothing to run) when the settings are the run's own,
    # refuses otherwise; a run that does start stops after at most one more iteration.
    argv = ["train", "--out", str(existing_run), *args]
    if "--iterations" not in args:
        argv += ["--iterations", "1"]
    code, err = _run_cli(argv)
    assert code in (0, 2), (argv, code, err)
    assert "Traceback" not in err, (argv, err)
    assert len([ln for ln in err.splitlines() if ln.strip()]) <= 3, (argv, err)
    if code == 2:
        assert _files(existing_run) == before, (argv, err)
    else:
        json.loads((existing_run / "config.json").read_text())  # still a valid run directory
