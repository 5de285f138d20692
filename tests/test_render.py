"""Recorded physics states replay a rollout exactly, and runs render to video."""

import os

import imageio.v2 as imageio
import jax
import mujoco
import numpy as np
import pytest

from policysearch import render as rendering
from policysearch import tasks
from policysearch.tasks.base import Physics
from policysearch.algos import lqr_flm
from policysearch.run import RenderConfig, render
from policysearch.sampler import RECORD_SPEC, LockstepSampler


def test_recorded_states_reproduce_the_rollout():
    task = tasks.make("reacher2d")
    state = lqr_flm.init(lqr_flm.Config(), task, jax.random.PRNGKey(0))
    conds = task.train_conditions
    traj = LockstepSampler().sample(task, lqr_flm.policy(None, state, task), conds, 2, jax.random.PRNGKey(4), record=True)
    spec = RECORD_SPEC
    for m, cond in enumerate(conds):
        model = task.model(cond)
        data = mujoco.MjData(model)
        task.reset(model, data, cond)
        for t in (0, 13, task.T - 1):
            mujoco.mj_setState(model, data, traj.physics[m, 1, t], spec)
            mujoco.mj_forward(model, data)
            x = task.state(Physics.of([data]), cond)[0]
            np.testing.assert_allclose(x, traj.X[m, 1, t], rtol=1e-12, atol=1e-12)
        # Restoring a mid-rollout state and re-applying the recorded actions reproduces the rest.
        mujoco.mj_setState(model, data, traj.physics[m, 1, 20], spec)
        for t in range(20, task.T - 1):
            data.ctrl[:] = traj.U[m, 1, t]
            mujoco.mj_step(model, data, nstep=task.frame_skip)
        mujoco.mj_forward(model, data)
        x = task.state(Physics.of([data]), cond)[0]
        np.testing.assert_allclose(x, traj.X[m, 1, -1], rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("suffix", [".gif", ".mp4"])
def test_render_a_run_to_video(reacher_run, tmp_path, suffix):
    path = render(RenderConfig(out=tmp_path / f"video{suffix}", run=reacher_run, width=64, height=48))
    frames = np.stack([f for f in imageio.get_reader(path)])  # (list() trips on nframes=inf for mp4)
    task = tasks.make("reacher2d")
    assert frames.shape[0] == task.T and frames.shape[1:3] == (48, 128)  # two conditions side by side
    assert frames[0].std() > 5 and np.abs(frames[0].astype(float) - frames[-1]).mean() > 0.5  # the arm moved


def test_render_can_show_fewer_conditions_and_steps(reacher_run, tmp_path):
    path = render(RenderConfig(out=tmp_path / "short.gif", run=reacher_run, width=64, height=48, max_conditions=1,
                               max_steps=7))
    frames = np.stack([f for f in imageio.get_reader(path)])
    assert frames.shape[:3] == (7, 48, 64)  # one condition, the first 7 steps


def test_render_rejects_bad_input(tmp_path):
    with pytest.raises(ValueError, match="max_steps=-1 is out of range"):
        RenderConfig(out=tmp_path / "v.gif", max_steps=-1)
    with pytest.raises(ValueError, match="allowed: .mp4, .gif"):
        RenderConfig(out=tmp_path / "v.avi")
    with pytest.raises(ValueError, match="not a run directory"):
        render(RenderConfig(out=tmp_path / "v.gif", run=tmp_path))
    with pytest.raises(ValueError, match="record=True"):
        task = tasks.make("reacher2d")
        traj = LockstepSampler().sample(
            task, lqr_flm.policy(None, lqr_flm.init(lqr_flm.Config(), task, jax.random.PRNGKey(0)), task),
            task.train_conditions, 1, jax.random.PRNGKey(0),
        )
        rendering.frames(task, traj, task.train_conditions)


def test_a_frame_wider_than_the_models_framebuffer_renders(reacher_run, tmp_path):
    """MuJoCo's offscreen framebuffer is 640 x 480 unless the model says otherwise; a larger
    frame within RenderConfig's range enlarges it instead of failing."""
    path = render(RenderConfig(out=tmp_path / "wide.gif", run=reacher_run, width=700, height=500, max_conditions=1,
                               max_steps=2))
    frames = np.stack([f for f in imageio.get_reader(path)])
    assert frames.shape[:3] == (2, 500, 700)


@pytest.mark.parametrize("suffix", [".gif", ".mp4"])
def test_a_video_that_cannot_be_written_is_one_line(reacher_run, tmp_path, suffix):
    """Refused before imageio or ffmpeg opens it (they would print their own tracebacks)."""
    from test_rundir import cli, one_line_exit_2

    blocked = tmp_path / "dir"
    blocked.mkdir(mode=0o500)
    target = blocked / f"v{suffix}" if os.geteuid() != 0 else f"/proc/v{suffix}"  # root writes anywhere but /proc
    one_line_exit_2(cli("render", "--run", reacher_run, "--out", target, "--max-steps", 2, "--width", 32,
                        "--height", 32), f"cannot write the video {target}")
