"""Task settings from KEY=VALUE strings: parsing, errors, and runs that record and check them."""

import json

import pytest

from policysearch import tasks
from policysearch.run import TrainConfig, read_metrics, train
from policysearch.tasks.locomotion import WalkerConfig
from policysearch.tasks.reacher2d import Reacher2DConfig


def test_configure_parses_each_field_by_its_type():
    cfg = tasks.configure("walker", ["T=300", "w_speed=2.5", "healthy_z=0.7,1.9", "home_qpos=0,1.2,0,0,0,0,0,0,0"])
    assert cfg == WalkerConfig(T=300, w_speed=2.5, healthy_z=(0.7, 1.9), home_qpos=(0.0, 1.2) + (0.0,) * 7)
    assert tasks.configure("reacher2d", {"T": 80}) == Reacher2DConfig(T=80)
    assert tasks.configure("reacher2d", []) == Reacher2DConfig()
    assert tasks.configure("reacher2d", ["T=80", "T=80"]) == Reacher2DConfig(T=80)  # a repeat that agrees


@pytest.mark.parametrize(
    "items,message",
    [
        (["T"], "'T' is not KEY=VALUE"),
        (["T=5", "T=6"], "task option T is given twice, as '5' and '6'; give it once"),
        (["nope=1"], "has no option 'nope'; valid options: T, frame_skip"),
        (["T=2.5"], "T='2.5' of reacher2d-v0 is not a valid int"),
        (["frame_skip=0"], "frame_skip=0 of reacher2d-v0 is out of range; allowed: >= 1"),
        (["wu=nan"], "wu=nan is not finite; allowed: finite numbers >= 0 (task reacher2d-v0)"),
    ],
)
def test_configure_rejects_bad_items_with_one_line(items, message):
    with pytest.raises(tasks.TaskOptionError, match=message.replace("(", r"\(").replace(")", r"\)")) as info:
        tasks.configure("reacher2d", items)
    assert "\n" not in str(info.value)


def test_a_list_of_numbers_must_be_finite_while_a_range_may_be_open():
    """train_push_force (tuple[float, ...]) lists values; healthy_z (a pair) is a range."""
    with pytest.raises(tasks.TaskOptionError, match=r"train_push_force=inf,300 of .* is not finite"):
        tasks.configure("walker", ["train_push_force=inf,300", "train_push_onset=1,2"])
    assert tasks.configure("hopper", ["healthy_z=0.7,inf"]).healthy_z == (0.7, float("inf"))


def test_gymnasium_tasks_take_no_options():
    with pytest.raises(tasks.TaskOptionError, match="takes no task options"):
        tasks.make("gym:Hopper-v5", ["T=10"])


def test_options_list_every_field_with_its_default_and_doc():
    rows = {r["name"]: r for r in tasks.options("peg2d")}
    assert rows["T"]["default"] == "100" and rows["T"]["type"] == "int"
    assert "control steps" in rows["T"]["doc"]
    assert tasks.options("gym:Hopper-v5") == []


def test_a_run_uses_records_and_checks_its_task_options(tmp_path):
    out = tmp_path / "short"
    train(TrainConfig(iterations=1, out=out, task_options=("T=20", "wu=0.01")))
    saved = json.loads((out / "config.json").read_text())
    assert saved["task_options"] == ["T=20", "wu=0.01"]
    assert saved["task_config"]["T"] == 20 and saved["task_config"]["wu"] == 0.01
    row = read_metrics(out / "metrics.csv")[0]
    assert int(row["env_steps"]) == int(row["samples"]) * 20
    # The same settings written differently resume the run; other settings are refused.
    train(TrainConfig(iterations=2, out=out, task_options=("wu=1e-2", "T=20")))
    assert len(read_metrics(out / "metrics.csv")) == 2
    with pytest.raises(ValueError, match="different configuration"):
        train(TrainConfig(iterations=3, out=out, task_options=("T=30",)))


def test_render_takes_task_options_only_without_a_run(tmp_path):
    import imageio.v3 as iio

    from policysearch.run import RenderConfig, render

    # with the exploration noise: the initial controller's mean holds the arm still, and a GIF
    # merges identical frames
    path = render(RenderConfig(out=tmp_path / "short.gif", task_options=("T=6",), width=64, height=48, noise=True))
    assert iio.imread(path).shape[0] == 6  # one frame per control step
    run = tmp_path / "run"
    train(TrainConfig(iterations=1, out=run, task_options=("T=20",)))
    with pytest.raises(ValueError, match="task_options come from the run"):
        render(RenderConfig(out=tmp_path / "v.gif", run=run, task_options=("T=6",)))
    assert iio.imread(render(RenderConfig(out=tmp_path / "run.gif", run=run, width=64, height=48))).shape[0] == 20
