"""The command line: listings, and bad input as one line with exit code 2."""

import subprocess
import sys
from pathlib import Path

import pytest

SPECS = Path(__file__).resolve().parent.parent / "benchmarks" / "specs"


def run(*args):
    return subprocess.run([sys.executable, "-m", "policysearch.cli", *args], capture_output=True, text=True, timeout=300)


def test_tasks_and_algos_list_what_exists():
    r = run("tasks")
    assert r.returncode == 0 and "reacher2d-v0" in r.stdout and "final distance" in r.stdout
    r = run("algos")
    assert r.returncode == 0 and "lqr" in r.stdout and "mdgps" in r.stdout
    r = run("tasks", "peg2d")
    assert r.returncode == 0 and "frame_skip" in r.stdout and "control steps per episode" in r.stdout
    for command in ("tasks", "algos"):
        r = run(command, "--help")
        assert r.returncode == 0 and r.stdout.startswith(f"usage: policysearch {command}"), r.stderr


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
        (["frobnicate"], "valid commands: train, eval, render, bench, tasks, algos"),
        (["bench"], "bench needs a SPEC file: policysearch bench SPEC.toml"),
        (["bench", "no-such-spec.toml"], "no SPEC file at no-such-spec.toml"),
        (["bench", str(SPECS / "paper3-figure1.toml"), "--tasks", "walker", "--out", "/nonexistent/x"],
         "--tasks walker: not a task of the SPEC paper3-figure1 (it has: peg2d-v1, peg3d, octopus-v0, swimmer)"),
        (["train", "--task-options", "foo=1"], "valid options: T, frame_skip, wu"),
        (["train", "--task-options", "T=ten"], "task option T='ten' of reacher2d-v0 is not a valid int"),
        (["train", "--task", "peg2d", "--task-options", "T=1"], "T=1 of peg2d-v2 is out of range; allowed: >= 2"),
        (["tasks", "nope"], "valid tasks: hopper-v0"),
        (["train", "--sampler.threads", "100000"], "sampler.threads=100000 is out of range; allowed: in [1, 256]"),
        (["train", "--algo", "mdgps", "--mdgps.sample", "both"], "Expected one of ('controllers', 'policy')"),
        (["train", "--algo", "mdgps", "--mdgps.policy.width", "0"], "policy.width=0 is out of range; allowed: in [1, "
                                                                    "65536] (--mdgps.policy.width)"),
        (["train", "--algo", "gps-known", "--gps-known.planner.fd-eps", "-1"], "(--gps-known.planner.fd-eps)"),
        (["train", "--algo", "gps", "--gps.policy.augment", "-1"], "policy.augment=-1 is out of range; allowed: in [0, 64]"),
        (["train", "--algo", "cem-net", "--cem-net.policy.augment", "2"], "no controller labels a perturbed state"),
        (["train", "--task", "hopper", "--task-options", "healthy_z=2,1"], "healthy_z=2.0,1.0 is not a range"),
        (["bench", str(SPECS / "paper3-figure1.toml"), "--serial", "--address", "auto"], "give one of them"),
        (["train", "--out", ""], "option --out was given an empty value"),  # tyro would read "" as "."
        (["render", "--out=", "--task", "pointmass"], "option --out was given an empty value"),
    ],
)
def test_bad_input_is_one_line_and_exit_2(args, needle):
    r = run(*args)
    assert r.returncode == 2, r
    assert "Traceback" not in r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, r.stderr
    assert needle in lines[0]


def test_train_killed_with_sigkill_resumes_and_matches_an_uninterrupted_run(reacher_run, tmp_path):
    """`policysearch train` killed hard mid-run, then the same command again: the metrics of
    every iteration equal those of a run that was never interrupted (the shared 10-iteration
    reacher2d run, seed 0), and compiled programs were cached on disk."""
    import os
    import signal
    import time

    from policysearch.run import metric_columns_equal, read_metrics

    out = tmp_path / "killed"
    cache = tmp_path / "xla"
    env = dict(os.environ, POLICYSEARCH_COMPILATION_CACHE=str(cache))
    cmd = [sys.executable, "-m", "policysearch.cli", "train", "--iterations", "4", "--seed", "0", "--out", str(out)]
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    metrics = out / "metrics.csv"
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline and proc.poll() is None:
        if metrics.is_file() and len(metrics.read_text().splitlines()) >= 3:  # header + 2 iterations
            break
        time.sleep(0.05)
    assert proc.poll() is None, "the run ended before it could be killed"
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    done = len(read_metrics(metrics))
    assert 2 <= done < 4
    assert any(cache.iterdir()), "no compiled program was cached"
    r = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert metric_columns_equal(read_metrics(reacher_run / "metrics.csv")[:4], read_metrics(metrics))


def test_compilation_cache_goes_under_xdg_cache_home_unless_off(tmp_path):
    import os

    home = tmp_path / "home-cache"
    env = dict(os.environ, XDG_CACHE_HOME=str(home))
    render = [sys.executable, "-m", "policysearch.cli", "render", "--out", str(tmp_path / "v.gif"), "--width", "64",
              "--height", "48"]
    for setting in ("off", None):  # None: the variable unset, so the default place
        if setting is None:
            env.pop("POLICYSEARCH_COMPILATION_CACHE")
        else:
            env["POLICYSEARCH_COMPILATION_CACHE"] = setting
        r = subprocess.run(render, env=env, capture_output=True, text=True, timeout=300)
        assert r.returncode == 0, r.stderr
        cache = home / "policysearch" / "xla"
        assert (cache.is_dir() and any(cache.iterdir())) == (setting is None)
