"""Tests of the GMM and its dynamics prior, against scikit-learn (a test-only dependency)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.stats
from sklearn.mixture import GaussianMixture

import policysearch  # noqa: F401  (enables float64)
from policysearch import gmm as G
from policysearch.dynamics import fit_dynamics

REG = 1e-6


def three_cluster_data(rng, n=600, Dp=4):
    """Points from a known, well-separated 3-cluster mixture."""
    means = np.array([np.zeros(Dp), np.full(Dp, 5.0), np.r_[-5.0, 5.0, np.zeros(Dp - 2)]])
    labels = rng.choice(3, size=n, p=[0.5, 0.3, 0.2])
    A = rng.normal(size=(3, Dp, Dp)) * 0.5
    return means[labels] + np.einsum("nde,ne->nd", A[labels], rng.normal(size=(n, Dp)))


def random_gmm(rng, K, Dp):
    R = rng.normal(size=(K, Dp, Dp))
    w = rng.dirichlet(np.ones(K))
    sigma = R @ np.swapaxes(R, 1, 2) + 0.1 * np.eye(Dp)
    return G.GMM(jnp.log(w), jnp.asarray(3 * rng.normal(size=(K, Dp))), jnp.asarray(sigma))


def to_sklearn(gmm):
    """A fitted-looking sklearn GaussianMixture holding our parameters."""
    K, Dp = gmm.mu.shape
    sigma = np.asarray(gmm.sigma)
    L = np.linalg.cholesky(sigma)
    sk = GaussianMixture(n_components=K, covariance_type="full")
    sk.weights_ = np.exp(np.asarray(gmm.log_weights))
    sk.means_ = np.asarray(gmm.mu)
    sk.covariances_ = sigma
    # sklearn's convention: precision = P P^T with P = L^-T where sigma = L L^T.
    sk.precisions_cholesky_ = np.swapaxes(np.linalg.inv(L), 1, 2)
    return sk


def test_log_likelihood_matches_sklearn_score_samples():
    rng = np.random.default_rng(0)
    gmm = random_gmm(rng, K=4, Dp=5)
    pts = rng.normal(size=(50, 5)) * 4
    sk = to_sklearn(gmm)
    ll = G.log_likelihood(gmm, jnp.asarray(pts))
    np.testing.assert_allclose(ll, sk.score_samples(pts), rtol=1e-10)
    log_r = G.responsibilities(gmm, jnp.asarray(pts))
    np.testing.assert_allclose(np.exp(log_r), sk.predict_proba(pts), atol=1e-10)


@pytest.mark.parametrize("K", [3, 6])
def test_em_matches_sklearn_from_the_same_initialization(K):
    """Same start, same EM: same local optimum (with K=6 a long path of a few hundred steps)."""
    rng = np.random.default_rng(1)
    pts = three_cluster_data(rng)
    key = jax.random.key(0)
    init = G.init_random_assignment(key, jnp.asarray(pts), None, K, REG)
    gmm, ll = G.fit(key, jnp.asarray(pts), K, init=init, max_iters=2000, tol=1e-12, reg=REG)
    sk = GaussianMixture(
        n_components=K,
        covariance_type="full",
        reg_covar=REG,
        tol=1e-12,
        max_iter=2000,
        weights_init=np.exp(np.asarray(init.log_weights)),
        means_init=np.asarray(init.mu),
        precisions_init=np.linalg.inv(np.asarray(init.sigma)),
    ).fit(pts)
    np.testing.assert_allclose(float(ll), sk.score(pts), rtol=1e-6)
    np.testing.assert_allclose(G.log_likelihood(gmm, jnp.asarray(pts)).mean(), ll, rtol=1e-12)
    np.testing.assert_allclose(np.exp(gmm.log_weights), sk.weights_, atol=1e-5)
    np.testing.assert_allclose(gmm.mu, sk.means_, atol=1e-4)
    if K == 3:  # EM found the three true clusters (their weights, in some order).
        assert sorted(np.round(np.exp(np.asarray(gmm.log_weights)), 1)) == [0.2, 0.3, 0.5]


def test_masked_rows_are_ignored():
    rng = np.random.default_rng(2)
    pts = three_cluster_data(rng, n=300)
    padded = np.concatenate([pts, np.full((77, pts.shape[1]), 1e6)])
    padded[-5:] = np.nan
    weights = np.r_[np.ones(len(pts)), np.zeros(77)]
    key = jax.random.key(3)
    gmm, ll = G.fit(key, jnp.asarray(pts), 3)
    gmm_p, ll_p = G.fit(key, jnp.asarray(padded), 3, weights=jnp.asarray(weights))
    np.testing.assert_allclose(ll_p, ll, rtol=1e-10)
    for a, b in zip(gmm, gmm_p):
        np.testing.assert_allclose(a, b, rtol=1e-8, atol=1e-10)


def test_fit_is_deterministic_and_warm_start_resumes():
    rng = np.random.default_rng(4)
    pts = jnp.asarray(three_cluster_data(rng, n=300))
    key = jax.random.key(5)
    a, ll_a = G.fit(key, pts, 3)
    b, ll_b = G.fit(key, pts, 3)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    # Warm starting from a converged fit stays there.
    c, ll_c = G.fit(key, pts, 3, init=a)
    np.testing.assert_allclose(ll_c, ll_a, rtol=1e-6)
    assert np.isfinite(ll_a)


def test_empty_cluster_gives_no_nan():
    rng = np.random.default_rng(6)
    pts = jnp.asarray(three_cluster_data(rng, n=200))
    Dp = pts.shape[1]
    init = G.init_random_assignment(jax.random.key(0), pts, None, 4, REG)
    # A cluster far from every point, with a tiny covariance: it gets no responsibility at all.
    init = G.GMM(
        init.log_weights,
        init.mu.at[3].set(1e4),
        init.sigma.at[3].set(1e-4 * jnp.eye(Dp)),
    )
    assert float(jnp.exp(G.responsibilities(init, pts)[:, 3]).sum()) == 0.0
    gmm, ll = G.fit(jax.random.key(0), pts, 4, init=init, max_iters=50)
    assert all(bool(jnp.all(jnp.isfinite(a))) for a in gmm) and np.isfinite(ll)
    # The rebooted cluster sits at the global moments with a tiny weight.
    np.testing.assert_allclose(gmm.mu[3], pts.mean(axis=0), atol=1e-10)
    assert float(jnp.exp(gmm.log_weights[3])) < 1e-10
    # More clusters than points: init leaves clusters empty, still no NaN.
    gmm, ll = G.fit(jax.random.key(1), pts[:5], 8)
    assert all(bool(jnp.all(jnp.isfinite(a))) for a in gmm) and np.isfinite(ll)


def niw_prior_reference(gmm, X, U, num_fit_points, strength):
    """Plain NumPy/SciPy loop over time steps."""
    w, mu, sigma = np.exp(np.asarray(gmm.log_weights)), np.asarray(gmm.mu), np.asarray(gmm.sigma)
    K, Dp = mu.shape
    out = []
    for t in range(X.shape[1] - 1):
        pts = np.concatenate([X[:, t], U[:, t], X[:, t + 1]], axis=-1)
        dens = np.stack(
            [w[k] * scipy.stats.multivariate_normal(mu[k], sigma[k]).pdf(pts) for k in range(K)], -1
        )
        p = (dens / dens.sum(axis=1, keepdims=True)).mean(axis=0)
        mu0 = p @ mu
        Phi = sum(p[k] * (sigma[k] + np.outer(mu[k] - mu0, mu[k] - mu0)) for k in range(K))
        n0 = strength * (num_fit_points - 2 - Dp) / num_fit_points
        out.append((mu0, strength * Phi, strength, n0))
    return out


def test_niw_prior_matches_a_plain_loop_and_is_positive_definite():
    rng = np.random.default_rng(7)
    N, T, dX, dU = 5, 6, 2, 1
    Dp = 2 * dX + dU
    X, U = rng.normal(size=(N, T, dX)), rng.normal(size=(N, T, dU))
    Xh, Uh = rng.normal(size=(20, T, dX)), rng.normal(size=(20, T, dU))
    history = G.transitions(jnp.asarray(Xh), jnp.asarray(Uh))
    assert history.shape == (20 * (T - 1), Dp)
    K = G.num_clusters(history.shape[0], min_samples_per_cluster=25)
    gmm, _ = G.fit(jax.random.key(0), history, K)
    prior = G.niw_prior(gmm, jnp.asarray(X), jnp.asarray(U), history.shape[0], strength=2.0)
    assert prior.mu0.shape == (T, Dp) and prior.Phi.shape == (T, Dp, Dp)
    assert prior.m.shape == (T,) and prior.n0.shape == (T,)
    for t, (mu0, Phi, m, n0) in enumerate(niw_prior_reference(gmm, X, U, history.shape[0], 2.0)):
        np.testing.assert_allclose(prior.mu0[t], mu0, atol=1e-10)
        np.testing.assert_allclose(prior.Phi[t], Phi, atol=1e-10)
        np.testing.assert_allclose(prior.m[t], m)
        np.testing.assert_allclose(prior.n0[t], n0)
    np.testing.assert_array_equal(prior.Phi, np.swapaxes(prior.Phi, -1, -2))
    assert np.all(np.linalg.eigvalsh(np.asarray(prior.Phi)) > 0)
    for field in prior:  # step T-1 repeats step T-2
        np.testing.assert_array_equal(field[-1], field[-2])
    # The prior plugs into the dynamics fit.
    dyn = fit_dynamics(jnp.asarray(X), jnp.asarray(U), prior=prior)
    assert all(bool(jnp.all(jnp.isfinite(a))) for a in dyn)


def test_niw_prior_of_points_far_from_every_cluster_is_finite():
    rng = np.random.default_rng(8)
    gmm = random_gmm(rng, K=3, Dp=5)
    X, U = 1e4 * np.ones((2, 4, 2)), 1e4 * np.ones((2, 4, 1))
    prior = G.niw_prior(gmm, jnp.asarray(X), jnp.asarray(U), 1000)
    assert all(bool(jnp.all(jnp.isfinite(a))) for a in prior)


@pytest.mark.parametrize(
    "num_points, max_clusters, expected",
    [
        (0, 20, 2),
        (79, 20, 2),
        (80, 20, 2),
        (120, 20, 3),
        (799, 20, 19),
        (800, 20, 20),
        (20 * 99, 20, 20),
        (400, 5, 5),
    ],
)
def test_num_clusters(num_points, max_clusters, expected):
    assert G.num_clusters(num_points, max_clusters=max_clusters) == expected


def test_inactive_clusters_make_a_padded_fit_equal_a_smaller_one():
    """K = 6 slots with 3 active equals a 3-cluster fit (one compilation serves every K)."""
    rng = np.random.default_rng(11)
    pts = jnp.asarray(np.concatenate([rng.normal(c, 0.3, size=(80, 4)) for c in (-2.0, 0.0, 2.0)]))
    key = jax.random.PRNGKey(5)
    small, ll_small = G.fit(key, pts, 3)
    active = jnp.arange(6) < 3
    big, ll_big = G.fit(key, pts, 6, active=active)
    np.testing.assert_allclose(ll_big, ll_small, rtol=1e-10)
    np.testing.assert_allclose(big.mu[:3], small.mu, rtol=1e-8, atol=1e-10)
    assert np.all(np.isneginf(np.asarray(big.log_weights[3:])))
    np.testing.assert_allclose(G.log_likelihood(big, pts), G.log_likelihood(small, pts), rtol=1e-10)
    X = jnp.asarray(rng.normal(size=(5, 4, 1)))
    U = jnp.asarray(rng.normal(size=(5, 4, 2)))
    pts2 = G.transitions(X, U)
    mix, _ = G.fit(key, pts2, 6, active=active)
    prior = G.niw_prior(mix, X, U, pts2.shape[0])
    assert all(np.all(np.isfinite(a)) for a in prior)
