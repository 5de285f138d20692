"""The run directory: atomic files, the lock, refusals that leave it unchanged, damaged files,
kills during every file write, and one-line errors for the mistakes users make."""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import jax
import numpy as np
import pytest

from policysearch import checkpoint, rundir
from policysearch.algos import lqr_flm
from policysearch.errors import InputError
from policysearch.run import TrainConfig, metric_columns_equal, read_metrics, train

FAST = dict(task="reacher2d", algo="lqr", seed=0)


def cli(*args, env=None, timeout=300):
    return subprocess.run([sys.executable, "-m", "policysearch.cli", *map(str, args)], capture_output=True, text=True,
                          timeout=timeout, env=env)


def one_line_exit_2(r, needle: str) -> str:
    assert r.returncode == 2, (r.returncode, r.stderr[-2000:])
    assert "Traceback" not in r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, r.stderr
    assert needle in lines[0], lines[0]
    return lines[0]


def snapshot(d: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(d.iterdir()) if p.is_file() and p.name != rundir.LOCK_NAME}


@pytest.fixture(scope="module")
def one_iteration(tmp_path_factory) -> Path:
    """A finished 1-iteration reacher2d run, copied by the tests that damage it."""
    out = tmp_path_factory.mktemp("base") / "run"
    train(TrainConfig(iterations=1, out=out, **FAST))
    return out


def copy_run(src: Path, dst: Path) -> Path:
    dst.mkdir(parents=True)
    for p in src.iterdir():
        if p.is_file():
            (dst / p.name).write_bytes(p.read_bytes())
    return dst


# ----------------------------------------------------------------------------- atomic writes


def test_write_bytes_replaces_atomically_and_cleans_up_on_failure(tmp_path, monkeypatch):
    path = tmp_path / "f.txt"
    rundir.write_text(path, "old")
    assert path.read_text() == "old"

    def full_disk(fd):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(rundir.os, "fsync", full_disk)
    with pytest.raises(rundir.RunDirError, match=r"cannot write .*f\.txt: No space left on device"):
        rundir.write_text(path, "new")
    assert path.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["f.txt"], "a temporary file was left behind"


def test_write_bytes_never_writes_through_a_link(tmp_path):
    outside = tmp_path / "outside.txt"
    outside.write_text("precious")
    link = tmp_path / "d" / "metrics.csv"
    link.parent.mkdir()
    link.symlink_to(outside)
    with pytest.raises(rundir.RunDirError, match="symbolic link"):
        rundir.write_text(link, "x")
    assert outside.read_text() == "precious"


# ----------------------------------------------------------------------------- data loss


KILLER = r"""
import os, signal, sys, tempfile
target, nth = sys.argv[1], int(sys.argv[2])
from policysearch import rundir
write = rundir.write_bytes
count = 0
def killing_write(path, data):
    global count
    if os.path.basename(str(path)) == target:
        count += 1
        if count == nth:  # half the new content in the temporary file, then SIGKILL before the rename
            fd, _ = tempfile.mkstemp(dir=os.path.dirname(str(path)), prefix="." + target + ".", suffix=".tmp")
            os.write(fd, data[: len(data) // 2])
            os.kill(os.getpid(), signal.SIGKILL)
    return write(path, data)
rundir.write_bytes = killing_write
from policysearch import cli
cli.main(sys.argv[3:])
"""


@pytest.mark.parametrize("target,nth", [
    ("metrics.csv", 2),  # the rewrite with iteration 2's row (the first write is the resume's)
    ("config.json", 1),  # the resumed run's first write
    ("checkpoint.npz", 1),
    ("checkpoint.json", 1),
    ("learning_curve.png", 1),
])
def test_a_kill_during_any_file_write_loses_nothing(reacher_run, one_iteration, tmp_path, target, nth):
    """A 1-iteration run is resumed to 3 iterations and SIGKILLed in the middle of a write of
    `target`; the same command again finishes with the metrics of a run never interrupted."""
    out = copy_run(one_iteration, tmp_path / "run")
    args = ["train", "--iterations", "3", "--seed", "0", "--out", str(out)]
    r = subprocess.run([sys.executable, "-c", KILLER, target, str(nth), *args], capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == -signal.SIGKILL, r.stderr[-2000:]
    assert json.loads((out / "config.json").read_text())["seed"] == 0  # never empty or partial
    r = cli(*args)
    assert r.returncode == 0, r.stderr[-2000:]
    rows = read_metrics(out / "metrics.csv")
    assert [int(x["iteration"]) for x in rows] == [1, 2, 3]
    assert metric_columns_equal(read_metrics(reacher_run / "metrics.csv")[:3], rows)
    assert not [p.name for p in out.iterdir() if p.name.endswith(".tmp")], "temporary files left behind"


def test_results_without_a_checkpoint_are_not_overwritten(one_iteration, tmp_path):
    out = copy_run(one_iteration, tmp_path / "run")
    (out / "checkpoint.npz").unlink()
    before = snapshot(out)
    r = cli("train", "--iterations", "1", "--seed", "3", "--out", out)
    one_line_exit_2(r, "no checkpoint to resume from; pass --no-resume to start over")
    assert snapshot(out) == before
    r = cli("train", "--iterations", "1", "--seed", "3", "--out", out, "--no-resume")
    assert r.returncode == 0, r.stderr[-2000:]
    assert json.loads((out / "config.json").read_text())["seed"] == 3


def test_a_run_killed_before_its_first_checkpoint_may_start_again(tmp_path):
    """metrics.csv with a header only (a run killed in iteration 1) holds nothing to lose."""
    out = tmp_path / "run"
    out.mkdir()
    (out / "metrics.csv").write_text("iteration,samples\n")
    (out / "config.json").write_text("{}")
    train(TrainConfig(iterations=1, out=out, **FAST))
    assert len(read_metrics(out / "metrics.csv")) == 1


def test_a_second_run_on_a_locked_directory_is_refused(tmp_path):
    out = tmp_path / "run"
    out.mkdir()
    with rundir.lock(out):
        with pytest.raises(rundir.RunDirError, match=r"in use by another run \(process \d+\)"):
            train(TrainConfig(iterations=1, out=out, **FAST))
        r = cli("train", "--iterations", "1", "--out", out)
        one_line_exit_2(r, "is in use by another run")
    assert not (out / "metrics.csv").exists()
    train(TrainConfig(iterations=1, out=out, **FAST))  # the lock went with its holder


def test_two_concurrent_runs_cannot_interleave(tmp_path):
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "policysearch.cli", "train", "--iterations", "300", "--out", str(out)]
    first = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    metrics = out / "metrics.csv"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not (metrics.is_file() and len(metrics.read_text().splitlines()) >= 2):
        time.sleep(0.05)
    second = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert first.poll() is None, "the first run ended before the second started"
    first.send_signal(signal.SIGINT)
    first.wait(timeout=120)
    one_line_exit_2(second, "in use by another run")
    rows = [int(r["iteration"]) for r in read_metrics(metrics)]
    assert rows == list(range(1, len(rows) + 1)) and len(rows) >= 1


@pytest.mark.parametrize("iteration,needle", [(-5, "negative counters"), (100, "is at iteration 100 but")])
def test_checkpoint_counters_are_checked_against_the_metrics(one_iteration, tmp_path, iteration, needle):
    out = copy_run(one_iteration, tmp_path / "run")
    from policysearch import tasks

    template = lqr_flm.init(lqr_flm.Config(), tasks.make("reacher2d"), jax.random.PRNGKey(0))
    state, meta = checkpoint.load(out / "checkpoint", template)
    state = state._replace(iteration=np.asarray(iteration, np.asarray(state.iteration).dtype))
    checkpoint.save(out / "checkpoint", state, {**meta, "iteration": iteration})
    before = snapshot(out)
    with pytest.raises(rundir.RunDirError, match=needle):
        train(TrainConfig(iterations=5, out=out, **FAST))
    assert snapshot(out) == before


@pytest.mark.parametrize("name", ["metrics.csv", "learning_curve.png", "config.json", "checkpoint.npz"])
def test_a_run_refuses_to_write_through_a_link(tmp_path, name):
    outside = tmp_path / "outside"
    outside.write_text("precious")
    out = tmp_path / "run"
    out.mkdir()
    (out / name).symlink_to(outside)
    r = cli("train", "--iterations", "1", "--out", out)
    one_line_exit_2(r, "is a symbolic link")
    assert outside.read_text() == "precious"


@pytest.mark.parametrize("out, needle", [("", "option --out was given an empty value"),
                                         (".", "is the current directory")])
def test_the_current_directory_is_not_a_run_directory(tmp_path, out, needle):
    (tmp_path / "keep.txt").write_text("mine")
    r = subprocess.run([sys.executable, "-m", "policysearch.cli", "train", "--iterations", "1", "--out", out],
                       capture_output=True, text=True, timeout=300, cwd=tmp_path)
    one_line_exit_2(r, needle)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keep.txt"]


# ----------------------------------------------------------------------------- filesystem errors


def test_filesystem_errors_are_one_line(tmp_path):
    a_file = tmp_path / "file"
    a_file.write_text("x")
    one_line_exit_2(cli("train", "--out", a_file), "is an existing file")
    one_line_exit_2(cli("train", "--out", a_file / "sub"), "cannot create the run directory")
    one_line_exit_2(cli("train", "--out", "/proc/policysearch-x"), "cannot create the run directory /proc/policysearch-x")
    if os.geteuid() != 0:  # root writes into read-only directories
        ro = tmp_path / "ro"
        ro.mkdir(mode=0o500)
        one_line_exit_2(cli("train", "--out", ro / "run"), "cannot create the run directory")


# ----------------------------------------------------------------------------- damaged run files


def _damage(out: Path, how: str) -> None:
    npz = out / "checkpoint.npz"
    if how == "truncated checkpoint":
        data = npz.read_bytes()
        npz.write_bytes(data[: len(data) // 2])
    elif how == "empty checkpoint":
        npz.write_bytes(b"")
    elif how == "random bytes":
        npz.write_bytes(np.random.default_rng(0).bytes(4096))
    elif how == "no config.json":
        (out / "config.json").unlink()
    elif how == "config.json a list":
        (out / "config.json").write_text("[1, 2]")
    elif how == "config.json invalid":
        (out / "config.json").write_text("{not json")
    elif how in ("lqr section a number", "sampler section a string"):
        config = json.loads((out / "config.json").read_text())
        config.update({"lqr": 5} if how.startswith("lqr") else {"sampler": "x"})
        (out / "config.json").write_text(json.dumps(config))
    elif how == "last metrics row cut":
        text = (out / "metrics.csv").read_text()
        (out / "metrics.csv").write_text(text[:len(text.rstrip("\n").rsplit("\n", 1)[0]) + 12] + "\n")
    elif how == "metrics cell not a number":  # an edited file: it would fail later, in the plot
        lines = (out / "metrics.csv").read_text().splitlines()
        header, cells = lines[0].split(","), lines[1].split(",")
        cells[header.index("metric")] = "abc"
        (out / "metrics.csv").write_text("\n".join([lines[0], ",".join(cells), *lines[2:]]) + "\n")
    elif how in ("no wall_s", "no __meta__"):
        with np.load(npz) as data:
            arrays = {k: data[k] for k in data.files}
        meta = json.loads(str(arrays.pop("__meta__")))
        if how == "no wall_s":
            del meta["wall_s"]
            arrays["__meta__"] = np.asarray(json.dumps(meta))
        else:
            (out / "checkpoint.json").unlink()
        np.savez(npz, **arrays)


@pytest.mark.parametrize("how,needle", [
    ("truncated checkpoint", "checkpoint.npz is not a readable npz archive"),
    ("empty checkpoint", "checkpoint.npz is not a readable npz archive"),
    ("random bytes", "checkpoint.npz is not a readable npz archive"),
    ("no config.json", "has a run's files but no config.json"),
    ("config.json a list", "config.json holds a JSON list"),
    ("config.json invalid", "config.json is not valid JSON"),
    ("last metrics row cut", "metrics.csv: the row of iteration 1 has "),
    ("metrics cell not a number", "metrics.csv, line 2: column 'metric' holds 'abc', not a number"),
    ("no wall_s", "no valid wall_s"),
    ("no __meta__", "has no metadata"),
])
def test_damaged_run_files_are_one_line_naming_the_file(one_iteration, tmp_path, how, needle):
    out = copy_run(one_iteration, tmp_path / "run")
    _damage(out, how)
    before = snapshot(out)
    line = one_line_exit_2(cli("train", "--iterations", "2", "--out", out), needle)
    assert "pickle" not in line  # never suggest an unsafe load
    assert snapshot(out) == before


@pytest.mark.parametrize("how,needle", [("truncated checkpoint", "not a readable npz archive"),
                                        ("config.json a list", "holds a JSON list"),
                                        ("lqr section a number", "not a valid run configuration: lqr is 5, not an "
                                                                 "object of settings"),
                                        ("sampler section a string", 'sampler is "x", not an object of settings')])
def test_render_of_a_damaged_run_is_one_line(one_iteration, tmp_path, how, needle):
    out = copy_run(one_iteration, tmp_path / "run")
    _damage(out, how)
    one_line_exit_2(cli("render", "--run", out, "--out", tmp_path / "v.gif", "--width", 32, "--height", 32), needle)


# ----------------------------------------------------------------------------- messages and settings


@pytest.mark.parametrize("args,needle", [
    (["--lqr.max-step-mult", "nan"], "lqr.max_step_mult=nan is not a finite number"),
    (["--lqr.init-gain", "inf"], "lqr.init_gain=inf is not a finite number"),
    (["--lqr.init-var", "inf"], "lqr.init_var=inf is not a finite number"),
    (["--lqr.init", "pd", "--lqr.init-vel-mult", "nan"], "lqr.init_vel_mult=nan is not a finite number"),
    (["--lqr.dynamics-reg", "nan"], "lqr.dynamics_reg=nan is not a finite number"),
    (["--lqr.dynamics-reg", "-1"], "lqr.dynamics_reg=-1.0 is out of range"),
    (["--lqr.dynamics-reg", "inf"], "lqr.dynamics_reg=inf is not a finite number"),
    (["--lqr.prior-strength", "inf"], "lqr.prior_strength=inf is not a finite number"),
    (["--seed", str(2**63)], "seed=9223372036854775808 is out of range"),
    (["--seed", "-1"], "seed=-1 is out of range"),
    (["--task-options", "wu=inf"], "wu=inf is not finite"),
    (["--task-options", "wp=-inf"], "wp=-inf is not finite"),
    (["--task-options", "alpha=-1"], "alpha=-1.0 is out of range; allowed: > 0"),
    (["--task-options", "wu=-1"], "wu=-1.0 is out of range; allowed: >= 0"),
    (["--task-options", "l2=-1"], "l2=-1.0 is out of range"),
    (["--task-options", "wp_final=-1"], "wp_final=-1.0 is out of range"),
    (["--lqr.samples", "1000000000"], "needs about"),
    (["--lqr.samples", "10000000"], "needs about"),
    (["--task-options", "T=100000"], "needs about"),
    (["--algo", "cem-net", "--task-options", "T=1000000000000"], "an iteration of cem-net on reacher2d-v0 (T="),
    (["--algo", "rwr-net", "--rwr-net.samples", "1000000000"], "needs about"),
    (["--algo", "ilqg", "--task-options", "T=1000000000000"], "an iteration of ilqg on reacher2d-v0 (T="),
    (["--algo", "gps", "--gps.policy.width", "60000"], "policy.width=60000, policy.depth=2, policy.batch_size=128) "
                                                       "needs about"),
    (["--algo", "trpo", "--trpo.width", "60000"], "width=60000"),
    (["--algo", "mdgps", "--mdgps.policy.width", "100000000"], "policy.width=100000000 is out of range; allowed: "
                                                                 "in [1, 65536]"),
    (["--iterations", "100000000"], "iterations=100000000 is out of range; allowed: in [1, 10000000]"),
    (["--lqr.init-gain", "1e300"], "lqr.init_gain=1e+300 is out of range; allowed: in [1e-8, 1e6]"),
    (["--lqr.init-gain", "1e-100"], "lqr.init_gain=1e-100 is out of range; allowed: in [1e-8, 1e6]"),
    (["--algo", "trpo", "--trpo.init-log-std", "500"], "trpo.init_log_std=500.0 is out of range"),
    (["--resume", "maybe"], "unexpected argument 'maybe': every setting is an option, --NAME VALUE"),
    (["--seed", "abc"], "--seed='abc' is not valid; allowed: an integer"),
    (["--sampler.backend", "x"], "invalid choice 'x' for argument '--sampler.backend'. Expected one of"),
])
def test_bad_settings_are_refused_before_the_run_starts(tmp_path, args, needle):
    out = tmp_path / "run"
    t0 = time.monotonic()
    args = ["--iterations", "1", *args] if "--iterations" not in args else args
    one_line_exit_2(cli("train", "--out", out, *args), needle)
    assert not out.exists() or not any(out.iterdir())
    assert time.monotonic() - t0 < 60


def test_a_resume_with_other_settings_names_them(one_iteration, tmp_path):
    out = copy_run(one_iteration, tmp_path / "run")
    before = snapshot(out)
    one_line_exit_2(cli("train", "--iterations", "2", "--out", out, "--lqr.kl-step", "2"),
                    "different configuration (lqr.kl_step: 1.0 -> 2.0)")
    assert snapshot(out) == before


def test_a_task_option_added_since_the_run_started_resumes_at_its_default(one_iteration, tmp_path):
    """A config.json written before a task option existed (its key absent) resumes while the
    option holds its default; the same key saved with another value is a difference."""
    from policysearch.run import ConfigMismatchError

    out = copy_run(one_iteration, tmp_path / "run")
    config = json.loads((out / "config.json").read_text())
    del config["task_config"]["alpha"]  # as if reacher2d's alpha option were added after this run
    (out / "config.json").write_text(json.dumps(config))
    train(TrainConfig(iterations=2, out=out, resume=True, **FAST))
    assert [r["iteration"] for r in read_metrics(out / "metrics.csv")] == ["1", "2"]

    config = json.loads((out / "config.json").read_text())
    config["task_config"]["alpha"] = 2 * config["task_config"]["alpha"]
    (out / "config.json").write_text(json.dumps(config))
    with pytest.raises(ConfigMismatchError, match=r"task_config\.alpha: 2e-05 -> 1e-05"):
        train(TrainConfig(iterations=3, out=out, resume=True, **FAST))


def test_a_missing_task_option_compares_as_the_tasks_own_default_not_its_fields(tmp_path):
    """peg2d builds PegConfig(ramp=0.5), whose field default is 2: a config.json without ramp
    resumes at the task's 0.5 and is refused at 2 (which would change the cost)."""
    from policysearch import tasks
    from policysearch.run import ConfigMismatchError

    own = tasks.default_config("peg2d").ramp
    field = next(f.default for f in dataclasses.fields(tasks.default_config("peg2d")) if f.name == "ramp")
    assert own != field  # what the test is about
    out = tmp_path / "peg"
    train(TrainConfig(task="peg2d", task_options=("T=5",), algo="lqr", iterations=1, out=out))
    config = json.loads((out / "config.json").read_text())
    del config["task_config"]["ramp"]
    (out / "config.json").write_text(json.dumps(config))
    with pytest.raises(ConfigMismatchError, match=rf"task_config\.ramp: \(unset\) -> {field}"):
        train(TrainConfig(task="peg2d", task_options=("T=5", f"ramp={field}"), algo="lqr",
                          iterations=2, out=out, resume=True))
    train(TrainConfig(task="peg2d", task_options=("T=5",), algo="lqr", iterations=2, out=out,
                      resume=True))
    assert len(read_metrics(out / "metrics.csv")) == 2


def test_an_invalid_mujoco_gl_stops_rendering_only(tmp_path):
    env = dict(os.environ, MUJOCO_GL="bogus")
    r = cli("train", "--iterations", "1", "--out", tmp_path / "run", env=env)
    assert r.returncode == 0, r.stderr[-2000:]
    one_line_exit_2(cli("render", "--out", tmp_path / "v.gif", env=env), "MUJOCO_GL='bogus' is not valid")


def test_render_of_a_reward_only_task_says_why(tmp_path):
    one_line_exit_2(cli("render", "--task", "gym:Hopper-v5", "--out", tmp_path / "v.gif"), "needs a task with")


def test_a_run_directory_cannot_make_render_import_code(one_iteration, tmp_path):
    marker = tmp_path / "imported"
    evil = tmp_path / "evil.py"
    evil.write_text(f"open({str(marker)!r}, 'w').close()\n")
    for task in (f"{evil}:Task", "gym:evil_module_xyz:Env"):
        out = copy_run(one_iteration, tmp_path / f"run-{len(task)}")
        config = json.loads((out / "config.json").read_text())
        (out / "config.json").write_text(json.dumps({**config, "task": task}))
        one_line_exit_2(cli("render", "--run", out, "--out", tmp_path / "v.gif"), "imports code")
        one_line_exit_2(cli("eval", out), "imports code")
        assert not marker.exists()


def _interrupt(cmd, wait_for, tmp_path, sig=signal.SIGINT):
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while not wait_for() and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.02)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=120)
    return proc.returncode, err


def test_ctrl_c_is_one_line_that_says_what_is_saved(tmp_path):
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "policysearch.cli", "train", "--iterations", "50", "--out", str(out)]
    t0 = time.monotonic()
    code, err = _interrupt(cmd, lambda: time.monotonic() - t0 > 0.8, tmp_path)  # during start-up (imports)
    assert code == 130 and "Traceback" not in err and len(err.strip().splitlines()) == 1, err
    code, err = _interrupt(cmd, lambda: (out / "checkpoint.npz").is_file(), tmp_path)
    assert code == 130 and "Traceback" not in err, err
    assert len(err.strip().splitlines()) == 1 and " saved in " in err and "rerun the same command" in err, err
    other = tmp_path / "other"  # a scheduler's stop (SIGTERM): the same line, exit code 143
    code, err = _interrupt(cmd[:-1] + [str(other)], lambda: (other / "checkpoint.npz").is_file(), tmp_path,
                           signal.SIGTERM)
    assert code == 143 and "Traceback" not in err and " saved in " in err, err
    r = cli("train", "--iterations", "2", "--out", out)
    assert r.returncode == 0, r.stderr[-2000:]


@pytest.mark.parametrize("saved, target, want", [
    (1, 50, "interrupted; iteration 1 is saved in runs/x; rerun the same command to resume"),
    (7, 50, "interrupted; iterations 1-7 are saved in runs/x; rerun the same command to resume"),
    (50, 50, "interrupted after the last iteration; iterations 1-50 are saved in runs/x: the run is complete"),
])
def test_the_interrupt_line_counts_what_is_saved_and_whether_anything_is_left(monkeypatch, saved, target, want):
    from policysearch import run

    monkeypatch.setitem(run._ACTIVE, "out", Path("runs/x"))
    monkeypatch.setitem(run._ACTIVE, "saved", saved)
    monkeypatch.setitem(run._ACTIVE, "target", target)
    assert run.interrupt_message() == want


def test_ctrl_c_while_stderr_is_redirected_still_says_so():
    """Option parsing captures stderr; a Ctrl-C landing there still prints its line (it once
    exited 130 silently, a timing-dependent failure of the test above)."""
    code = ("import contextlib, io\n"
            "from policysearch import cli\n"
            "with contextlib.redirect_stderr(io.StringIO()):\n"
            "    cli._on_interrupt(2, None)\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 130 and r.stderr.strip() == "policysearch: interrupted", r.stderr


def test_ctrl_c_before_the_first_iteration_says_nothing_was_saved(tmp_path):
    out = tmp_path / "run"
    cmd = [sys.executable, "-m", "policysearch.cli", "train", "--iterations", "50", "--out", str(out)]
    code, err = _interrupt(cmd, lambda: (out / "config.json").is_file(), tmp_path)
    assert code == 130 and "Traceback" not in err, err
    if not (out / "checkpoint.npz").exists():  # interrupted before iteration 1 completed, as intended
        assert "nothing was saved" in err, err


def test_a_run_prints_nothing_on_stderr(tmp_path):
    r = cli("train", "--iterations", "1", "--out", tmp_path / "run")
    assert r.returncode == 0 and r.stderr.strip() == "", r.stderr


# ----------------------------------------------------------------------------- the library


def test_step_refuses_a_state_and_trajectories_of_another_task():
    from policysearch import tasks
    from policysearch.sampler import LockstepSampler

    cfg = lqr_flm.Config()
    reacher, point = tasks.make("reacher2d"), tasks.make("pointmass")
    state = lqr_flm.init(cfg, reacher, jax.random.PRNGKey(0))
    sampler = LockstepSampler()
    traj = sampler.sample(reacher, lqr_flm.policy(cfg, state, reacher), reacher.train_conditions, 5,
                          jax.random.PRNGKey(1))
    with pytest.raises(ValueError, match="pointmass-v0 needs"):
        lqr_flm.step(cfg, point, state, traj)
    short = traj._replace(X=traj.X[:, :, :10])
    with pytest.raises(ValueError, match="T \\(steps\\) = 10"):
        lqr_flm.step(cfg, reacher, state, short)


@pytest.mark.parametrize("n", [0, -1, 2.5, True])
def test_sampler_refuses_bad_rollout_counts(n):
    from policysearch import tasks
    from policysearch.sampler import LockstepSampler

    task = tasks.make("reacher2d")
    state = lqr_flm.init(lqr_flm.Config(), task, jax.random.PRNGKey(0))
    with pytest.raises(ValueError, match="n \\(rollouts per condition\\) must be a positive integer"):
        LockstepSampler().sample(task, lqr_flm.policy(lqr_flm.Config(), state, task), task.train_conditions, n,
                                 jax.random.PRNGKey(0))


def test_sampler_refuses_controllers_of_other_conditions_or_sizes():
    from policysearch import tasks
    from policysearch.sampler import LockstepSampler

    reacher, point = tasks.make("reacher2d"), tasks.make("pointmass")
    state = lqr_flm.init(lqr_flm.Config(), reacher, jax.random.PRNGKey(0))
    policy = lqr_flm.policy(lqr_flm.Config(), state, reacher)
    with pytest.raises(ValueError, match="1 conditions"):
        LockstepSampler().sample(reacher, policy, reacher.train_conditions[:1], 2, jax.random.PRNGKey(0))
    with pytest.raises(ValueError, match="dX=4"):
        LockstepSampler().sample(point, policy, point.train_conditions[:2], 2, jax.random.PRNGKey(0))


def test_task_options_of_the_wrong_type_are_refused():
    from policysearch import tasks

    with pytest.raises(InputError, match="wu=None of reacher2d-v0 is not a float"):
        tasks.make("reacher2d", {"wu": None})
    with pytest.raises(InputError, match="T=2.5 of reacher2d-v0 is not a int"):
        tasks.make("reacher2d", {"T": 2.5})


def test_one_condition_trains(tmp_path):
    out = train(TrainConfig(task="swimmer", task_options=("train=1", "T=20"), iterations=1, out=tmp_path / "r"))
    rows = read_metrics(out / "metrics.csv")
    assert len(rows) == 1 and "cond0/cost" in rows[0] and "cond1/cost" not in rows[0]


def test_a_non_finite_initial_controller_is_refused_before_iteration_1(tmp_path, monkeypatch):
    """A task's own initial controller with a NaN gain (settings alone cannot make one now)."""
    from policysearch import local_lqr

    made = local_lqr.initial_controller

    def nan_gains(config, task, condition):
        ctrl = made(config, task, condition)
        return ctrl._replace(K=np.full(np.shape(ctrl.K), np.nan))

    monkeypatch.setattr(local_lqr, "initial_controller", nan_gains)
    out = tmp_path / "run"
    with pytest.raises(InputError, match="the initial state has non-finite values in traj.ctrl.K"):
        train(TrainConfig(iterations=1, out=out, **FAST))
    assert not (out / "checkpoint.npz").exists()


def test_a_full_disk_at_the_checkpoint_leaves_a_directory_that_resumes(tmp_path, monkeypatch):
    """The row of an iteration whose checkpoint could not be written is taken back, so the same
    command, once there is space, runs (not 'results without a checkpoint')."""
    out = tmp_path / "run"
    real_save = checkpoint.save

    def full_disk(*args, **kwargs):
        raise rundir.RunDirError(f"cannot write {out / 'checkpoint.npz'}: No space left on device")

    monkeypatch.setattr(checkpoint, "save", full_disk)
    with pytest.raises(rundir.RunDirError, match="No space left on device"):
        train(TrainConfig(iterations=1, out=out, **FAST))
    assert read_metrics(out / "metrics.csv") == []
    monkeypatch.setattr(checkpoint, "save", real_save)
    train(TrainConfig(iterations=1, out=out, **FAST))
    assert len(read_metrics(out / "metrics.csv")) == 1


def test_an_interrupt_during_the_checkpoint_waits_for_the_count():
    """A SIGINT that arrives while the checkpoint and its count are written is handled after
    both, so the message never says fewer iterations than the checkpoint holds."""
    from policysearch import run as run_module

    seen = []

    def handler(signum, frame):
        if run_module.defer_interrupt():
            seen.append("deferred")
            return
        seen.append(run_module._ACTIVE["saved"])

    old = signal.signal(signal.SIGINT, handler)
    try:
        run_module._ACTIVE["saved"] = 3
        with run_module._interrupts_deferred():
            signal.raise_signal(signal.SIGINT)  # as if Ctrl-C came half-way through the checkpoint write
            run_module._ACTIVE["saved"] = 4
        assert seen == ["deferred", 4]
        signal.raise_signal(signal.SIGINT)  # outside the block: handled at once
        assert seen == ["deferred", 4, 4]
    finally:
        signal.signal(signal.SIGINT, old)
        run_module._ACTIVE.update(saved=0, deferring=False, pending=0)


def test_a_deferred_sigterm_comes_back_as_sigterm():
    """A scheduler's stop deferred during the checkpoint write is raised again as itself (the
    command then exits 143, not Ctrl-C's 130)."""
    from policysearch import run as run_module

    seen = []

    def handler(signum, frame):
        if run_module.defer_interrupt(signum):
            seen.append("deferred")
            return
        seen.append(signum)

    old = {sig: signal.signal(sig, handler) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        with run_module._interrupts_deferred():
            signal.raise_signal(signal.SIGTERM)
        assert seen == ["deferred", signal.SIGTERM]
    finally:
        for sig, h in old.items():
            signal.signal(sig, h)
        run_module._ACTIVE.update(saved=0, deferring=False, pending=0)
