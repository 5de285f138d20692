"""The command line: listings, and bad input as one line with exit code 2."""

import subprocess
import sys

import pytest


def run(*args):
    return subprocess.run([sys.executable, "-m", "policysearch.cli", *args], capture_output=True, text=True, timeout=300)


def test_tasks_and_algos_list_what_exists():
    r = run("tasks")
    assert r.returncode == 0 and "reacher2d-v0" in r.stdout and "final distance" in r.stdout
    r = run("algos")
    assert r.returncode == 0 and "lqr" in r.stdout


@pytest.mark.parametrize(
    "args,needle",
    [
        (["train", "--task", "nope"], "reacher2d-v0"),
        (["train", "--algo", "nope"], "valid algorithms: lqr"),
        (["train", "--lqr.kl-stepp", "2"], "did you mean --lqr.kl-step"),
        (["train", "--lqr.samples", "1"], "lqr.samples=1 is out of range; allowed: >= 2"),
        (["train", "--iterations", "0"], "iterations=0 is out of range"),
        (["train", "--lqr.prior", "gp"], "Expected one of ('gmm', 'none')"),
        (["train", "--task", "gym:CartPole-v1"], "is not a MuJoCo environment"),
        (["render", "--out", "video.avi"], "allowed: .mp4, .gif"),
        (["frobnicate"], "valid commands: train, render, tasks, algos"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(args, needle):
    r = run(*args)
    assert r.returncode == 2, r
    assert "Traceback" not in r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, r.stderr
    assert needle in lines[0]
