"""Branch ("vine") rollouts: the sampler restarts rollouts from recorded MuJoCo states."""

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from policysearch import lingauss, tasks
from policysearch.sampler import RECORD_SPEC, LinearGaussianPolicy, LockstepSampler, SamplerConfig, unit_noise
from policysearch.tasks.gym_adapter import GymTask
from policysearch.tasks.locomotion import Walker


def stacked(ctrls):
    return LinearGaussianPolicy(jax.tree.map(lambda *a: jnp.stack(a), *ctrls))


def reacher():
    task = tasks.make("reacher2d")
    conds = task.train_conditions
    pol = stacked([lingauss.init_pd(task.initial_state(c), task.dU, task.T, task.pos_idx, task.vel_idx, gains=1.0,
                                    init_var=0.5) for c in conds])
    return task, conds, pol


def walker():
    """The walker's stabilized demonstration for 80 steps: the feet land on the floor and lift off."""
    task = Walker(dataclasses.replace(Walker().config, T=80))
    conds = task.train_conditions[:2]
    return task, conds, LinearGaussianPolicy.shared(task.demo_controller(action_std=0.1), len(conds))


def hopper():
    """Gymnasium's hopper under a closed-loop noisy policy: it falls (terminates) after about 20 steps."""
    task = GymTask("Hopper-v5", T=40)
    W = np.random.default_rng(0).normal(size=(task.dU, task.dO))
    return task, task.conditions("train")[:2], lambda t, x, noise: 0.5 * np.tanh(x @ W.T) + 0.3 * noise


SETUPS = {"reacher2d": reacher, "walker": walker, "gym:Hopper-v5": hopper}


@pytest.mark.parametrize("name", sorted(SETUPS))
def test_branch_from_a_recorded_state_reproduces_the_rollout_bit_for_bit(name):
    task, conds, pol = SETUPS[name]()
    n, key, t = 3, jax.random.PRNGKey(7), 5
    sampler = LockstepSampler()
    orig = sampler.sample(task, pol, conds, n, key, record=True)
    assert not orig.diverged.any() and orig.valid[:, :, : t + 1].all()
    noise = unit_noise(key, (len(conds), n, task.T, task.dU))  # the sampler's own draw
    # A fresh sampler (new MjData / envs): nothing carries over but the saved state.
    branch = LockstepSampler().sample(task, pol, conds, n, None, record=True, start=orig.physics[:, :, t], start_t=t,
                                      noise=noise[:, :, t:])
    assert branch.X.shape == (len(conds), n, task.T - t, task.dX)
    np.testing.assert_array_equal(branch.X, orig.X[:, :, t:])
    np.testing.assert_array_equal(branch.U, orig.U[:, :, t:])
    np.testing.assert_array_equal(branch.physics, orig.physics[:, :, t:])
    np.testing.assert_array_equal(branch.valid, orig.valid[:, :, t:])
    np.testing.assert_array_equal(branch.done, orig.done)
    assert not branch.diverged.any()
    if isinstance(task, GymTask):
        np.testing.assert_array_equal(branch.rewards, orig.rewards[:, :, t:])
        assert orig.done.any()  # the replay includes the hopper falling
    else:
        assert branch.rewards is None and not orig.done.any() and orig.valid.all()
    if name == "walker":
        model = task.model(conds[0])
        data = mujoco.MjData(model)
        ncon = []
        for s in orig.physics[0, 0, t:]:
            mujoco.mj_setState(model, data, s, RECORD_SPEC)
            mujoco.mj_forward(model, data)
            ncon.append(data.ncon)
        ncon = np.array(ncon)
        assert np.sum(ncon > 0) > 20 and np.any(np.diff(ncon) != 0), ncon  # feet touch, land and lift


def test_branches_sharing_noise_are_identical_and_different_noise_differs():
    task, conds, pol = reacher()
    M, K, t = len(conds), 4, 10
    sampler = LockstepSampler(SamplerConfig(threads=2))
    orig = sampler.sample(task, pol, conds, 2, jax.random.PRNGKey(0), record=True)
    start = np.broadcast_to(orig.physics[:, 1, t][:, None], (M, K, orig.physics.shape[-1]))  # one state, K branches
    H = task.T - t
    rng = np.random.default_rng(1)
    common = np.broadcast_to(rng.normal(size=(M, 1, H, task.dU)), (M, K, H, task.dU))
    same = sampler.sample(task, pol, conds, K, None, start=start, start_t=t, noise=common)
    for j in range(1, K):
        np.testing.assert_array_equal(same.X[:, j], same.X[:, 0])
        np.testing.assert_array_equal(same.U[:, j], same.U[:, 0])
    np.testing.assert_array_equal(same.X[:, :, 0], np.broadcast_to(orig.X[:, 1, t][:, None], (M, K, task.dX)))
    own = sampler.sample(task, pol, conds, K, None, start=start, start_t=t, noise=rng.normal(size=(M, K, H, task.dU)))
    for j in range(1, K):
        assert not np.allclose(own.X[:, j, 1:], own.X[:, 0, 1:])
    np.testing.assert_array_equal(own.X[:, :, 0], same.X[:, :, 0])  # all start at the saved state
    # A shorter horizon is the first steps of the same branch.
    short = sampler.sample(task, pol, conds, K, None, start=start, start_t=t, horizon=7, noise=common[:, :, :7])
    assert short.X.shape == (M, K, 7, task.dX)
    np.testing.assert_array_equal(short.X, same.X[:, :, :7])
    np.testing.assert_array_equal(short.U[:, :, :6], same.U[:, :, :6])


def test_bad_branch_arguments_are_clear_errors():
    task, conds, pol = reacher()
    sampler = LockstepSampler()
    key = jax.random.PRNGKey(0)
    with pytest.raises(ValueError, match="start_t must be in"):
        sampler.sample(task, pol, conds, 2, key, start_t=task.T)
    with pytest.raises(ValueError, match="horizon must be in"):
        sampler.sample(task, pol, conds, 2, key, start_t=10, horizon=task.T - 9)
    with pytest.raises(ValueError, match="noise must have shape"):
        sampler.sample(task, pol, conds, 2, key, noise=np.zeros((len(conds), 2, task.T - 1, task.dU)))
    with pytest.raises(ValueError, match="start must have shape"):
        sampler.sample(task, pol, conds, 2, key, start=np.zeros((len(conds), 2, 3)))
    with pytest.raises(ValueError, match="needs a key or the action noise"):
        sampler.sample(task, pol, conds, 2, None)
