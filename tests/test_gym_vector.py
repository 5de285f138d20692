"""The batched Gymnasium steps (`tasks.gym_vector`) equal Gymnasium's own step, bit for bit."""

import gymnasium
import mujoco
import numpy as np
import pytest

from policysearch.tasks.gym_vector import kernel_for

KERNEL_IDS = ["Hopper-v5", "Walker2d-v5", "HalfCheetah-v5", "Swimmer-v5", "InvertedPendulum-v5",
              "InvertedDoublePendulum-v5"]


def _side_by_side(env_id, steps=300, batch=3, **kwargs):
    """`batch` Gymnasium envs stepped by their own step and `batch` stepped by the kernel, with
    the same actions (large ones: terminations and clamped controls), reset with new seeds
    whenever one terminates. Returns how many terminations were compared."""
    ref = [gymnasium.make(env_id, **kwargs).unwrapped for _ in range(batch)]
    fast = [gymnasium.make(env_id, **kwargs).unwrapped for _ in range(batch)]
    kernel = kernel_for(fast[0])
    assert kernel is not None
    rng = np.random.default_rng(0)
    seed = 0
    for a, b in zip(ref, fast):
        np.testing.assert_array_equal(a.reset(seed=seed)[0], b.reset(seed=seed)[0])
        seed += 1
    ends = 0
    for _ in range(steps):
        u = rng.normal(scale=1.5, size=(batch, fast[0].action_space.shape[0]))
        before = kernel.before([e.data for e in fast])
        for e, a in zip(fast, u):
            e.data.ctrl[:] = a
            mujoco.mj_step(e.model, e.data, nstep=e.frame_skip)
        obs, reward, terminated = kernel.after([e.data for e in fast], before, u)
        assert obs.shape == (batch, fast[0].observation_space.shape[0]) and terminated.dtype == bool
        for i, (e, f) in enumerate(zip(ref, fast)):
            o, r, term, _, _ = e.step(u[i])
            np.testing.assert_array_equal(obs[i], o)
            assert reward[i] == r and bool(terminated[i]) == term
            if term:
                ends += 1
                np.testing.assert_array_equal(e.reset(seed=seed)[0], f.reset(seed=seed)[0])
                seed += 1
    return ends


@pytest.mark.parametrize("env_id", KERNEL_IDS)
def test_kernel_equals_gymnasium_step(env_id):
    ends = _side_by_side(env_id)
    if env_id not in ("HalfCheetah-v5", "Swimmer-v5"):  # those two never terminate
        assert ends > 0  # the comparison went through terminations and resets


def test_kernel_reads_the_environments_own_parameters():
    """Made with other reward weights and health ranges, the kernel steps with those."""
    _side_by_side("Hopper-v5", steps=100, ctrl_cost_weight=0.5, forward_reward_weight=2.0, healthy_reward=0.3,
                  healthy_z_range=(0.9, 3.0), exclude_current_positions_from_observation=False)
    _side_by_side("Walker2d-v5", steps=100, terminate_when_unhealthy=False)


def test_environments_without_a_kernel_are_stepped_by_gymnasium():
    env = gymnasium.make("Ant-v5").unwrapped  # contact forces in the observation: no kernel
    assert kernel_for(env) is None

    class MyHopper(type(gymnasium.make("Hopper-v5").unwrapped)):  # a subclass may change the step
        pass
    assert kernel_for(MyHopper()) is None
