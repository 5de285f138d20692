"""Analytic checks of the KL-constrained LQR (policysearch.lqr)."""

import jax.numpy as jnp
import numpy as np
import pytest
import scipy.linalg

import policysearch  # noqa: F401  (enables float64)
from policysearch import lqr
from policysearch.costs import QuadraticCost
from policysearch.dynamics import LinearDynamics
from policysearch.lingauss import from_covariance


def random_spd(rng, n, scale=1.0, floor=0.1):
    A = rng.normal(size=(n, n))
    return scale * (A @ A.T / n + floor * np.eye(n))


def random_problem(rng, T=20, dX=4, dU=2, noise=0.01):
    """A random, mildly stable time-varying linear system with a PD quadratic cost."""
    dZ = dX + dU
    F = np.zeros((T, dX, dZ))
    f = np.zeros((T, dX))
    D = np.zeros((T, dX, dX))
    for t in range(T - 1):
        A = np.eye(dX) + 0.1 * rng.normal(size=(dX, dX))
        A /= max(1.0, np.abs(np.linalg.eigvals(A)).max() / 0.99)
        F[t] = np.hstack([A, 0.3 * rng.normal(size=(dX, dU))])
        f[t] = 0.05 * rng.normal(size=dX)
        D[t] = noise * random_spd(rng, dX)
    dyn = LinearDynamics(
        jnp.asarray(F), jnp.asarray(f), jnp.asarray(D),
        jnp.asarray(rng.normal(size=dX)), jnp.asarray(0.01 * random_spd(rng, dX)),
    )
    C = np.stack([random_spd(rng, dZ) for _ in range(T)])
    c = rng.normal(size=(T, dZ))
    cost = QuadraticCost(jnp.asarray(C), jnp.asarray(c), jnp.zeros(T))
    return dyn, cost


def random_controller(rng, T, dX, dU, scale=0.3, var=0.2):
    """Random gains of size ~scale / sqrt(dX), so that the closed loop stays bounded."""
    return from_covariance(
        jnp.asarray(scale / np.sqrt(dX) * rng.normal(size=(T, dU, dX))),
        jnp.asarray(scale * rng.normal(size=(T, dU))),
        jnp.asarray(np.stack([var * random_spd(rng, dU) for _ in range(T)])),
    )


def riccati_reference(C, c, F, f, dX):
    """Plain NumPy backward recursion (the textbook one, written independently)."""
    T = C.shape[0]
    V, v = np.zeros((dX, dX)), np.zeros(dX)
    Ks, ks, Vs = [None] * T, [None] * T, [None] * T
    for t in reversed(range(T)):
        A, B = F[t][:, :dX], F[t][:, dX:]
        Qxx = C[t][:dX, :dX] + A.T @ V @ A
        Quu = C[t][dX:, dX:] + B.T @ V @ B
        Qux = C[t][dX:, :dX] + B.T @ V @ A
        qx = c[t][:dX] + A.T @ (v + V @ f[t])
        qu = c[t][dX:] + B.T @ (v + V @ f[t])
        K = -np.linalg.solve(Quu, Qux)
        k = -np.linalg.solve(Quu, qu)
        V = Qxx - Qux.T @ np.linalg.solve(Quu, Qux)
        v = qx + Qux.T @ k
        Ks[t], ks[t], Vs[t] = K, k, V
    return np.array(Ks), np.array(ks), np.array(Vs)


def test_backward_matches_hand_written_riccati():
    rng = np.random.default_rng(0)
    dX, dU = 4, 2
    dyn, cost = random_problem(rng, T=15, dX=dX, dU=dU)
    bw = lqr.backward(cost.C, cost.c, dyn)
    K, k, V = riccati_reference(np.asarray(cost.C), np.asarray(cost.c), np.asarray(dyn.F), np.asarray(dyn.f), dX)
    np.testing.assert_allclose(bw.K, K, rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(bw.k, k, rtol=1e-9, atol=1e-10)
    np.testing.assert_allclose(bw.V, V, rtol=1e-9, atol=1e-10)
    assert int(bw.fail_t) == -1


def _time_invariant(A, B, Q, R, T):
    dX, dU = B.shape
    F = np.zeros((T, dX, dX + dU))
    F[:-1] = np.hstack([A, B])
    C = np.broadcast_to(scipy.linalg.block_diag(Q, R), (T, dX + dU, dX + dU)).copy()
    dyn = LinearDynamics(jnp.asarray(F), jnp.zeros((T, dX)), jnp.zeros((T, dX, dX)), jnp.zeros(dX), jnp.zeros((dX, dX)))
    return dyn, QuadraticCost(jnp.asarray(C), jnp.zeros((T, dX + dU)), jnp.zeros(T))


def test_long_horizon_limit_is_the_discrete_are():
    rng = np.random.default_rng(1)
    dX, dU = 3, 2
    A = np.eye(dX) + 0.2 * rng.normal(size=(dX, dX))
    B = rng.normal(size=(dX, dU))
    Q, R = random_spd(rng, dX), random_spd(rng, dU)
    dyn, cost = _time_invariant(A, B, Q, R, T=400)
    bw = lqr.backward(cost.C, cost.c, dyn)
    P = scipy.linalg.solve_discrete_are(A, B, Q, R)
    G = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
    # V_0 of the finite-horizon problem has P_T = Q at the end (last step has no successor).
    np.testing.assert_allclose(bw.V[0], P, rtol=1e-8)
    np.testing.assert_allclose(bw.K[0], -G, rtol=1e-8, atol=1e-10)


def test_simulated_cost_equals_value_function():
    rng = np.random.default_rng(2)
    dX, dU, T = 3, 2, 30
    A = np.eye(dX) + 0.1 * rng.normal(size=(dX, dX))
    B = rng.normal(size=(dX, dU))
    Q, R = random_spd(rng, dX), random_spd(rng, dU)
    dyn, cost = _time_invariant(A, B, Q, R, T=T)
    bw = lqr.backward(cost.C, cost.c, dyn)
    x0 = rng.normal(size=dX)
    x, total = x0, 0.0
    for t in range(T):
        u = np.asarray(bw.K[t]) @ x + np.asarray(bw.k[t])
        total += 0.5 * x @ Q @ x + 0.5 * u @ R @ u
        x = A @ x + B @ u
    np.testing.assert_allclose(total, 0.5 * x0 @ np.asarray(bw.V[0]) @ x0, rtol=1e-10)
    # The forward pass + Laplace estimate give the same number for a (nearly) deterministic controller.
    ctrl = from_covariance(bw.K, bw.k, jnp.broadcast_to(1e-14 * jnp.eye(dU), (T, dU, dU)))
    dyn0 = dyn._replace(x0_mu=jnp.asarray(x0))
    np.testing.assert_allclose(lqr.estimate_cost(ctrl, dyn0, cost), total, rtol=1e-8)


def sample_trajectories(rng, ctrl, dyn, n):
    """Monte-Carlo trajectories x [n,T,dX], u [n,T,dU] of ctrl under linear-Gaussian dynamics."""
    T, dU, dX = ctrl.K.shape
    K, k, L = map(np.asarray, (ctrl.K, ctrl.k, ctrl.chol_S))
    F, f, D = map(np.asarray, (dyn.F, dyn.f, dyn.D))
    x = rng.multivariate_normal(np.asarray(dyn.x0_mu), np.asarray(dyn.x0_sigma), size=n)
    X, U = np.zeros((n, T, dX)), np.zeros((n, T, dU))
    for t in range(T):
        u = x @ K[t].T + k[t] + rng.normal(size=(n, dU)) @ L[t].T
        X[:, t], U[:, t] = x, u
        if t < T - 1:
            x = np.hstack([x, u]) @ F[t].T + f[t] + rng.multivariate_normal(np.zeros(dX), D[t], size=n)
    return X, U


def log_gauss(u, mean, cov):
    d = u - mean
    L = np.linalg.cholesky(cov)
    z = np.linalg.solve(L, d.T).T
    return -0.5 * np.sum(z**2, -1) - np.log(np.diag(L)).sum() - 0.5 * len(mean[0]) * np.log(2 * np.pi)


def test_trajectory_kl_matches_monte_carlo():
    rng = np.random.default_rng(3)
    T, dX, dU = 10, 3, 2
    dyn, _ = random_problem(rng, T=T, dX=dX, dU=dU, noise=0.05)
    p = random_controller(rng, T, dX, dU)
    q = random_controller(rng, T, dX, dU)
    X, U = sample_trajectories(rng, p, dyn, 40000)
    log_ratio = np.zeros(len(X))
    for t in range(T):
        x, u = X[:, t], U[:, t]
        mp = x @ np.asarray(p.K[t]).T + np.asarray(p.k[t])
        mq = x @ np.asarray(q.K[t]).T + np.asarray(q.k[t])
        log_ratio += log_gauss(u, mp, np.asarray(p.S[t])) - log_gauss(u, mq, np.asarray(q.S[t]))
    mc, se = log_ratio.mean(), log_ratio.std() / np.sqrt(len(X))
    kl = float(lqr.trajectory_kl(p, q, dyn))
    assert kl > 0
    assert abs(kl - mc) < 4 * se + 1e-3 * kl, (kl, mc, se)
    assert float(lqr.trajectory_kl(p, p, dyn)) == pytest.approx(0.0, abs=1e-9)


def test_forward_pass_matches_monte_carlo_moments():
    rng = np.random.default_rng(4)
    T, dX, dU = 8, 3, 2
    dyn, _ = random_problem(rng, T=T, dX=dX, dU=dU, noise=0.05)
    p = random_controller(rng, T, dX, dU)
    mu, sig = lqr.forward(p, dyn)
    X, U = sample_trajectories(rng, p, dyn, 60000)
    Z = np.concatenate([X, U], -1)
    np.testing.assert_allclose(Z.mean(0), mu, atol=0.02)
    emp = np.einsum("nti,ntj->tij", Z - Z.mean(0), Z - Z.mean(0)) / len(Z)
    np.testing.assert_allclose(emp, sig, atol=0.03)


@pytest.mark.parametrize("seed,kl_step", [(5, 0.2), (6, 1.0), (7, 0.05)])
def test_dual_search_hits_epsilon(seed, kl_step):
    rng = np.random.default_rng(seed)
    T, dX, dU = 30, 6, 3
    dyn, cost = random_problem(rng, T=T, dX=dX, dU=dU)
    prev = random_controller(rng, T, dX, dU, scale=0.5, var=1.0)
    eps = kl_step * T
    res = lqr.kl_constrained_update(cost, dyn, prev, jnp.asarray(1.0), jnp.asarray(eps))
    assert bool(res.converged) and not bool(res.pd_failed)
    assert abs(float(res.kl) - eps) < 0.1 * eps, (float(res.kl), eps, int(res.iterations))
    # The KL reported is the KL of the returned controller.
    np.testing.assert_allclose(lqr.trajectory_kl(res.ctrl, prev, dyn), res.kl, rtol=1e-8)
    # And the constrained step improves the expected cost.
    assert lqr.estimate_cost(res.ctrl, dyn, cost) < lqr.estimate_cost(prev, dyn, cost)


def test_dual_search_inactive_constraint_returns_unconstrained_optimum():
    rng = np.random.default_rng(8)
    T, dX, dU = 10, 3, 2
    dyn, cost = random_problem(rng, T=T, dX=dX, dU=dU)
    prev = random_controller(rng, T, dX, dU)
    res = lqr.kl_constrained_update(cost, dyn, prev, jnp.asarray(1.0), jnp.asarray(1e12))
    assert bool(res.converged) and float(res.kl) < 1e12
    assert float(res.eta) == pytest.approx(lqr.DualConfig().min_eta)


def test_non_pd_quu_is_repaired_by_raising_eta():
    rng = np.random.default_rng(9)
    T, dX, dU = 10, 3, 2
    dyn, cost = random_problem(rng, T=T, dX=dX, dU=dU)
    C = np.array(cost.C)
    C[4, dX:, dX:] = -5.0 * np.eye(dU)  # concave in u at t = 4
    cost = cost._replace(C=jnp.asarray(C))
    prev = random_controller(rng, T, dX, dU)
    C_aug, c_aug = lqr.augmented_cost(cost, prev, jnp.asarray(1e-3))
    assert int(lqr.backward(C_aug, c_aug, dyn).fail_t) >= 4
    res = lqr.kl_constrained_update(cost, dyn, prev, jnp.asarray(1e-3), jnp.asarray(0.5 * T))
    assert not bool(res.pd_failed)
    assert np.all(np.linalg.eigvalsh(np.asarray(res.ctrl.S)) > 0)


def test_impossible_repair_reports_the_time_step():
    rng = np.random.default_rng(10)
    T, dX, dU = 10, 3, 2
    dyn, cost = random_problem(rng, T=T, dX=dX, dU=dU)
    F = np.array(dyn.F)
    F[6] = np.nan
    prev = random_controller(rng, T, dX, dU)
    res = lqr.kl_constrained_update(cost, dyn._replace(F=jnp.asarray(F)), prev, jnp.asarray(1.0), jnp.asarray(2.0))
    assert bool(res.pd_failed) and not bool(res.converged)
    assert int(res.fail_t) == 6


def test_step_multiplier_rule():
    # Actual improvement equal to predicted: the model is trusted, grow by the cap 5.
    assert float(lqr.step_multiplier(1.0, 10.0, 8.0, 8.0)) == pytest.approx(5.0)
    # No actual improvement: mult = pred / (2 pred) = 0.5.
    assert float(lqr.step_multiplier(1.0, 10.0, 8.0, 10.0)) == pytest.approx(0.5)
    # Things got worse: shrink by the floor 0.1, and the step is clipped to [0.01, 10].
    assert float(lqr.step_multiplier(0.05, 10.0, 8.0, 30.0)) == pytest.approx(0.01)
    assert float(lqr.step_multiplier(4.0, 10.0, 8.0, 8.0)) == pytest.approx(10.0)
