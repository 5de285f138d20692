"""Gymnasium MuJoCo ids as reward-only tasks, with exact state save/restore."""

import numpy as np
import pytest

from policysearch import tasks
from policysearch.run import TrainConfig, train
from policysearch.tasks.gym_adapter import GymTask, NotMujocoError


@pytest.mark.parametrize("env_id", ["Hopper-v5", "Swimmer-v5"])
def test_restored_state_continues_bit_for_bit(env_id):
    task = tasks.make(f"gym:{env_id}")
    assert isinstance(task, GymTask) and task.id == f"gym:{env_id}"
    rng = np.random.default_rng(0)
    task.reset(seed=0)
    for _ in range(20):
        task.step(rng.uniform(task.action_low, task.action_high))
    saved = task.get_state()
    actions = rng.uniform(task.action_low, task.action_high, size=(30, task.dU))
    first = [task.step(a) for a in actions]
    # Perturb the simulator, then restore and replay the same actions.
    task.reset(seed=123)
    task.step(actions[0])
    obs = task.set_state(saved)
    np.testing.assert_array_equal(obs, task.set_state(saved))
    again = [task.step(a) for a in actions]
    for a, b in zip(first, again):
        np.testing.assert_array_equal(a.obs, b.obs)
        assert a.reward == b.reward and a.terminated == b.terminated
    assert task.t == 50
    task.close()


def test_describe_and_bad_ids():
    task = tasks.make("gym:Hopper-v5")
    d = task.describe()
    assert (d["dO"], d["dU"], d["T"]) == (11, 3, 1000)
    with pytest.raises(NotMujocoError, match="not a MuJoCo environment"):
        tasks.make("gym:CartPole-v1")
    with pytest.raises(NotMujocoError, match="unknown Gymnasium id gym:Nope-v1"):
        tasks.make("gym:Nope-v1")
    with pytest.raises(ValueError, match="state for gym:Hopper-v5 must have shape"):
        task.set_state(np.zeros(3))


def test_cost_based_algorithm_rejects_a_reward_only_task(tmp_path):
    with pytest.raises(ValueError, match="needs a task with a differentiable cost"):
        train(TrainConfig(task="gym:Hopper-v5", iterations=1, out=tmp_path / "r"))
