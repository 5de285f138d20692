"""The reweighting baselines (cem, rwr, reps, reps-pseudo): their weights, the REPS dual, the
weighted refit and the pseudo-rollouts against analytic answers; then each algorithm learning
on pointmass, deterministic and resuming exactly."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from policysearch import lingauss, lqr, reweight
from policysearch.config import CEMConfig, REPSConfig, REPSPseudoConfig, RWRConfig
from policysearch.dynamics import LinearDynamics
from policysearch.run import TrainConfig, metric_columns_equal, read_metrics, train


def test_cost_terms_whole_episode_and_cost_to_go():
    C = np.array([[1.0, 2.0, 3.0], [0.0, 0.0, 5.0]])
    np.testing.assert_array_equal(reweight.cost_terms(C, "episode"), [[6, 6, 6], [5, 5, 5]])
    np.testing.assert_array_equal(reweight.cost_terms(C, "cost_to_go"), [[6, 5, 3], [5, 5, 5]])
    with pytest.raises(ValueError, match="allowed: episode, cost_to_go"):
        reweight.cost_terms(C, "sum")


def test_cem_weights_the_cheapest_fraction_equally_and_drops_invalid_samples():
    S = np.array([[5.0], [1.0], [3.0], [-10.0], [2.0], [4.0]])
    valid = np.array([True, True, True, False, True, True])
    W = reweight.cem_weights(S, valid, 0.4)  # ceil(0.4 * 5 valid) = 2 elites: costs 1 and 2
    np.testing.assert_allclose(W[:, 0], [0, 0.5, 0, 0, 0.5, 0])
    W = reweight.cem_weights(S, valid, 0.01)  # at least 2 samples
    assert np.count_nonzero(W) == 2


def test_rwr_weights_are_exponential_in_the_normalized_cost():
    S = np.array([[0.0], [1.0], [2.0], [np.nan]])
    W = reweight.rwr_weights(S, np.array([True, True, True, True]), beta=4.0)
    assert W[3, 0] == 0.0  # a non-finite cost gets no weight
    np.testing.assert_allclose(W[1, 0] / W[0, 0], np.exp(-2.0))
    np.testing.assert_allclose(W[2, 0] / W[0, 0], np.exp(-4.0))
    np.testing.assert_allclose(W.sum(), 1.0)
    # costs on another scale give the same weights
    np.testing.assert_allclose(reweight.rwr_weights(1e3 * S[:3], np.ones(3, bool), 4.0), W[:3] / W[:3].sum())


@pytest.mark.parametrize("epsilon", [0.1, 0.5, 1.0, 2.0])
def test_reps_weights_meet_the_kl_bound_exactly(epsilon):
    rng = np.random.default_rng(0)
    S = rng.normal(size=(20, 3)) * np.array([1.0, 100.0, 1e-3])  # three steps on different scales
    valid = np.ones(20, bool)
    eta = reweight.reps_eta(S, valid, epsilon)
    W = reweight.reps_weights(S, valid, eta)
    # At the dual's minimum the constraint is active: KL(w || 1/N) = epsilon (< log 20 = 3.0).
    np.testing.assert_allclose(reweight.weight_kl(W, valid), epsilon, rtol=1e-4)
    np.testing.assert_allclose(W.sum(axis=0), 1.0)


def test_reps_dual_derivative_and_minimum():
    rng = np.random.default_rng(1)
    S = rng.normal(size=(15, 2)) * 3.0
    eta = np.array([0.7, 2.0])
    g, dg = reweight.reps_dual(eta, S, 0.5)
    h = 1e-6
    num = (reweight.reps_dual(eta + h, S, 0.5)[0] - reweight.reps_dual(eta - h, S, 0.5)[0]) / (2 * h)
    np.testing.assert_allclose(dg, num, rtol=1e-5)
    # the direct form of the dual, eta eps + eta log mean exp(-S / eta)
    direct = eta * 0.5 + eta * np.log(np.mean(np.exp(-S / eta), axis=0))
    np.testing.assert_allclose(g, direct, rtol=1e-10)
    best = reweight.reps_eta(S, np.ones(15, bool), 0.5)
    for f in (0.99, 1.01):
        assert np.all(reweight.reps_dual(best, S, 0.5)[0] <= reweight.reps_dual(best * f, S, 0.5)[0])


def test_reps_with_a_loose_bound_puts_everything_on_the_best_sample():
    S = np.array([[3.0], [1.0], [2.0]])
    W = reweight.reps_weights(S, np.ones(3, bool), reweight.reps_eta(S, np.ones(3, bool), 5.0))  # 5 > log 3
    assert W[1, 0] > 0.999


def _old(T, dU, dX, rng):
    K = rng.normal(size=(T, dU, dX))
    return lingauss.from_covariance(jnp.asarray(K), jnp.asarray(rng.normal(size=(T, dU))),
                                    jnp.broadcast_to(jnp.eye(dU), (T, dU, dU)))


def test_weighted_fit_is_weighted_least_squares_when_the_data_determine_it():
    rng = np.random.default_rng(2)
    N, T, dX, dU = 200, 2, 3, 2
    X = rng.normal(size=(N, T, dX))
    U = rng.normal(size=(N, T, dU))
    w = rng.uniform(size=(N, T))
    W = w / w.sum(axis=0)
    new = reweight.weighted_fit(jnp.asarray(X), jnp.asarray(U), jnp.asarray(W), jnp.ones(N, bool), _old(T, dU, dX, rng), 1e-12, 0.0)
    for t in range(T):
        A = np.hstack([X[:, t], np.ones((N, 1))]) * np.sqrt(W[:, t])[:, None]
        coef = np.linalg.lstsq(A, U[:, t] * np.sqrt(W[:, t])[:, None], rcond=None)[0]  # [dX+1, dU]
        np.testing.assert_allclose(new.K[t], coef[:dX].T, atol=1e-8)
        np.testing.assert_allclose(new.k[t], coef[dX], atol=1e-8)
        r = U[:, t] - X[:, t] @ coef[:dX] - coef[dX]
        S = (W[:, t, None] * r).T @ r / (1 - np.sum(W[:, t] ** 2))
        np.testing.assert_allclose(new.S[t], S, atol=1e-8)


def test_weighted_fit_with_integer_weights_equals_repeated_samples():
    rng = np.random.default_rng(3)
    N, T, dX, dU = 30, 1, 2, 1
    X, U = rng.normal(size=(N, T, dX)), rng.normal(size=(N, T, dU))
    counts = rng.integers(1, 4, size=N)
    old = _old(T, dU, dX, rng)
    a = reweight.weighted_fit(jnp.asarray(X), jnp.asarray(U), jnp.asarray((counts / counts.sum())[:, None]), jnp.ones(N, bool), old,
                               1e-10, 0.0)
    Xr, Ur = np.repeat(X, counts, axis=0), np.repeat(U, counts, axis=0)
    b = reweight.weighted_fit(jnp.asarray(Xr), jnp.asarray(Ur), jnp.full((len(Xr), T), 1 / len(Xr)),
                               jnp.ones(len(Xr), bool), old, 1e-10, 0.0)
    np.testing.assert_allclose(a.K, b.K, atol=1e-7)
    np.testing.assert_allclose(a.k, b.k, atol=1e-7)


def test_weighted_fit_keeps_the_old_gain_where_the_samples_do_not_vary():
    rng = np.random.default_rng(4)
    N, T, dX, dU = 10, 1, 3, 2
    X = rng.normal(size=(N, T, dX))
    X[:, :, 2] = 0.7  # no sample varies along x_2
    U = rng.normal(size=(N, T, dU))
    old = _old(T, dU, dX, rng)
    new = reweight.weighted_fit(jnp.asarray(X), jnp.asarray(U), jnp.full((N, T), 1 / N), jnp.ones(N, bool), old, 2.0, 0.0)
    np.testing.assert_allclose(new.K[0, :, 2], old.K[0, :, 2], atol=1e-6)


def test_weighted_fit_recovers_the_controller_that_made_the_samples():
    rng = np.random.default_rng(5)
    N, T, dX, dU = 4000, 2, 3, 2
    true = _old(T, dU, dX, rng)
    X = rng.normal(size=(N, T, dX))
    U = (np.einsum("tux,ntx->ntu", true.K, X) + np.asarray(true.k)
         + np.einsum("tuv,ntv->ntu", true.chol_S, rng.normal(size=(N, T, dU))))
    start = _old(T, dU, dX, np.random.default_rng(6))
    new = reweight.weighted_fit(jnp.asarray(X), jnp.asarray(U), jnp.full((N, T), 1 / N), jnp.ones(N, bool), start, 1.0, 0.0)
    np.testing.assert_allclose(new.K, true.K, atol=0.05)
    np.testing.assert_allclose(new.k, true.k, atol=0.05)
    np.testing.assert_allclose(new.S, true.S, atol=0.08)


def test_pseudo_rollouts_follow_the_linear_gaussian_marginals():
    rng = np.random.default_rng(7)
    T, dX, dU = 4, 2, 1
    F = np.concatenate([np.eye(dX) + 0.1 * rng.normal(size=(T, dX, dX)), rng.normal(size=(T, dX, dU))], axis=-1)
    D = np.broadcast_to(0.01 * np.eye(dX), (T, dX, dX)).copy()
    dyn = LinearDynamics(jnp.asarray(F), jnp.asarray(rng.normal(size=(T, dX))), jnp.asarray(D),
                         jnp.asarray([0.5, -0.2]), jnp.asarray(0.04 * np.eye(dX)))
    ctrl = _old(T, dU, dX, rng)
    ctrl = lingauss.from_covariance(0.3 * ctrl.K, ctrl.k, 0.1 * ctrl.S)
    X, U = reweight.pseudo_rollouts(ctrl, dyn, jax.random.PRNGKey(0), 40000)
    mu, sig = lqr.forward(ctrl, dyn)
    Z = np.concatenate([np.asarray(X), np.asarray(U)], axis=-1)
    np.testing.assert_allclose(Z.mean(axis=0), mu, atol=0.02)
    np.testing.assert_allclose(np.einsum("nti,ntj->tij", Z - Z.mean(0), Z - Z.mean(0)) / len(Z), sig, atol=0.02)


ALGOS = {"cem": CEMConfig, "rwr": RWRConfig, "reps": REPSConfig, "reps-pseudo": REPSPseudoConfig}


@pytest.mark.parametrize("algo", list(ALGOS))
def test_baseline_learns_pointmass_and_resumes_exactly(algo, tmp_path):
    cfg = ALGOS[algo](samples=10, **({"pseudo_samples": 50} if algo == "reps-pseudo" else {}))
    train(TrainConfig(task="pointmass-v0", algo=algo, iterations=8, seed=0, out=tmp_path / "a", algo_config=cfg))
    rows = read_metrics(tmp_path / "a" / "metrics.csv")
    assert float(rows[-1]["cost"]) < 0.5 * float(rows[0]["cost"]), [r["cost"] for r in rows]
    assert [int(r["samples"]) for r in rows] == [40 * (i + 1) for i in range(8)]  # 4 conditions x 10
    # killed after 3 iterations and resumed: the same rows
    train(TrainConfig(task="pointmass-v0", algo=algo, iterations=3, seed=0, out=tmp_path / "b", algo_config=cfg))
    train(TrainConfig(task="pointmass-v0", algo=algo, iterations=8, seed=0, out=tmp_path / "b", algo_config=cfg))
    assert metric_columns_equal(rows, read_metrics(tmp_path / "b" / "metrics.csv"))


def test_a_condition_whose_samples_all_diverged_keeps_its_controller():
    from policysearch import tasks
    from policysearch.algos import reweight as algo
    from policysearch.sampler import Trajectories

    task = tasks.make("pointmass-v0")
    cfg = REPSConfig(samples=4)
    state = algo.init(cfg, task, jax.random.PRNGKey(0))
    M, T = len(task.train_conditions), task.T
    rng = np.random.default_rng(0)
    X = rng.normal(size=(M, 4, T, task.dX))
    X[1] = np.inf
    diverged = np.zeros((M, 4), bool)
    diverged[1] = True
    traj = Trajectories(X, rng.normal(size=(M, 4, T, task.dU)), diverged)
    new, metrics = algo.step(cfg, task, state, traj)
    assert "cond1:all_diverged" in metrics["events"]
    np.testing.assert_array_equal(new.ctrl.K[1], state.ctrl.K[1])
    assert not np.array_equal(new.ctrl.K[0], state.ctrl.K[0])
    assert all(np.all(np.isfinite(np.asarray(a))) for a in new.ctrl)


def test_weighted_fit_prior_weighs_as_many_samples_as_prior_samples():
    # One step, dX = 1, dU = 1, uniform weights on n samples: the gain is the average of the
    # least-squares gain (weight n) and the old one (weight n0), both measured in var(x).
    rng = np.random.default_rng(8)
    n, n0 = 12, 4.0
    X, U = rng.normal(size=(n, 1, 1)), rng.normal(size=(n, 1, 1))
    old = lingauss.from_covariance(jnp.full((1, 1, 1), 3.0), jnp.zeros((1, 1)), jnp.full((1, 1, 1), 2.0))
    new = reweight.weighted_fit(jnp.asarray(X), jnp.asarray(U), jnp.full((n, 1), 1 / n), jnp.ones(n, bool), old, n0, 0.0)
    x, u = X[:, 0, 0], U[:, 0, 0]
    var, cov = np.var(x), np.mean((x - x.mean()) * (u - u.mean()))
    K = (n * cov + n0 * (var + 1e-8) * 3.0) / (n * var + n0 * (var + 1e-8))
    np.testing.assert_allclose(new.K[0, 0, 0], K, rtol=1e-10)
    r = u - u.mean() - K * (x - x.mean())
    np.testing.assert_allclose(new.S[0, 0, 0], (n * np.sum(r**2) / (n - 1) + n0 * 2.0) / (n + n0), rtol=1e-10)


@pytest.mark.parametrize("algo", ["cem-net", "rwr-net"])
def test_network_baseline_learns_pointmass_and_resumes_exactly(algo, tmp_path):
    from policysearch import algos
    from policysearch.config import PolicyConfig

    cfg = algos.entry(algo).config_cls(samples=10, policy=PolicyConfig(width=32, steps=300))
    kw = dict(task="pointmass-v0", algo=algo, seed=0, algo_config=cfg)
    train(TrainConfig(iterations=6, out=tmp_path / "a", **kw))
    rows = read_metrics(tmp_path / "a" / "metrics.csv")
    # the network alone (its mean) ends nearer the origin than the first fit to the initial controllers
    assert float(rows[-1]["policy/train_metric"]) < 0.7 * float(rows[0]["policy/train_metric"]), \
        [r["policy/train_metric"] for r in rows]
    train(TrainConfig(iterations=2, out=tmp_path / "b", **kw))
    train(TrainConfig(iterations=6, out=tmp_path / "b", **kw))
    assert metric_columns_equal(rows, read_metrics(tmp_path / "b" / "metrics.csv"))


def test_network_refit_noise_is_the_weighted_residual_std():
    from policysearch import policy as pol
    from policysearch.algos import reweight_net
    from policysearch.config import PolicyConfig

    config = PolicyConfig(width=8, depth=1, steps=0)  # no Adam steps: the mean stays the initial network's
    params = pol.init(config, 3, 2, jax.random.PRNGKey(0))
    rng = np.random.default_rng(9)
    obs, target = jnp.asarray(rng.normal(size=(50, 3))), jnp.asarray(rng.normal(size=(50, 2)))
    w = jnp.asarray(rng.uniform(size=50))
    new, _, _, _ = reweight_net._fit(config, params, pol.optimizer(config).init(params.net), obs, target, w,
                                     jax.random.PRNGKey(1), 1e-3)
    r = np.asarray(pol.mean(config, new, obs)) - np.asarray(target)
    np.testing.assert_allclose(new.std, np.sqrt((np.asarray(w) @ r**2) / np.asarray(w).sum()), rtol=1e-10)
    np.testing.assert_allclose(pol.mean(config, new, obs), pol.mean(config, params, obs), atol=1e-10)  # re-whitening keeps the function


def test_pseudo_samples_beyond_the_memory_are_refused_before_sampling(tmp_path):
    from policysearch.errors import InputError

    cfg = REPSPseudoConfig(pseudo_samples=10**9)
    with pytest.raises(InputError, match="needs about .* GB of memory"):
        train(TrainConfig(task="pointmass-v0", algo="reps-pseudo", iterations=1, out=tmp_path / "r", algo_config=cfg))
    assert not (tmp_path / "r" / "metrics.csv").exists()
