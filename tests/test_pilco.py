"""PILCO's model and algorithm: the GP's predictions against tinygp's, moment matching
against Monte Carlo, the cubature rule and the propagation against analytic answers, the
choice of training points; then `pilco` learning on pointmass, resuming exactly."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from policysearch import gp
from policysearch.algos import pilco
from policysearch.config import ConfigError, PILCOConfig
from policysearch.run import TrainConfig, metric_columns_equal, read_metrics, train


def _data(n=60, seed=0):
    rng = np.random.default_rng(seed)
    Z = rng.normal(size=(n, 3))
    Y = np.stack([np.sin(Z[:, 0]) + 0.5 * Z[:, 1] * Z[:, 2], np.cos(Z[:, 1])], 1) + 0.01 * rng.normal(size=(n, 2))
    return jnp.asarray(Z), jnp.asarray(Y)


@pytest.fixture(scope="module")
def model():
    Z, Y = _data()
    params, nll = gp.fit(Z, Y, gp.initial_params(Z, Y), iters=100)
    return gp.condition(params, Z, Y)


def test_fit_raises_the_marginal_likelihood_and_finds_the_relevant_inputs():
    rng = np.random.default_rng(1)
    Z = jnp.asarray(rng.normal(size=(80, 3)))
    Y = jnp.sin(2 * Z[:, :1]) + 0.01 * jnp.asarray(rng.normal(size=(80, 1)))  # only input 0 matters
    start = gp.initial_params(Z, Y)
    params, nll = gp.fit(Z, Y, start, iters=100)
    assert float(nll[0]) < float(gp.neg_log_likelihood(start, Z, Y)[0]) - 50
    ell = np.exp(np.asarray(params.log_ell[0]))
    assert ell[0] < 1.0 and ell[1] > 5 * ell[0] and ell[2] > 5 * ell[0], ell
    np.testing.assert_allclose(np.exp(float(params.log_sn[0])), 0.01, rtol=0.5)  # the noise it was given


def test_predictions_are_tinygps(model):
    p = model.params
    zq = model.Z[:5] + 0.1
    mean, var = gp.predict(model, zq)
    for a in range(2):
        cond = gp._gp(p.log_ell[a], p.log_sf[a], p.log_sn[a], model.Z).condition(_data()[1][:, a], zq).gp
        np.testing.assert_allclose(mean[:, a], cond.loc, atol=1e-8)
        np.testing.assert_allclose(var[:, a], cond.variance, atol=1e-6)


def test_moment_matching_is_monte_carlos(model):
    rng = np.random.default_rng(2)
    m = jnp.array([0.2, -0.3, 0.1])
    A = rng.normal(size=(3, 3))
    S = jnp.asarray(0.2 * A @ A.T)
    M, V, C = gp.moment_match(model, m, S, noise=False)
    # z ~ N(m, S), then f ~ the GP's posterior at z
    n = 200_000
    z = rng.multivariate_normal(np.asarray(m), np.asarray(S), size=n)
    mu, var = (np.asarray(a) for a in gp.predict(model, jnp.asarray(z)))
    f = mu + np.sqrt(np.maximum(var, 0)) * rng.normal(size=mu.shape)
    sd = f.std(axis=0)
    np.testing.assert_allclose(M, f.mean(0), atol=float(5 * sd.max() / np.sqrt(n)))
    np.testing.assert_allclose(V, np.cov(f.T), atol=0.01)
    np.testing.assert_allclose(C, (z - z.mean(0)).T @ (f - f.mean(0)) / n, atol=0.01)
    assert np.all(np.linalg.eigvalsh(np.asarray(V)) > 0)
    # with noise, only the diagonal grows, by the noise variances
    Mn, Vn, Cn = gp.moment_match(model, m, S, noise=True)
    np.testing.assert_allclose(Vn - V, np.diag(np.exp(2 * np.asarray(model.params.log_sn))), atol=1e-12)


def test_moment_matching_at_a_certain_input_is_the_plain_prediction(model):
    m = jnp.array([0.5, 0.1, -0.4])
    M, V, C = gp.moment_match(model, m, jnp.zeros((3, 3)), noise=False)
    mu, var = gp.predict(model, m[None])
    np.testing.assert_allclose(M, mu[0], atol=1e-10)
    # the latent variance is sf^2 - k^T iK k, a difference of nearly equal numbers here (3.5e-5 of
    # about 35): the two formulas' rounding differ by ~1e-7, which a 1e-10 change of the fitted
    # hyperparameters moves (measured), so the bound is relative to the variance
    np.testing.assert_allclose(np.diag(V), var[0], rtol=1e-2, atol=1e-12)
    np.testing.assert_allclose(C, 0.0, atol=1e-12)


def test_cubature_is_exact_for_quadratic_costs():
    rng = np.random.default_rng(3)
    A = rng.normal(size=(4, 4))
    H, b = A @ A.T, rng.normal(size=4)
    B = rng.normal(size=(4, 4))
    S, m = B @ B.T, rng.normal(size=4)
    got, _ = pilco._cubature(lambda z: z @ H @ z + b @ z + 3.0, jnp.asarray(m), jnp.asarray(S))
    _, sd = pilco._cubature(lambda z: b @ z, jnp.asarray(m), jnp.asarray(S))
    np.testing.assert_allclose(sd, np.sqrt(b @ S @ b), rtol=1e-8)  # exact for a linear l
    np.testing.assert_allclose(got, np.trace(H @ S) + m @ H @ m + b @ m + 3.0, rtol=1e-8)


def test_propagation_through_a_gp_of_linear_dynamics_is_the_linear_gaussian_forward_pass():
    # x' = A x + B u, learned by the GPs from 150 points; the policy u = K x + k + N(0, Su)
    rng = np.random.default_rng(4)
    A = np.array([[1.0, 0.1], [-0.1, 0.95]])
    B = np.array([[0.0], [0.1]])
    Z = rng.uniform(-2, 2, size=(150, 3))
    Y = Z[:, :2] @ (A - np.eye(2)).T + Z[:, 2:] @ B.T
    params, _ = gp.fit(jnp.asarray(Z), jnp.asarray(Y), gp.initial_params(jnp.asarray(Z), jnp.asarray(Y)), iters=200)
    model = gp.condition(params, jnp.asarray(Z), jnp.asarray(Y))
    T = 6
    K, k, Su = np.tile([[-0.3, -0.2]], (T, 1, 1)), np.full((T, 1), 0.1), np.full((T, 1, 1), 0.01)
    mu0, S0 = np.array([0.5, -0.2]), 0.01 * np.eye(2)
    cost = lambda x, u, t: x @ x + 0.1 * u @ u  # noqa: E731
    c, (ms, Ss) = pilco.predicted_cost(cost, None, model, jnp.asarray(K), jnp.asarray(k), jnp.asarray(Su),
                                       jnp.asarray(mu0), jnp.asarray(S0))
    c_risk, _ = pilco.predicted_cost(cost, None, model, jnp.asarray(K), jnp.asarray(k), jnp.asarray(Su),
                                     jnp.asarray(mu0), jnp.asarray(S0), risk=1.0)
    assert np.all(np.asarray(c_risk) > np.asarray(c))  # + the cost's standard deviation, > 0 at every step
    m, S = mu0, S0
    for t in range(T):
        np.testing.assert_allclose(ms[t], m, atol=2e-3)
        np.testing.assert_allclose(Ss[t], S, atol=2e-3)
        mu, Suu = K[t] @ m + k[t], K[t] @ S @ K[t].T + Su[t]
        want = m @ m + np.trace(S) + 0.1 * (mu @ mu + np.trace(Suu))
        np.testing.assert_allclose(c[t], want, rtol=1e-2)
        F = A + B @ K[t]
        m, S = F @ m + B @ k[t], F @ S @ F.T + B @ Su[t] @ B.T


def test_choose_points_takes_the_newest_share_and_never_repeats():
    rng = np.random.default_rng(0)
    assert list(pilco.choose_points(5, 5, 10, 8, 0.5, rng)) == [0, 1, 2, 3, 4]  # fewer than max_points: all
    # a full ring of 10 written 23 times: the newest 4 sit in slots 2, 1, 0, 9
    idx = pilco.choose_points(23, 4, 10, 6, 0.5, rng)
    assert len(idx) == len(set(idx)) == 6 and set(idx) >= {2, 1, 0} & set(idx)
    assert len(set(idx) & {2, 1, 0, 9}) == 3
    # too few old transitions: the rest from the new ones
    idx = pilco.choose_points(12, 10, 20, 8, 0.25, rng)
    assert len(idx) == 8 and {0, 1} <= set(idx)


def test_bad_settings_are_one_line():
    with pytest.raises(ConfigError, match="pilco.buffer_points=10 is out of range; allowed: >= max_points"):
        PILCOConfig(max_points=20, buffer_points=10)
    with pytest.raises(ConfigError, match="pilco.recent_frac"):
        PILCOConfig(recent_frac=1.5)


def test_pilco_learns_pointmass_and_resumes_exactly(tmp_path):
    cfg = PILCOConfig(max_points=80, policy_iters=15, gp_iters=50)
    kw = dict(task="pointmass-v0", algo="pilco", seed=0, algo_config=cfg)
    train(TrainConfig(iterations=3, out=tmp_path / "a", **kw))
    rows = read_metrics(tmp_path / "a" / "metrics.csv")
    costs = [float(r["cost"]) for r in rows]
    assert costs[-1] < 0.3 * costs[0], costs
    # the model's prediction of the controller it sampled is near what the samples cost
    assert abs(float(rows[-1]["predicted_before"]) - costs[-1]) < 0.3 * costs[-1], rows[-1]
    assert [int(r["samples"]) for r in rows] == [20, 40, 60]  # 4 conditions x 5
    # stopped after iteration 1 and resumed: iteration 2 is the uninterrupted run's, and the
    # conditions optimized one after another give what they gave side by side (threads)
    kw["algo_config"] = dataclasses.replace(cfg, threads=1)
    train(TrainConfig(iterations=1, out=tmp_path / "b", **kw))
    train(TrainConfig(iterations=2, out=tmp_path / "b", **kw))
    assert metric_columns_equal(rows[:2], read_metrics(tmp_path / "b" / "metrics.csv"))


@pytest.mark.parametrize("backtracking", [False, True], ids=["zoom", "backtracking"])
def test_minimize_finds_rosenbrocks_minimum_and_never_keeps_a_non_finite_point(backtracking):
    from policysearch import optim

    rosen = lambda x: (1 - x[0]) ** 2 + 100 * (x[1] - x[0] ** 2) ** 2  # noqa: E731
    x, v = jax.jit(lambda x0: optim.minimize(rosen, x0, 200, backtracking))(jnp.array([-1.2, 1.0]))
    np.testing.assert_allclose(x, [1.0, 1.0], atol=1e-4)
    assert float(v) < 1e-8
    # NaN beyond x = 2: the minimum at 1.5 is found from 0 and no NaN point is returned
    walled = lambda x: jnp.where(x[0] < 2.0, (x[0] - 1.5) ** 2 + x[1] ** 2, jnp.nan)  # noqa: E731
    x, v = optim.minimize(walled, jnp.array([0.0, 1.0]), 50, backtracking)
    assert np.all(np.isfinite(np.asarray(x))) and np.isfinite(float(v))
    np.testing.assert_allclose(x, [1.5, 0.0], atol=1e-4)


_GRADIENT_AT_PEG2D_SIZE = """
import jax, jax.numpy as jnp, numpy as np
from policysearch import gp
from policysearch.algos import pilco
rng = np.random.default_rng(0)
D, E, n, T = 17, 14, 150, 3  # peg2d's sizes: [x; u] of 14 + 3, 150 GP points
Z = rng.normal(size=(n, D))
Y = 0.1 * np.tanh(Z[:, :E] + 0.3 * Z[:, E:E + 1]) + 0.01 * rng.normal(size=(n, E))
params = gp.GPParams(jnp.zeros((E, D)), jnp.full(E, -1.0), jnp.full(E, -4.0))
model = gp.condition(params, jnp.asarray(Z), jnp.asarray(Y))
K, k = 0.1 * rng.normal(size=(T, D - E, E)), 0.1 * rng.normal(size=(T, D - E))
Su, mu0, S0 = np.tile(0.01 * np.eye(D - E), (T, 1, 1)), 0.1 * rng.normal(size=E), 0.01 * np.eye(E)
cost = lambda x, u, t: x @ x + 0.1 * u @ u
J = jax.jit(lambda K, k: jnp.sum(pilco.predicted_cost(cost, None, model, K, k, jnp.asarray(Su),
                                                        jnp.asarray(mu0), jnp.asarray(S0))[0]))
gK, gk = jax.jit(jax.grad(J, argnums=(0, 1)))(jnp.asarray(K), jnp.asarray(k))
dK, dk = rng.normal(size=K.shape), rng.normal(size=k.shape)
eps = 1e-5
fd = (J(K + eps * dK, k + eps * dk) - J(K - eps * dK, k - eps * dk)) / (2 * eps)
print(float(fd), float(jnp.sum(gK * dK) + jnp.sum(gk * dk)))
"""


def test_the_predicted_costs_gradient_at_peg2d_size_finishes_and_matches_finite_differences():
    # jaxlib 0.10.2's concurrency-optimized CPU scheduler deadlocked in this reverse pass with
    # 150 GP points (policysearch turns it off on import); a child process, so a hang fails here
    import subprocess
    import sys

    try:
        out = subprocess.run([sys.executable, "-c", _GRADIENT_AT_PEG2D_SIZE], capture_output=True, text=True,
                             timeout=240, check=True).stdout
    except subprocess.TimeoutExpired:
        pytest.fail("the gradient of pilco.predicted_cost at peg2d's size did not finish in 240 s")
    fd, analytic = map(float, out.split())
    np.testing.assert_allclose(analytic, fd, rtol=1e-4)
