"""`policysearch eval`: the saved policy measured per condition, as a table or JSON."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from policysearch.config import EvalConfig, GPSConfig, PolicyConfig
from policysearch.errors import InputError
from policysearch.run import TrainConfig, evaluate, read_metrics, train


def cli(*args):
    return subprocess.run([sys.executable, "-m", "policysearch.cli", *map(str, args)], capture_output=True, text=True,
                          timeout=300)


@pytest.fixture(scope="module")
def gps_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("eval") / "gps"
    train(TrainConfig(task="reacher2d", algo="gps", iterations=2, seed=0, out=out,
                      algo_config=GPSConfig(policy=PolicyConfig(steps=300))))
    return out


def test_eval_reproduces_the_last_iterations_policy_metrics(gps_run):
    last = read_metrics(gps_run / "metrics.csv")[-1]
    result = evaluate(EvalConfig(run=gps_run))
    assert result["policy"] == "network" and result["iteration"] == 2 and not result["noise"]
    rows = {(r["split"], r["index"]): r for r in result["conditions"]}
    assert {s for s, _ in rows} == {"train", "test"}
    for (split, m), r in rows.items():
        assert r["metric"] == pytest.approx(float(last[f"policy/{split}{m}"]), rel=1e-9, abs=1e-12)
    assert result["train_metric"] == pytest.approx(float(last["policy/train_metric"]), rel=1e-9)
    noisy = evaluate(EvalConfig(run=gps_run, noise=True, episodes=3, conditions="train"))
    assert [r["split"] for r in noisy["conditions"]] == ["train", "train"]
    assert noisy["train_metric"] != result["train_metric"]


def test_eval_of_controllers_uses_their_mean_actions(tmp_path):
    out = train(TrainConfig(task="reacher2d", algo="lqr", iterations=1, seed=0, out=tmp_path / "lqr"))
    mean = evaluate(EvalConfig(run=out))
    assert mean["policy"] == "controllers" and [r["split"] for r in mean["conditions"]] == ["train", "train"]
    again = evaluate(EvalConfig(run=out, episodes=2))
    assert again["train_metric"] == pytest.approx(mean["train_metric"], rel=1e-12)  # no noise: every episode alike
    noisy = evaluate(EvalConfig(run=out, noise=True, episodes=2))
    assert noisy["train_metric"] != mean["train_metric"]
    with pytest.raises(InputError, match="has a policy for the train conditions only"):
        evaluate(EvalConfig(run=out, conditions="test"))


def test_eval_of_a_task_without_test_conditions_says_so(tmp_path):
    out = train(TrainConfig(task="swimmer", task_options=("test=0", "T=20"), algo="gps", iterations=1, out=tmp_path / "s",
                            algo_config=GPSConfig(policy=PolicyConfig(steps=50))))
    with pytest.raises(InputError, match="has no test conditions"):
        evaluate(EvalConfig(run=out, conditions="test"))
    assert [r["split"] for r in evaluate(EvalConfig(run=out))["conditions"]] == ["train", "train"]


def test_eval_command_prints_a_table_or_json_and_refuses_what_is_not_a_run(gps_run, tmp_path):
    r = cli("eval", gps_run)
    assert r.returncode == 0 and "train0" in r.stdout and "test1" in r.stdout and "the network" in r.stdout, r.stderr
    r = cli("eval", gps_run, "--conditions", "test", "--json")
    assert r.returncode == 0, r.stderr
    data = json.loads(r.stdout)
    assert [c["split"] for c in data["conditions"]] == ["test", "test"] and "test_metric" in data
    (tmp_path / "empty").mkdir()
    broken = tmp_path / "broken"
    broken.mkdir()
    for name in ("config.json", "checkpoint.npz"):
        (broken / name).write_bytes((gps_run / name).read_bytes()[:100])
    edited = tmp_path / "edited"  # config.json edited by hand: a task that is not a name
    edited.mkdir()
    (edited / "checkpoint.npz").write_bytes((gps_run / "checkpoint.npz").read_bytes())
    (edited / "config.json").write_text(json.dumps({**json.loads((gps_run / "config.json").read_text()), "task": 5}))
    for args, needle in ((["eval", tmp_path / "nope"], "is not a run directory"),
                         (["eval", tmp_path / "empty"], "is not a run directory"),
                         (["eval", broken], "is not valid JSON"),
                         (["eval", broken], "train the run again"),  # not train's --no-resume
                         (["eval", edited], "has no valid 'task' (a name; got 5)"),
                         (["eval"], "eval needs a run directory"),
                         (["eval", gps_run, "--episodes", "0"], "episodes=0 is out of range"),
                         (["eval", gps_run, "--conditions", "val"], "val")):
        r = cli(*args)
        lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
        assert r.returncode == 2 and "Traceback" not in r.stderr and len(lines) == 1 and needle in lines[0], r.stderr


def test_render_shows_the_network_on_the_test_conditions(gps_run, tmp_path):
    r = cli("render", "--run", gps_run, "--conditions", "test", "--out", tmp_path / "t.gif", "--width", 32,
            "--height", 32)
    assert r.returncode == 0 and "2 test conditions" in r.stdout.replace("\n", " "), r.stderr
    assert (tmp_path / "t.gif").stat().st_size > 0
    lqr_run = train(TrainConfig(task="reacher2d", algo="lqr", iterations=1, out=tmp_path / "lqr"))
    r = cli("render", "--run", lqr_run, "--conditions", "test", "--out", tmp_path / "u.gif")
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode == 2 and len(lines) == 1 and "train conditions only" in lines[0], r.stderr


def test_eval_samples_many_episodes_in_chunks_with_the_same_result(tmp_path, monkeypatch):
    import policysearch.run as run

    out = train(TrainConfig(task="reacher2d", algo="lqr", iterations=1, seed=0, out=tmp_path / "lqr"))
    whole = evaluate(EvalConfig(run=out, noise=True, episodes=4))
    monkeypatch.setattr(run, "EVAL_CHUNK", 4)  # one chunk: the key itself, as before chunks existed
    assert evaluate(EvalConfig(run=out, noise=True, episodes=4)) == whole
    monkeypatch.setattr(run, "EVAL_CHUNK", 3)  # chunks of 3 and 1 episodes
    chunked = evaluate(EvalConfig(run=out, noise=True, episodes=4))
    assert chunked == evaluate(EvalConfig(run=out, noise=True, episodes=4))  # deterministic
    assert chunked["train_metric"] != whole["train_metric"]  # the second chunk's noise is its own
    assert chunked["train_metric"] == pytest.approx(whole["train_metric"], rel=0.5)
    mean = evaluate(EvalConfig(run=out, episodes=5))  # no noise: chunks of 3 and 2 episodes alike
    monkeypatch.setattr(run, "EVAL_CHUNK", 100)
    metrics = lambda r: [c["metric"] for c in r["conditions"]]  # noqa: E731
    assert metrics(evaluate(EvalConfig(run=out, episodes=5))) == pytest.approx(metrics(mean), rel=1e-12)
    # a task's extras are averaged per episode across unequal chunks (3 + 1), not per chunk: an extra
    # that copies the metric equals it; a scalar extra counts for each of its chunk's episodes
    import numpy as np

    from policysearch import tasks

    cls = type(tasks.make("reacher2d"))
    monkeypatch.setattr(cls, "metric_extras", lambda self, X, U, c: {"copy": np.asarray(self.metric(X, U, c)),
                                                                     "one": 1.0})
    monkeypatch.setattr(run, "EVAL_CHUNK", 3)
    rows = evaluate(EvalConfig(run=out, noise=True, episodes=4))["conditions"]
    assert [r["copy"] for r in rows] == pytest.approx([r["metric"] for r in rows], rel=1e-12)
    assert [r["one"] for r in rows] == [1.0] * len(rows)


def test_eval_and_render_refuse_a_checkpoint_whose_policy_holds_nan(gps_run, tmp_path):
    import numpy as np

    lqr_run = train(TrainConfig(task="reacher2d", algo="lqr", iterations=1, seed=0, out=tmp_path / "lqr"))
    for run, array in ((lqr_run, "traj.ctrl.K"), (gps_run, None)):
        bad = tmp_path / f"nan-{run.name}"
        bad.mkdir()
        (bad / "config.json").write_bytes((run / "config.json").read_bytes())
        with np.load(run / "checkpoint.npz") as z:
            arrays = {k: z[k] for k in z.files}
        name = array or next(k for k in arrays if k.startswith("policy") and arrays[k].ndim == 2)
        arrays[name] = np.full_like(arrays[name], np.nan)
        np.savez(bad / "checkpoint.npz", **arrays)
        for args in (["eval", bad], ["render", "--run", bad, "--out", tmp_path / "v.gif"]):
            r = cli(*args)
            lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
            assert r.returncode == 2 and "Traceback" not in r.stderr and len(lines) == 1, r.stderr
            assert "NaN or inf" in lines[0] and "checkpoint is damaged" in lines[0], lines
