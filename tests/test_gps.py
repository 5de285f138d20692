"""Guided policy search (Algorithm 1): the policy-agreement term of the trajectory update, the
multiplier rule, the policy fit, and learning on reacher2d."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from policysearch import guided, lqr, tasks
from policysearch import policy as pol
from policysearch.algos import gps
from policysearch.config import GPSConfig, PolicyConfig
from policysearch.costs import QuadraticCost
from policysearch.dynamics import LinearDynamics
from policysearch.lingauss import from_covariance
from policysearch.run import TrainConfig, read_metrics, train
from policysearch.sampler import LockstepSampler

T, dX, dU = 6, 3, 2


def _problem(seed=0):
    """A random stable linear system, a convex quadratic cost, a controller and a 'policy'."""
    rng = np.random.default_rng(seed)
    dZ = dX + dU
    F = np.concatenate([0.9 * np.eye(dX) + 0.05 * rng.standard_normal((dX, dX)), 0.3 * rng.standard_normal((dX, dU))], 1)
    F = np.repeat(F[None], T, 0)
    F[-1] = 0
    dyn = LinearDynamics(jnp.asarray(F), jnp.asarray(0.01 * rng.standard_normal((T, dX))),
                         jnp.asarray(np.repeat(0.01 * np.eye(dX)[None], T, 0)), jnp.asarray(rng.standard_normal(dX)),
                         jnp.asarray(0.1 * np.eye(dX)))
    A = rng.standard_normal((T, dZ, dZ))
    cost = QuadraticCost(jnp.asarray(A @ np.swapaxes(A, 1, 2) + np.eye(dZ)), jnp.asarray(rng.standard_normal((T, dZ))),
                         jnp.zeros(T))

    def ctrl(scale):
        K = scale * rng.standard_normal((T, dU, dX))
        B = rng.standard_normal((T, dU, dU))
        return from_covariance(jnp.asarray(K), jnp.asarray(rng.standard_normal((T, dU))),
                               jnp.asarray(B @ np.swapaxes(B, 1, 2) + 0.5 * np.eye(dU)))

    return cost, dyn, ctrl(0.1), ctrl(0.2)


def test_zero_multipliers_reduce_the_augmented_cost_to_the_plain_one():
    cost, dyn, prev, policy = _problem()
    eta = jnp.asarray(0.7)
    plain = lqr.augmented_cost(cost, prev, eta)
    zero = lqr.augmented_cost(cost, prev, eta, lqr.Agreement(policy, jnp.zeros(T)))
    for a, b in zip(plain, zero):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)
    bw_plain, bw_zero = lqr.backward(*plain, dyn), lqr.backward(*zero, dyn)
    for a, b in zip(bw_plain[:5], bw_zero[:5]):
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-10)
    u_plain = lqr.kl_constrained_update(cost, dyn, prev, eta, jnp.asarray(2.0))
    u_zero = lqr.kl_constrained_update(cost, dyn, prev, eta, jnp.asarray(2.0), agreement=lqr.Agreement(policy, jnp.zeros(T)))
    np.testing.assert_allclose(u_plain.ctrl.K, u_zero.ctrl.K, rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(u_plain.kl, u_zero.kl, rtol=1e-7)


def test_large_multipliers_make_the_controller_the_policy():
    """lambda -> infinity: the objective becomes KL(p || pi) + (l + eta KL(p || p_old)) / lambda,
    whose minimizer is pi itself (the max-entropy solution of -log pi)."""
    cost, dyn, prev, policy = _problem(1)
    C, c = lqr.augmented_cost(cost, prev, jnp.asarray(1.0), lqr.Agreement(policy, jnp.full(T, 1e9)))
    bw = lqr.backward(C, c, dyn)
    np.testing.assert_allclose(bw.K, policy.K, atol=1e-6)
    np.testing.assert_allclose(bw.k, policy.k, atol=1e-6)
    np.testing.assert_allclose(bw.Quu, policy.P, rtol=1e-6)


def test_multipliers_rise_by_exactly_nu_times_the_policy_kl():
    task = tasks.make("reacher2d")
    cfg = GPSConfig(policy=PolicyConfig(steps=200), nu=10.0)
    state = gps.init(cfg, task, jax.random.PRNGKey(0))
    traj = LockstepSampler().sample(task, gps.policy(cfg, state, task), task.train_conditions, cfg.samples,
                                    jax.random.PRNGKey(1))
    new, metrics = gps.step(cfg, task, state, traj)
    every_step = jnp.ones(traj.X.shape[:3], bool)  # reacher2d's rollouts cannot fail (Task.fit_steps)
    kl = guided.policy_kl(cfg.policy, new.policy, task.observation, new.traj.ctrl, jnp.asarray(traj.X), every_step)
    assert np.all(np.asarray(kl) > 0)
    np.testing.assert_array_equal(np.asarray(new.lam), np.asarray(state.lam) + 10.0 * np.asarray(kl))
    assert metrics["lambda"] == pytest.approx(float(np.mean(new.lam)))
    capped = gps.raise_multipliers(state.lam, kl, jnp.asarray([True, False]), 10.0, 0.05)
    np.testing.assert_array_equal(capped[0], np.minimum(state.lam[0] + 10.0 * kl[0], 0.05))
    np.testing.assert_array_equal(capped[1], state.lam[1])  # a condition not in use keeps its multipliers


def test_policy_fit_recovers_a_linear_gaussian_controller_from_its_own_samples():
    """A linear network (depth 0) fitted to a time-invariant controller's action means and
    precisions at its own sampled states recovers its gains and its noise."""
    rng = np.random.default_rng(3)
    M, N, T_, dX_, dU_ = 1, 20, 10, 4, 2
    K = rng.standard_normal((dU_, dX_))
    k = rng.standard_normal(dU_)
    std = np.array([0.3, 0.7])
    ctrl = from_covariance(jnp.asarray(np.broadcast_to(K, (M, T_, dU_, dX_))), jnp.asarray(np.broadcast_to(k, (M, T_, dU_))),
                           jnp.asarray(np.broadcast_to(np.diag(std**2), (M, T_, dU_, dU_))))
    X = jnp.asarray(rng.standard_normal((M, N, T_, dX_)))
    config = PolicyConfig(depth=0, steps=3000, lr=1e-2, batch_size=64)
    params = pol.init(config, dX_, dU_, jax.random.PRNGKey(0))
    opt = pol.optimizer(config).init(params.net)
    lam = jnp.asarray(rng.uniform(0.5, 2.0, (M, T_)))
    params, _, before, after = guided.fit_policy(config, lambda x: x, params, opt, ctrl, X, jnp.ones(M, bool),
                                                 jax.random.PRNGKey(1), lam)
    assert after < 1e-6 * before
    lin = pol.linearize(config, params, lambda x: x, X[0])
    np.testing.assert_allclose(lin.K[0], K, atol=1e-3)
    np.testing.assert_allclose(lin.k[0], k, atol=1e-3)
    np.testing.assert_allclose(params.std, std, rtol=1e-9)
    params2, *_ = guided.fit_policy(config, lambda x: x, params, opt, ctrl, X, jnp.ones(M, bool), jax.random.PRNGKey(1),
                                    lam, entropy_penalty=0.75)
    np.testing.assert_allclose(params2.std, 0.5 * std, rtol=1e-9)  # sigma^2 (1 - 0.75)


def test_gps_network_alone_reaches_the_reacher_targets(tmp_path):
    """The network alone (no controller) within 0.05 of both training targets and within 0.1
    of a held-out one after 20 iterations (seed 0, nu = 0.1: see docs/design.md; 4000 Adam
    steps per fit: with 2000 the held-out distance sat at 0.09-0.11 in iterations 14-20, so a
    rounding-level change decided the test; with 4000 it is 0.036 and training 0.003)."""
    out = train(TrainConfig(task="reacher2d", algo="gps", iterations=20, seed=0, out=tmp_path / "run",
                            algo_config=GPSConfig(nu=0.1, policy=PolicyConfig(steps=4000))))
    last = read_metrics(out / "metrics.csv")[-1]
    train_d = [float(last[f"policy/train{m}"]) for m in range(2)]
    test_d = [float(v) for k, v in last.items() if k.startswith("policy/test") and k[len("policy/test"):].isdigit()]
    assert max(train_d) < 0.05, train_d
    assert min(test_d) < 0.1, test_d
