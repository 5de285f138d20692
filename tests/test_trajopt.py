"""The lqr algorithm's handling of bad iterations, and its config checks."""

import dataclasses

import jax
import numpy as np
import pytest

from policysearch import lqr, tasks
from policysearch.algos import trajopt
from policysearch.sampler import LockstepSampler, Trajectories


@pytest.fixture(scope="module")
def setup():
    task = tasks.make("reacher2d")
    cfg = trajopt.LQRConfig()
    state = trajopt.init(cfg, task, jax.random.PRNGKey(0))
    traj = LockstepSampler().sample(task, trajopt.policy(state), task.train_conditions, cfg.samples, jax.random.PRNGKey(1))
    return task, cfg, state, traj


def test_step_uses_the_kl_budget(setup):
    task, cfg, state, traj = setup
    new, metrics = trajopt.step(cfg, task, state, traj)
    eps = cfg.kl_step * 1.0 * task.T
    for m in range(2):
        assert abs(metrics[f"cond{m}/kl"] - eps) < 0.1 * eps
    assert int(new.iteration) == 1 and int(new.samples) == 10 and bool(new.has_prev.all())
    assert metrics["events"] == ""


def test_diverged_rollouts_reject_the_update_and_shrink_the_step(setup):
    task, cfg, state, traj = setup
    s1, _ = trajopt.step(cfg, task, state, traj)
    X = traj.X.copy()
    X[1, 2, 20:] = np.nan  # condition 1 blew up
    bad = Trajectories(X, traj.U, np.array([[False] * 5, [False, False, True, False, False]]))
    s2, metrics = trajopt.step(cfg, task, s1, bad)
    assert metrics["events"] == "cond1:diverged"
    assert float(s2.step_mult[1]) == pytest.approx(cfg.reject_shrink * float(s1.step_mult[1]))
    # Condition 1's controller was recomputed from the last accepted model with the smaller step ...
    prev = jax.tree.map(lambda a: a[1], s1.prev_ctrl)
    new = jax.tree.map(lambda a: a[1], s2.ctrl)
    dyn = jax.tree.map(lambda a: a[1], s1.prev_dyn)
    eps = cfg.kl_step * float(s2.step_mult[1]) * task.T
    assert abs(float(lqr.trajectory_kl(new, prev, dyn)) - eps) < 0.1 * eps
    # ... while condition 0 was updated as usual, and nothing is NaN.
    assert not np.allclose(s2.ctrl.K[0], s1.ctrl.K[0])
    assert all(np.all(np.isfinite(a)) for a in jax.tree.leaves(s2._replace(gmm=None)))
    assert not np.any(np.isnan(s2.gmm.log_weights))  # inactive GMM slots hold -inf


@pytest.mark.parametrize(
    "field,value,allowed",
    [("samples", 1, ">= 2"), ("kl_step", 0.0, "> 0"), ("prior", "gp", "gmm, none"), ("reject_shrink", 1.5, "in (0, 1)")],
)
def test_config_rejects_out_of_range_values(field, value, allowed):
    with pytest.raises(ValueError, match=f"lqr.{field}=.*allowed: {allowed}".replace("(", r"\(").replace(")", r"\)")):
        trajopt.LQRConfig(**{field: value})


def test_no_prior_variant_runs(setup):
    task, _, state, traj = setup
    cfg = trajopt.LQRConfig(prior="none")
    new, metrics = trajopt.step(cfg, task, state, traj)
    assert np.isfinite(metrics["kl"]) and metrics["time/gmm_s"] == 0.0


def test_update_whose_kl_misses_the_bound_is_rejected(setup, monkeypatch):
    task, cfg, state, traj = setup
    s1, _ = trajopt.step(cfg, task, state, traj)
    real = lqr.kl_constrained_update
    calls = {"n": 0}

    def first_call_misses(*args, **kw):
        calls["n"] += 1
        upd = real(*args, **kw)
        return upd._replace(converged=np.bool_(False), kl=upd.kl * 100) if calls["n"] == 1 else upd

    monkeypatch.setattr(trajopt.lqr, "kl_constrained_update", first_call_misses)
    s2, metrics = trajopt.step(cfg, task, s1, traj)
    assert metrics["events"] == "cond0:kl_unmet"
    assert float(s2.step_mult[0]) == pytest.approx(cfg.reject_shrink * float(s1.step_mult[0]))
    # The rejected condition's local model and controller history are unchanged.
    np.testing.assert_array_equal(s2.prev_dyn.F[0], s1.prev_dyn.F[0])
    assert not np.array_equal(s2.prev_dyn.F[1], s1.prev_dyn.F[1])


def test_gmm_warm_start_runs_gmm_warm_iters_em_steps_and_scratch_runs_gmm_iters(setup):
    """_prior warm-starts from the last mixture when K is unchanged and then runs at most
    gmm_warm_iters EM iterations; with a new K it starts from scratch under gmm_iters."""
    from policysearch import gmm

    task, cfg, _, traj = setup
    X, U = jax.numpy.asarray(traj.X[0]), jax.numpy.asarray(traj.U[0])
    B = 10
    bX = jax.numpy.concatenate([X, X[::-1]]) + 0.0
    bU = jax.numpy.concatenate([U, U[::-1]])
    key = jax.random.PRNGKey(3)
    count = jax.numpy.asarray(B)
    n_points = B * (task.T - 1)
    K = gmm.num_clusters(n_points, cfg.max_clusters, cfg.min_samples_per_cluster)
    active = jax.numpy.arange(cfg.max_clusters) < K
    points = gmm.transitions(bX, bU)
    weights = jax.numpy.ones(points.shape[0])
    start = gmm.init_random_assignment(jax.random.PRNGKey(9), points, weights, cfg.max_clusters, active=active)
    for warm_iters in (0, 1, 3):
        c = dataclasses.replace(cfg, gmm_warm_iters=warm_iters, buffer_size=B)
        _, mix, k = trajopt._prior(c, key, bX, bU, count, X, U, start, K)
        expected, _ = gmm.fit(key, points, cfg.max_clusters, weights=weights, init=start, max_iters=warm_iters,
                              active=active)
        assert k == K
        np.testing.assert_allclose(mix.mu, expected.mu, rtol=0, atol=1e-12)
        if warm_iters == 0:
            np.testing.assert_array_equal(mix.mu, start.mu)
        else:
            assert not np.allclose(mix.mu, start.mu)
    # A different K (no previous mixture) ignores `last` and the warm cap.
    c = dataclasses.replace(cfg, gmm_warm_iters=0, gmm_iters=0, buffer_size=B)
    _, scratch0, _ = trajopt._prior(c, key, bX, bU, count, X, U, start, K - 1)
    expected = gmm.init_random_assignment(key, points, weights, cfg.max_clusters, active=active)
    np.testing.assert_allclose(scratch0.mu, expected.mu, atol=1e-12)


def test_config_rejects_negative_em_iteration_caps():
    with pytest.raises(ValueError, match="lqr.gmm_warm_iters=-1 is out of range"):
        trajopt.LQRConfig(gmm_warm_iters=-1)
