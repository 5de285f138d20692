"""End-to-end: learning on reacher2d, determinism, exact resume, run files."""

import json

import numpy as np
import pytest

from policysearch import checkpoint
from policysearch.run import TrainConfig, metric_columns_equal, read_metrics, train

LQR_COLUMNS = ("iteration", "samples", "env_steps", "wall_s", "cost", "metric", "eta", "step_mult", "kl", "events")
"""The leading metrics.csv columns of the LQR family (a contract users' scripts rely on)."""


def test_lqr_reaches_every_target_within_10_iterations(reacher_run):
    rows = read_metrics(reacher_run / "metrics.csv")
    assert len(rows) == 10
    # 5 samples per condition per iteration, 2 conditions.
    assert [int(r["samples"]) for r in rows] == [10 * (i + 1) for i in range(10)]
    last = rows[-1]
    for m in range(2):
        assert float(last[f"cond{m}/metric"]) < 0.05, last
    # The cost went down by a large factor.
    assert float(last["cost"]) < 0.3 * float(rows[0]["cost"])


def test_run_directory_contents(reacher_run):
    cfg = json.loads((reacher_run / "config.json").read_text())
    assert cfg["task"] == "reacher2d-v0" and cfg["lqr"]["samples"] == 5
    header = list(read_metrics(reacher_run / "metrics.csv")[0])
    assert tuple(header[: len(LQR_COLUMNS)]) == LQR_COLUMNS
    assert (reacher_run / "learning_curve.png").stat().st_size > 10_000
    assert checkpoint.exists(reacher_run / "checkpoint")


def test_same_seed_gives_identical_metrics(reacher_run, tmp_path):
    train(TrainConfig(iterations=3, seed=0, out=tmp_path / "again"))
    a = read_metrics(reacher_run / "metrics.csv")[:3]
    b = read_metrics(tmp_path / "again" / "metrics.csv")
    assert metric_columns_equal(a, b)
    train(TrainConfig(iterations=3, seed=1, out=tmp_path / "other"))
    c = read_metrics(tmp_path / "other" / "metrics.csv")
    assert not metric_columns_equal(a, c)


def test_killed_run_resumes_exactly(reacher_run, tmp_path):
    out = tmp_path / "resumed"
    train(TrainConfig(iterations=2, seed=0, out=out))
    # A run killed after iteration 2 may have written a partial row for iteration 3:
    with open(out / "metrics.csv", "a") as fh:
        fh.write("3,30,1500,1.0,999,999\n")
    train(TrainConfig(iterations=4, seed=0, out=out))
    a = read_metrics(reacher_run / "metrics.csv")[:4]
    b = read_metrics(out / "metrics.csv")
    assert metric_columns_equal(a, b)
    assert float(b[-1]["wall_s"]) > float(b[1]["wall_s"])


def test_resume_refuses_a_different_configuration(tmp_path):
    out = tmp_path / "run"
    train(TrainConfig(iterations=1, seed=0, out=out))
    with pytest.raises(ValueError, match="different configuration"):
        train(TrainConfig(iterations=2, seed=5, out=out))


def test_checkpoint_roundtrip_is_exact(reacher_run):
    from policysearch import tasks
    from policysearch.algos import lqr_flm
    import jax

    task = tasks.make("reacher2d")
    template = lqr_flm.init(lqr_flm.Config(), task, jax.random.PRNGKey(123))
    state, meta = checkpoint.load(reacher_run / "checkpoint", template)
    assert int(state.iteration) == 10 and meta["iteration"] == 10
    checkpoint.save(reacher_run / "copy", state, meta)
    again, _ = checkpoint.load(reacher_run / "copy", template)
    for a, b in zip(jax.tree.leaves(state), jax.tree.leaves(again)):
        np.testing.assert_array_equal(a, b)
    with np.load(reacher_run / "checkpoint.npz", allow_pickle=False) as z:
        assert "traj.ctrl.K" in z and z["traj.ctrl.K"].shape == (2, task.T, task.dU, task.dX)
    # The metadata lives in the npz itself: a stale or missing JSON copy (a kill between the
    # two writes) cannot pair new arrays with old metadata.
    (reacher_run / "copy.json").write_text(json.dumps({"iteration": 3, "wall_s": 0.0}))
    _, meta_again = checkpoint.load(reacher_run / "copy", template)
    assert meta_again == meta
    (reacher_run / "copy.json").unlink()
    assert checkpoint.exists(reacher_run / "copy") and checkpoint.load(reacher_run / "copy", template)[1] == meta


def test_no_pd_stop_ends_the_run_with_condition_and_step_and_saves_state(tmp_path, monkeypatch):
    """no_pd="stop": a condition without a positive-definite update in iteration 2 stops the
    run with a RunError naming it and its time step; iteration 1 stays saved."""
    from policysearch import local_lqr
    from policysearch.algos import lqr_flm
    from policysearch.run import RunError

    real = local_lqr.update
    calls = {"n": 0}

    def failing_on_second_iteration(*args, **kw):
        calls["n"] += 1
        state, info = real(*args, **kw)
        if calls["n"] == 2:
            info = info._replace(status=info.status.at[0].set(local_lqr.NO_PD), fail_t=info.fail_t.at[0].set(7))
        return state, info

    monkeypatch.setattr(local_lqr, "update", failing_on_second_iteration)
    out = tmp_path / "run"
    with pytest.raises(RunError, match=r"iteration 2: condition 0 \(train0\).*time step 7"):
        train(TrainConfig(iterations=3, seed=0, out=out, algo_config=lqr_flm.Config(no_pd="stop")))
    state_meta = json.loads((out / "checkpoint.json").read_text())
    assert state_meta["iteration"] == 1
    assert len(read_metrics(out / "metrics.csv")) == 1


def test_resume_names_the_settings_that_differ(tmp_path):
    from policysearch.algos import lqr_flm

    out = tmp_path / "run"
    train(TrainConfig(iterations=1, seed=0, out=out))
    before = (out / "config.json").read_text(), (out / "metrics.csv").read_text()
    with pytest.raises(ValueError, match=r"different configuration \(lqr.kl_step: 1.0 -> 2.0\)"):
        train(TrainConfig(iterations=2, seed=0, out=out, algo_config=lqr_flm.Config(kl_step=2.0)))
    assert ((out / "config.json").read_text(), (out / "metrics.csv").read_text()) == before  # nothing overwritten
    saved = json.loads(before[0])
    assert "mdgps" not in saved and saved["lqr"]["kl_step"] == 1.0  # other algorithms' settings play no part


def test_a_setting_added_after_the_run_started_resumes_at_its_default(tmp_path):
    from policysearch.algos import lqr_flm

    out = tmp_path / "run"
    train(TrainConfig(iterations=1, seed=0, out=out))
    saved = json.loads((out / "config.json").read_text())
    del saved["lqr"]["dual_iters"]  # as if the run had been made before the setting existed
    (out / "config.json").write_text(json.dumps(saved))
    with pytest.raises(ValueError, match=r"lqr.dual_iters: \(unset\) -> 20"):
        train(TrainConfig(iterations=2, seed=0, out=out, algo_config=lqr_flm.Config(dual_iters=20)))
    train(TrainConfig(iterations=2, seed=0, out=out))  # the default behaves as the run did
    assert len(read_metrics(out / "metrics.csv")) == 2


def test_the_default_run_directory_names_the_task_and_the_algorithm():
    from pathlib import Path

    assert TrainConfig().out == Path("runs/reacher2d-lqr")
    assert TrainConfig(task="pointmass", algo="cem").out == Path("runs/pointmass-cem")
    assert TrainConfig(task="gym:Hopper-v5", algo="trpo").out == Path("runs/gym-Hopper-v5-trpo")
    assert TrainConfig(task="pointmass", out=Path("elsewhere")).out == Path("elsewhere")
    assert TrainConfig(task="./my_task.py:Arm").out == Path("runs/my_task.py-Arm-lqr")  # not a hidden directory


def test_a_run_of_an_older_task_version_says_how_to_resume_it(tmp_path):
    from policysearch.run import ConfigMismatchError

    out = tmp_path / "old"
    train(TrainConfig(task="peg2d-v0", task_options=("T=10",), iterations=1, out=out))
    with pytest.raises(ConfigMismatchError, match=r"holds a run of peg2d-v0, and --task peg2d is now peg2d-v2; "
                                                  r"pass --task peg2d-v0 to resume it"):
        train(TrainConfig(task="peg2d", task_options=("T=10",), iterations=2, out=out))
    train(TrainConfig(task="peg2d-v0", task_options=("T=10",), iterations=2, out=out))
    assert len(read_metrics(out / "metrics.csv")) == 2
