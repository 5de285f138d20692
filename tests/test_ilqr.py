"""iLQR/iLQG with the known model: the backward pass against the exact solution of a linear-
quadratic problem, MuJoCo's finite differences against a linear model's analytic derivatives
and against perturbed rollouts, one-iteration convergence on a linear system, a pendulum
swing-up within torque limits, receding-horizon control, and the `ilqg` planner on tasks."""

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from policysearch import ilqr, tasks
from policysearch.run import TrainConfig, metric_columns_equal, read_metrics, train
from policysearch.tasks.base import Condition, Task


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


@pytest.mark.parametrize("regularize", ["control", "state"])
def test_backward_pass_solves_a_linear_quadratic_problem_exactly(regularize):
    rng = np.random.default_rng(0)
    A, B, Q, R, q, r = _lq_problem(rng)
    T, nS, dU = B.shape
    x0 = rng.normal(size=nS)
    # The nominal plan u = 0 and its states; the expansion around it.
    xn, un = _simulate(A, B, x0, lambda t, x: np.zeros(dU))
    ls = np.einsum("tij,tj->ti", Q, xn) + q
    lu = r.copy()
    g = ilqr.backward(A, B, ls, lu, Q, np.zeros((T, dU, nS)), R, mu=0.0, regularize=regularize)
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


@pytest.mark.parametrize("regularize", ["control", "state"])
@pytest.mark.parametrize("mu", [0.5, 10.0, 100.0])
def test_the_predicted_change_is_the_models_own_under_regularized_gains(regularize, mu):
    """With mu > 0 the gains are not the optimum's, but alpha dV[0] + alpha^2 dV[1] is still
    exactly what they change the quadratic model by, at every step size alpha (the line
    search's yardstick)."""
    rng = np.random.default_rng(2)
    A, B, Q, R, q, r = _lq_problem(rng, T=8)
    T, nS, dU = B.shape
    x0 = rng.normal(size=nS)
    xn, un = _simulate(A, B, x0, lambda t, x: np.zeros(dU))
    g = ilqr.backward(A, B, np.einsum("tij,tj->ti", Q, xn) + q, r, Q, np.zeros((T, dU, nS)), R, mu=mu,
                      regularize=regularize)
    assert g.ok
    for alpha in (1.0, 0.5, 0.125):
        xg, ug = _simulate(A, B, x0, lambda t, x: un[t] + alpha * g.k[t] + g.K[t] @ (x - xn[t]))
        change = _cost(xg, ug, Q, R, q, r) - _cost(xn, un, Q, R, q, r)
        np.testing.assert_allclose(change, alpha * g.dV[0] + alpha**2 * g.dV[1], rtol=1e-9)
    assert g.dV[0] + g.dV[1] > ilqr.backward(A, B, np.einsum("tij,tj->ti", Q, xn) + q, r, Q, np.zeros((T, dU, nS)),
                                             R, mu=0.0).dV.sum()  # a regularized step falls less than the optimum


def test_state_regularization_reaches_the_last_step():
    rng = np.random.default_rng(3)
    A, B, Q, R, q, r = _lq_problem(rng)
    T, nS, dU = B.shape
    R[-1] = 0.0  # no action cost at the last step: its Q_uu is singular without regularization
    args = (A, B, q, r, Q, np.zeros((T, dU, nS)), R)
    assert not ilqr.backward(*args, mu=0.0, regularize="state").ok
    assert ilqr.backward(*args, mu=1.0, regularize="state").ok and ilqr.backward(*args, mu=1.0).ok


@pytest.mark.parametrize("regularize", ["control", "state"])
def test_backward_pass_reports_an_indefinite_problem(regularize):
    rng = np.random.default_rng(1)
    A, B, Q, R, q, r = _lq_problem(rng)
    T, nS, dU = B.shape
    g = ilqr.backward(A, B, q, r, Q, np.zeros((T, dU, nS)), -R, mu=0.0, regularize=regularize)
    assert not g.ok


@pytest.mark.parametrize("name", ["swimmer-v0", "peg2d-v0"])
def test_chained_derivatives_predict_a_perturbed_rollout(name):
    task = tasks.make(name)
    plant = ilqr.Plant(task, task.train_conditions[0], ilqr.Config(threads=2))
    rng = np.random.default_rng(2)
    U = 0.3 * rng.normal(size=(task.T, task.dU))
    ref = plant.rollout(U)
    A, B, G = plant.linearize(ref)
    serial = ilqr.Plant(task, task.train_conditions[0], ilqr.Config(threads=1)).linearize(ref)
    for a, b in zip((A, B, G), serial):  # the threads split the time steps, nothing else
        np.testing.assert_array_equal(a, b)
    du = 1e-4 * rng.normal(size=task.dU)
    U2 = U.copy()
    U2[3] += du
    new = plant.rollout(U2)
    for t, pred in ((4, B[3] @ du), (6, A[5] @ A[4] @ B[3] @ du)):
        real = plant.diff(new.states[t], ref.states[t])
        np.testing.assert_allclose(real, pred, atol=1e-3 * np.abs(pred).max())
        # and the task's state moves by G times it
        np.testing.assert_allclose(new.X[t] - ref.X[t], G[t] @ real, atol=2e-3 * np.abs(G[t] @ real).max() + 1e-12)


# ----------------------------------------------------------------------------- small test tasks

SPRING = """<mujoco><option timestep="0.01" integrator="Euler" gravity="0 0 0"/>
<worldbody><body><joint name="x" type="slide" axis="1 0 0" stiffness="{k}" damping="0"/>
<geom type="sphere" size="0.1" mass="{m}"/></body></worldbody>
<actuator><motor joint="x" gear="{g}"/></actuator></mujoco>"""

PENDULUM = """<mujoco><option timestep="0.01"/>
<worldbody><body><joint name="hinge" type="hinge" axis="0 1 0" damping="0.05"/>
<geom type="capsule" fromto="0 0 0 0 0 -0.5" size="0.03" mass="1"/></body></worldbody>
<actuator><motor joint="hinge" ctrllimited="true" ctrlrange="-{limit} {limit}"/></actuator></mujoco>"""


@dataclasses.dataclass(frozen=True)
class SmallConfig:
    T: int = 40
    frame_skip: int = 2


class SpringMass(Task):
    """A linear MuJoCo system: a mass on a spring (semi-implicit Euler), a quadratic cost."""

    name, version, metric_name = "springmass", 0, "final |x|"
    k, m, g = 4.0, 2.0, 3.0

    def __init__(self, config: SmallConfig = SmallConfig()):
        self.config, self.T, self.frame_skip = config, config.T, config.frame_skip
        self.state_labels = ("x", "v")
        self.obs_idx, self.pos_idx, self.vel_idx = np.arange(2), np.array([0]), np.array([1])
        self.train_conditions = (Condition("train0", (1.0,), (0.5,)),)
        self.test_conditions = ()

    def make_model(self, condition):
        return mujoco.MjModel.from_xml_string(SPRING.format(k=self.k, m=self.m, g=self.g))

    def state(self, phys, condition):
        return np.concatenate([phys.qpos, phys.qvel], axis=1)

    def cost_terms(self, x, u, t):
        final = jnp.where(t == self.T - 1, 10.0, 1.0)
        return {"state": final * (x[0] ** 2 + 0.1 * x[1] ** 2), "action": 0.05 * jnp.sum(u**2)}

    def metric(self, X, U, condition):
        return np.abs(X[:, -1, 0])

    def analytic(self):
        """A, B of one control step: per physics step v' = v + h (g u - k x)/m, x' = x + h v'."""
        h = 0.01
        A1 = np.array([[1 - h * h * self.k / self.m, h], [-h * self.k / self.m, 1.0]])
        B1 = np.array([[h * h * self.g / self.m], [h * self.g / self.m]])
        A, B = np.eye(2), np.zeros((2, 1))
        for _ in range(self.frame_skip):
            A, B = A1 @ A, A1 @ B + B1
        return A, B


class Pendulum(Task):
    """Swing-up with a torque limit below the weight's torque (m g l / 2 = 2.45 N m)."""

    name, version, metric_name = "pendulum", 0, "final angle from upright"
    limit = 1.5

    def __init__(self, config: SmallConfig = SmallConfig(T=150, frame_skip=2)):
        self.config, self.T, self.frame_skip = config, config.T, config.frame_skip
        self.state_labels = ("theta", "omega")
        self.obs_idx, self.pos_idx, self.vel_idx = np.arange(2), np.array([0]), np.array([1])
        self.train_conditions = (Condition("train0", (0.0,), (0.0,)),)
        self.test_conditions = ()

    def make_model(self, condition):
        return mujoco.MjModel.from_xml_string(PENDULUM.format(limit=self.limit))

    def state(self, phys, condition):
        return np.concatenate([phys.qpos, phys.qvel], axis=1)

    def cost_terms(self, x, u, t):
        final = jnp.where(t == self.T - 1, 100.0, 0.1)
        up = 1.0 + jnp.cos(x[0])  # 0 upright (theta = pi), 2 hanging
        return {"up": final * (up + 0.01 * x[1] ** 2), "action": 1e-3 * jnp.sum(u**2)}

    def metric(self, X, U, condition):
        return np.abs(np.angle(np.exp(1j * (X[:, -1, 0] - np.pi))))


@pytest.mark.parametrize("centred", [True, False])
def test_finite_differences_match_a_linear_models_analytic_derivatives(centred):
    task = SpringMass()
    plant = ilqr.Plant(task, task.train_conditions[0], ilqr.Config(centred=centred, threads=1))
    traj = plant.rollout(np.full((task.T, 1), 0.3))
    A, B, G = plant.linearize(traj)
    A_ref, B_ref = task.analytic()
    np.testing.assert_allclose(A, np.broadcast_to(A_ref, A.shape), atol=1e-7)
    np.testing.assert_allclose(B, np.broadcast_to(B_ref, B.shape), atol=1e-7)
    np.testing.assert_allclose(G, np.broadcast_to(np.eye(2), G.shape), atol=1e-7)


def _lq_optimum(task, x0):
    """The exact optimum of SpringMass's problem by stacked least squares."""
    A, B = task.analytic()
    T = task.T
    w = np.where(np.arange(T) == T - 1, 10.0, 1.0)
    Phi, Gam = np.zeros((T, 2, 2)), np.zeros((T, 2, T))
    Phi[0] = np.eye(2)
    for t in range(T - 1):
        Phi[t + 1] = A @ Phi[t]
        Gam[t + 1] = A @ Gam[t]
        Gam[t + 1, :, t] += B[:, 0]
    Q = [w[t] * np.diag([1.0, 0.1]) for t in range(T)]
    H = sum(2 * Gam[t].T @ Q[t] @ Gam[t] for t in range(T)) + 2 * 0.05 * np.eye(T)
    g = sum(2 * Gam[t].T @ Q[t] @ Phi[t] @ x0 for t in range(T))
    return np.linalg.solve(H, -g)


def test_ilqr_on_a_linear_system_converges_in_one_iteration_to_the_lqr_solution():
    task = SpringMass()
    plant = ilqr.Plant(task, task.train_conditions[0], ilqr.Config(mu_init=0.0, threads=1))
    u_star = _lq_optimum(task, np.array([1.0, 0.5]))
    res = ilqr.optimize(plant, np.zeros((task.T, 1)), iterations=1)
    assert res.reason == "iterations" and res.iterations == 1
    np.testing.assert_allclose(res.traj.U[:, 0], u_star, atol=1e-6 * np.abs(u_star).max())
    # and from there the next iteration predicts no further fall
    again = ilqr.iterate(plant, res.traj, res.schedule)
    assert again.event == "converged"


def test_ilqr_stops_without_descent_at_the_largest_regularization_and_keeps_its_best_plan():
    task = SpringMass()
    plant = ilqr.Plant(task, task.train_conditions[0], ilqr.Config(tol=0.0, mu_max=1e3, threads=1))
    res = ilqr.optimize(plant, np.zeros((task.T, 1)), iterations=200)
    assert res.reason == "no_descent", res.reason
    assert all(b <= a for a, b in zip(res.costs, res.costs[1:]))  # never accepts a worse plan
    assert float(np.sum(res.traj.cost)) == min(res.costs)
    u_star = _lq_optimum(task, np.array([1.0, 0.5]))
    np.testing.assert_allclose(res.traj.U[:, 0], u_star, atol=1e-4 * np.abs(u_star).max())


def test_ilqr_that_cannot_descend_says_so_at_the_default_tolerance_and_keeps_its_plan(monkeypatch):
    """Wrong derivatives (B's sign flipped): no step lowers the cost. A large mu shrinks the
    predicted fall below tol |cost| long before mu_max, which must not read as converged."""
    task = SpringMass()
    plant = ilqr.Plant(task, task.train_conditions[0], ilqr.Config(mu_max=1e6, threads=1))
    true_linearize = plant.linearize
    monkeypatch.setattr(plant, "linearize", lambda traj, t0=0: (lambda A, B, G: (A, -B, G))(*true_linearize(traj, t0)))
    res = ilqr.optimize(plant, np.zeros((task.T, 1)), iterations=50)
    assert res.reason == "no_descent" and res.iterations == 1, (res.reason, res.iterations)
    assert res.costs[0] == res.costs[-1]


def test_ilqr_converges_where_the_control_hessian_is_singular_without_regularization(monkeypatch):
    """No action cost at the last step (whose action moves nothing the cost sees): Q_uu is 0
    there at mu = 0, so the unregularized check of convergence uses mu_min instead."""
    task = SpringMass()
    plant = ilqr.Plant(task, task.train_conditions[0], ilqr.Config(threads=1))
    expand = ilqr.cost_expansion

    def no_last_action_cost(*args):
        ls, lv, lss, lvs, lvv = (np.array(a) for a in expand(*args))
        lv[-1], lvs[-1], lvv[-1] = 0.0, 0.0, 0.0
        return ls, lv, lss, lvs, lvv

    monkeypatch.setattr(ilqr, "cost_expansion", no_last_action_cost)
    traj = plant.rollout(np.zeros((task.T, 1)))
    A, B, G = plant.linearize(traj)
    assert not ilqr.backward(A, B, *no_last_action_cost(plant, traj, G), 0.0).ok  # singular at mu = 0
    res = ilqr.optimize(plant, np.zeros((task.T, 1)), iterations=50)
    assert res.reason == "converged", (res.reason, res.iterations)


def test_a_diverged_rollout_repeats_its_last_state_within_bounds():
    task = SpringMass()
    plant = ilqr.Plant(task, task.train_conditions[0], ilqr.Config(threads=1))
    V = np.full((task.T, 1), 50.0)  # pushes the mass far beyond max_abs_state
    task.max_abs_state = 3.0
    traj = plant.rollout(V)
    assert traj.diverged and np.all(np.isfinite(traj.states))
    i = np.flatnonzero(np.all(traj.X == traj.X[-1], axis=1))[0]  # the last step within bounds
    assert 0 < i < task.T - 1 and np.all(traj.states[i:] == traj.states[i])
    assert traj.states[-1, 0] > 0  # MuJoCo's time: a state, not zeros (a restart from it goes on)


def test_ilqr_swings_a_torque_limited_pendulum_up():
    task = Pendulum()
    plant = ilqr.Plant(task, task.train_conditions[0], ilqr.Config(limits="squash", threads=1))
    V0 = 0.1 * np.random.default_rng(0).normal(size=(task.T, 1))  # hanging at rest is a saddle point
    res = ilqr.optimize(plant, V0, iterations=100)
    assert np.all(np.abs(res.traj.U) <= task.limit + 1e-12)  # the limits hold in every rollout by construction
    assert np.abs(res.traj.U).max() > 0.99 * task.limit  # and bind: a direct lift is impossible
    assert float(task.metric(res.traj.X[None], res.traj.U[None], None)[0]) < 0.1, res.reason


def test_mpc_replays_exactly_and_regulates_the_linear_system():
    task = SpringMass(SmallConfig(T=30))
    plant = ilqr.Plant(task, task.train_conditions[0], ilqr.Config(threads=1))
    out = ilqr.mpc(plant, steps=30, horizon=15, commit=3, iterations=3)
    assert len(out.reasons) == 10
    replay = plant.rollout(out.U)  # the executed actions, open loop from the start
    np.testing.assert_array_equal(replay.X, out.X)
    # shorter windows than the episode cost something against the full plan, but not much
    mpc_cost = float(np.sum(replay.cost))
    full = float(np.sum(ilqr.optimize(plant, np.zeros((30, 1)), 5).traj.cost))
    idle = float(np.sum(plant.rollout(np.zeros((30, 1))).cost))
    assert full <= mpc_cost < full + 0.5 * (idle - full), (full, mpc_cost, idle)
    # one window over the whole episode is the plan itself
    whole = ilqr.mpc(plant, steps=30, horizon=30, commit=30, iterations=5, first_iterations=5)
    np.testing.assert_allclose(float(np.sum(plant.rollout(whole.U).cost)), full, rtol=1e-9)
    with pytest.raises(ValueError, match="commit"):
        ilqr.mpc(plant, steps=10, horizon=5, commit=6, iterations=1)


def test_mpc_backtracks_past_a_flagged_window_and_stays_one_simulation():
    task = SpringMass(SmallConfig(T=30))
    plant = ilqr.Plant(task, task.train_conditions[0], ilqr.Config(threads=1))
    calls = []

    def once(X):  # flags the executed steps of the 5th window it sees, once
        calls.append(len(X))
        return np.full(len(X), len(calls) == 5)

    out = ilqr.mpc(plant, steps=30, horizon=15, commit=3, iterations=2, guard=once, backtrack=6, retries=2)
    assert out.backtracks == ((12, 6),)  # window 5 starts at step 12; back 6 steps
    assert len(calls) == 10 + 1 + 2  # 10 windows, the flagged one, windows 6 and 9 again
    assert len(out.reasons) == len(out.window_costs) == 10  # one per executed window
    np.testing.assert_array_equal(plant.rollout(out.U).X, out.X)  # still one continuing simulation
    plain = ilqr.mpc(plant, steps=30, horizon=15, commit=3, iterations=2)
    # the world, warm start and regularization were restored: on a linear system, where one
    # iteration converges, the replanned windows are the plain run's
    np.testing.assert_array_equal(out.X[:6], plain.X[:6])
    np.testing.assert_allclose(out.X, plain.X, atol=1e-9)
    # a guard that flags everything: each restart point is retried `retries` times, then kept
    always = ilqr.mpc(plant, steps=12, horizon=6, commit=3, iterations=1, guard=lambda X: np.ones(len(X), bool),
                      backtrack=3, retries=2)
    assert [b for _, b in always.backtracks] == [0, 0, 3, 3, 6, 6]  # step 3 goes back to 0: exhausted
    np.testing.assert_array_equal(plant.rollout(always.U[:12]).X[:12], always.X)


def test_squash_needs_limits_on_every_actuator():
    task = SpringMass()
    with pytest.raises(ValueError, match="ctrlrange on every actuator"):
        ilqr.Plant(task, task.train_conditions[0], ilqr.Config(limits="squash"))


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


def test_known_dynamics_are_the_linear_models_own():
    task = SpringMass()
    plant = ilqr.Plant(task, task.train_conditions[0], ilqr.Config(threads=1))
    traj = plant.rollout(np.full((task.T, 1), 0.3))
    dyn = ilqr.known_dynamics(plant, traj, noise=1e-6)
    A, B = task.analytic()
    np.testing.assert_allclose(dyn.F[:-1], np.broadcast_to(np.concatenate([A, B], 1), dyn.F[:-1].shape), atol=1e-7)
    np.testing.assert_allclose(dyn.f[:-1], 0.0, atol=1e-8)  # linear: no offset
    assert np.all(dyn.F[-1] == 0) and np.all(dyn.D[-1] == 0)  # the last step has no successor
    np.testing.assert_array_equal(dyn.x0_mu, traj.X[0])


def test_known_dynamics_at_several_trajectories_average_them_with_the_residuals_as_noise():
    rng = np.random.default_rng(0)
    # linear: every linearization is the model's, the residuals vanish, the start is their mean
    task = SpringMass()
    plant = ilqr.Plant(task, task.train_conditions[0], ilqr.Config(threads=1))
    starts = [plant.start.copy() for _ in range(3)]
    for s in starts:
        s[1:3] += 0.1 * rng.normal(size=2)  # qpos, qvel after the time
    trajs = [plant.rollout(rng.normal(size=(task.T, 1)), start=s) for s in starts]
    dyn = ilqr.known_dynamics(plant, trajs, noise=1e-6)
    A, B = task.analytic()
    np.testing.assert_allclose(dyn.F[:-1], np.broadcast_to(np.concatenate([A, B], 1), dyn.F[:-1].shape), atol=1e-7)
    np.testing.assert_allclose(dyn.D[:-1], np.broadcast_to(1e-6 * np.eye(task.dX), dyn.D[:-1].shape), atol=1e-12)
    X0 = np.stack([t.X[0] for t in trajs])
    np.testing.assert_allclose(dyn.x0_mu, X0.mean(0))
    np.testing.assert_allclose(dyn.x0_sigma, np.cov(X0.T, bias=True) + 1e-6 * np.eye(task.dX), atol=1e-12)
    # nonlinear: F is the mean of the trajectories' own linearizations, f and D the mean and the
    # covariance of what that mean model leaves unexplained
    task = Pendulum()
    plant = ilqr.Plant(task, task.train_conditions[0], ilqr.Config(threads=1))
    trajs = [plant.rollout(0.5 * rng.normal(size=(task.T, 1))) for _ in range(4)]
    dyn = ilqr.known_dynamics(plant, trajs, noise=1e-6)
    own = [ilqr.known_dynamics(plant, t, noise=1e-6) for t in trajs]
    np.testing.assert_allclose(dyn.F, np.mean([d.F for d in own], 0), atol=1e-12)
    assert np.abs(own[0].F[:-1] - own[1].F[:-1]).max() > 1e-3  # the trajectories do linearize differently
    t = task.T // 2
    r = np.stack([tr.X[t + 1] - dyn.F[t] @ np.concatenate([tr.X[t], tr.U[t]]) for tr in trajs])
    np.testing.assert_allclose(dyn.f[t], r.mean(0), atol=1e-12)
    np.testing.assert_allclose(dyn.D[t], np.cov(r.T, bias=True) + 1e-6 * np.eye(task.dX), atol=1e-12)
    spread = np.linalg.eigvalsh(dyn.D[:-1] - 1e-6 * np.eye(task.dX)).max()
    assert spread > 1e-8, spread  # the noise is the trajectories' spread, not only the floor


@pytest.mark.parametrize("linearize", ["mean", "samples"])
def test_gps_known_trains_a_network_on_pointmass_and_resumes_exactly(tmp_path, linearize):
    from policysearch.config import GPSKnownConfig

    # the initial controllers optimized by iLQR first
    cfg = GPSKnownConfig(plan_iterations=10, linearize=linearize)
    train(TrainConfig(task="pointmass-v0", algo="gps-known", iterations=3, seed=0, out=tmp_path / "a",
                      algo_config=cfg))
    rows = read_metrics(tmp_path / "a" / "metrics.csv")
    steps = [int(r["model_steps"]) for r in rows]
    assert steps[0] > 0  # the plans' rollouts are counted; each iteration's mean rollout too,
    if linearize == "mean":  # but the samples are linearized where they are: no model rollout
        assert all(b > a for a, b in zip(steps, steps[1:]))
    else:
        assert len(set(steps)) == 1
    assert int(rows[-1]["samples"]) == 3 * 4 * 5  # and the samples apart from them
    # the network alone, on the training starts and on starts it never saw
    assert float(rows[-1]["policy/train_metric"]) < 0.02 and float(rows[-1]["policy/test_metric"]) < 0.02
    for iterations in (1, 3):
        train(TrainConfig(task="pointmass-v0", algo="gps-known", iterations=iterations, seed=0, out=tmp_path / "b",
                          algo_config=cfg))
    assert metric_columns_equal(rows, read_metrics(tmp_path / "b" / "metrics.csv"))


@pytest.mark.parametrize("name", ["humanoid-run-v0", "walker-v0"])
def test_the_state_jacobian_shortcut_matches_differentiating_the_tasks_state(name, monkeypatch):
    task = tasks.make(name, ["T=5"])
    assert task.state_is_qpos_qvel
    plant = ilqr.Plant(task, task.train_conditions[0], ilqr.Config(threads=1))
    rng = np.random.default_rng(3)
    traj = plant.rollout(0.1 * rng.normal(size=(task.T, task.dU)))
    d = mujoco.MjData(plant.model)
    fast = plant._state_jacobian(d, traj.states[3])
    monkeypatch.setattr(type(task), "state_is_qpos_qvel", False)  # the generic path: differences of task.state
    slow = plant._state_jacobian(d, traj.states[3])
    np.testing.assert_allclose(fast, slow, atol=1e-7)


def test_gps_known_without_planning_starts_from_the_task_s_own_controllers():
    """plan_iterations 0: the initial controllers are the task's (as `gps` starts from), not
    the backward pass's feedback around their rollout; with planning they differ."""
    import importlib

    from policysearch.config import GPSConfig, GPSKnownConfig

    gps_known, gps = (importlib.import_module(f"policysearch.algos.{m}") for m in ("gps_known", "gps"))
    task = tasks.make("pointmass-v0")
    key = jax.random.PRNGKey(0)
    plain = gps.init(GPSConfig(), task, key).traj.ctrl
    kept = gps_known.init(GPSKnownConfig(), task, key)
    for a, b in zip(kept.traj.ctrl, plain):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert int(kept.model_steps) == 0
    planned = gps_known.init(GPSKnownConfig(plan_iterations=3), task, key)
    assert not np.allclose(np.asarray(planned.traj.ctrl.k), np.asarray(plain.k))
    assert int(planned.model_steps) > 0


def test_gps_known_at_the_samples_needs_their_mujoco_states():
    import importlib

    from policysearch.config import GPSKnownConfig
    from policysearch.sampler import LockstepSampler

    gps_known = importlib.import_module("policysearch.algos.gps_known")
    task = tasks.make("pointmass-v0")
    cfg = GPSKnownConfig(linearize="samples")
    state = gps_known.init(cfg, task, jax.random.PRNGKey(0))
    traj = LockstepSampler().sample(task, gps_known.policy(cfg, state, task), task.train_conditions, 2,
                                    jax.random.PRNGKey(1))  # not recorded
    with pytest.raises(gps_known.Error, match="needs the samples' MuJoCo states"):
        gps_known.known_dynamics(cfg, task, state, traj)


def test_derivative_outliers_are_replaced_by_the_nearest_other_step():
    rng = np.random.default_rng(0)
    A = rng.normal(size=(8, 3, 3))
    B = rng.normal(size=(8, 3, 2))
    A[5] *= 1e4  # a step across a constraint's activation
    A[6, 0, 0] = np.nan
    bad = ilqr.derivative_outliers(A, 50.0)
    np.testing.assert_array_equal(np.flatnonzero(bad), [5, 6])
    assert not ilqr.derivative_outliers(A[:5], 50.0).any() and not ilqr.derivative_outliers(A, 0.0).any()
    A2, B2 = ilqr._replace_outliers(A, B, bad)
    np.testing.assert_array_equal(A2[5], A[4])  # nearest good step, the earlier on a tie
    np.testing.assert_array_equal(A2[6], A[7])
    np.testing.assert_array_equal(B2[[5, 6]], B[[4, 7]])
    np.testing.assert_array_equal(np.delete(A2, [5, 6], 0), np.delete(A, [5, 6], 0))
    assert np.isnan(A[6, 0, 0])  # the inputs are left alone


class SpringMassQ(SpringMass):
    state_is_qpos_qvel = True  # its x is MuJoCo's (qpos, qvel)


def test_regain_keeps_a_gait_and_remakes_the_gains_it_was_planned_with():
    task = SpringMassQ(SmallConfig(T=40))
    plant = ilqr.Plant(task, task.train_conditions[0], ilqr.Config(threads=1))
    gait = ilqr.mpc(plant, steps=40, horizon=15, commit=5, iterations=2)
    whole = ilqr.tracking_gains(plant, gait, 0.1, 5.0)
    cfg = ilqr.GaitConfig(horizon=15, commit=5, iters=2, tail=10, track_state=0.1, track_action=5.0)
    K = ilqr.regain(plant, gait.X[:30], gait.U[:30], cfg)
    # linear dynamics and a quadratic cost: the gains depend on the cost at each step alone, so the
    # first 30 steps' are the whole gait's when the tail is planned at its own steps (the final weight at 39)
    assert K.shape == (30, 1, 2)
    np.testing.assert_allclose(K, whole[:30], rtol=1e-8, atol=1e-10)
    np.testing.assert_array_equal(ilqr.states_of(plant, gait.X)[:, 1:3], gait.states[:, 1:3])
    # mpc from a state at an episode's step: the cost acts by that step (here the final weight at 39)
    late = ilqr.mpc(plant, steps=10, horizon=10, commit=10, iterations=5, first_iterations=5,
                    start=gait.states[30], t0=30)
    direct = ilqr.optimize(plant, np.zeros((10, 1)), 5, start=gait.states[30], t0=30)
    np.testing.assert_array_equal(late.U, direct.traj.U)
    early = ilqr.optimize(plant, np.zeros((10, 1)), 5, start=gait.states[30], t0=0)
    assert np.abs(early.traj.U - direct.traj.U).max() > 1e-3  # t0 matters on this cost
    U = gait.U[:30].copy()
    U[12] += 0.1
    with pytest.raises(ValueError, match=r"do not replay the gait's states \(step 12 to 13\)"):
        ilqr.regain(plant, gait.X[:30], U, cfg)
    plain = ilqr.Plant(SpringMass(), SpringMass().train_conditions[0], ilqr.Config(threads=1))
    with pytest.raises(ValueError, match="is not MuJoCo's"):
        ilqr.states_of(plain, gait.X)
