"""iLQG with the known model: the backward pass against the exact solution of a linear-
quadratic problem, MuJoCo's chained derivatives against perturbed rollouts, and the planner
on tasks."""

import numpy as np
import pytest

from policysearch import ilqg, tasks
from policysearch.run import TrainConfig, metric_columns_equal, read_metrics, train


def _lq_problem(rng, T=6, nS=3, dU=2):
    A = np.eye(nS) + 0.2 * rng.normal(size=(T, nS, nS))
    B = rng.normal(size=(T, nS, dU))
    Q = np.stack([M @ M.T for M in rng.normal(size=(T, nS, nS))])
    R = np.stack([M @ M.T + np.eye(dU) for M in rng.normal(size=(T, dU, dU))])
    q, r = rng.normal(size=(T, nS)), rng.normal(size=(T, dU))
    return A, B, Q, R, q, r


def _cost(x, u, Q, R, q, r):
    return sum(0.5 * x[t] @ Q[t] @ x[t] + q[t] @ x[t] + 0.5 * u[t] @ R[t] @ u[t] + r[t] @ u[t] for t in range(len(u)))


def _simulate(A, B, x0, policy):
    T, nS, dU = B.shape
    x, u = np.zeros((T, nS)), np.zeros((T, dU))
    x[0] = x0
    for t in range(T):
        u[t] = policy(t, x[t])
        if t + 1 < T:
            x[t + 1] = A[t] @ x[t] + B[t] @ u[t]
    return x, u


def test_backward_pass_solves_a_linear_quadratic_problem_exactly():
    rng = np.random.default_rng(0)
    A, B, Q, R, q, r = _lq_problem(rng)
    T, nS, dU = B.shape
    x0 = rng.normal(size=nS)
    # The nominal plan u = 0 and its states; the expansion around it.
    xn, un = _simulate(A, B, x0, lambda t, x: np.zeros(dU))
    ls = np.einsum("tij,tj->ti", Q, xn) + q
    lu = r.copy()
    g = ilqg.backward(A, B, ls, lu, Q, np.zeros((T, dU, nS)), R, mu=0.0)
    assert g.ok
    xg, ug = _simulate(A, B, x0, lambda t, x: un[t] + g.k[t] + g.K[t] @ (x - xn[t]))
    # The exact optimum: the cost is quadratic in the stacked actions, x = Phi x0 + Gamma u.
    Phi, Gam = np.zeros((T, nS, nS)), np.zeros((T, nS, T, dU))
    Phi[0] = np.eye(nS)
    for t in range(T - 1):
        Phi[t + 1] = A[t] @ Phi[t]
        Gam[t + 1] = np.einsum("ij,jsu->isu", A[t], Gam[t])
        Gam[t + 1, :, t] += B[t]
    Gm = Gam.reshape(T, nS, T * dU)
    H = sum(Gm[t].T @ Q[t] @ Gm[t] for t in range(T)) + np.kron(np.eye(T), np.eye(dU)) * 0
    H += np.block([[R[t] if s == t else np.zeros((dU, dU)) for s in range(T)] for t in range(T)])
    grad = sum(Gm[t].T @ (Q[t] @ Phi[t] @ x0 + q[t]) for t in range(T)) + r.reshape(-1)
    u_star = np.linalg.solve(H, -grad).reshape(T, dU)
    np.testing.assert_allclose(ug, u_star, atol=1e-9)
    # the predicted change of the full step is exact for a quadratic problem
    change = _cost(xg, ug, Q, R, q, r) - _cost(xn, un, Q, R, q, r)
    np.testing.assert_allclose(change, g.dV[0] + g.dV[1], rtol=1e-9)


def test_backward_pass_reports_an_indefinite_problem():
    rng = np.random.default_rng(1)
    A, B, Q, R, q, r = _lq_problem(rng)
    T, nS, dU = B.shape
    g = ilqg.backward(A, B, q, r, Q, np.zeros((T, dU, nS)), -R, mu=0.0)
    assert not g.ok


@pytest.mark.parametrize("name", ["swimmer-v0", "peg2d-v0"])
def test_chained_derivatives_predict_a_perturbed_rollout(name):
    task = tasks.make(name)
    model = ilqg.Model(task, task.train_conditions[0])
    rng = np.random.default_rng(2)
    U = 0.3 * rng.normal(size=(task.T, task.dU))
    ref = model.rollout(U)
    A, B, G = model.linearize(ref, 1e-6)
    du = 1e-4 * rng.normal(size=task.dU)
    U2 = U.copy()
    U2[3] += du
    new = model.rollout(U2)
    for t, pred in ((4, B[3] @ du), (6, A[5] @ A[4] @ B[3] @ du)):
        real = model.diff(new.states[t], ref.states[t])
        np.testing.assert_allclose(real, pred, atol=1e-3 * np.abs(pred).max())
        # and the task's state moves by G times it
        np.testing.assert_allclose(new.X[t] - ref.X[t], G[t] @ real, atol=2e-3 * np.abs(G[t] @ real).max() + 1e-12)


def test_ilqg_plans_on_pointmass_and_resumes_exactly(tmp_path):
    train(TrainConfig(task="pointmass-v0", algo="ilqg", iterations=6, seed=0, out=tmp_path / "a"))
    rows = read_metrics(tmp_path / "a" / "metrics.csv")
    assert all(int(r["samples"]) == 0 for r in rows)  # a planner: no samples of the task
    costs = [float(r["cost"]) for r in rows]
    assert all(b <= a + 1e-9 for a, b in zip(costs, costs[1:])), costs  # the line search never accepts a worse plan
    assert float(rows[-1]["metric"]) < 0.01  # every point mass ends at the origin
    train(TrainConfig(task="pointmass-v0", algo="ilqg", iterations=2, seed=0, out=tmp_path / "b"))
    train(TrainConfig(task="pointmass-v0", algo="ilqg", iterations=6, seed=0, out=tmp_path / "b"))
    assert metric_columns_equal(rows, read_metrics(tmp_path / "b" / "metrics.csv"))
