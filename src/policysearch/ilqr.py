"""iLQR/iLQG with the known model on MuJoCo's own derivatives (Li & Todorov 2004; Tassa,
Erez & Todorov 2012): the planner of paper 2's trajectory optimization, the reference line
of Levine & Abbeel 2014 (sec. 5.1), and the walker demonstration's receding-horizon gait.
docs/maths.md sec. 5.2.

It plans in MuJoCo's own state s = (qpos in the tangent space, qvel, act), of dimension
nS = 2 nv + na, whose derivatives MuJoCo gives by finite differences (`mjd_transitionFD`,
forward or centred); one control step is the task's frame_skip physics steps, chained:

    A = A_n ... A_1,   B = sum_j A_n ... A_{j+1} B_j   (the control held over the n steps).

The task's cost is a function of its state x = g(s) (`task.state`) and u; its expansion
(`costs.expand`) is carried to s with the Jacobian G = dg/ds (central differences),
Gauss-Newton style: l_s = G^T l_x, l_ss = G^T l_xx G, l_us = l_ux G.

Control limits (`limits="squash"`): the planner's variable is v and the motor gets
u = mid + half tanh(v) inside the actuators' ctrlrange, so every plan and every line-search
rollout respects the limits without clipping; B and the cost's u-derivatives are chained
through du/dv (Gauss-Newton again: l_vv = J l_uu J, the tanh's curvature times l_u is left
out, which keeps l_vv positive semi-definite); `squash_penalty` w adds w |v|^2 per step to the
cost, so that a plan does not drift deep into saturation, where du/dv vanishes. Without
limits v = u.

Backward pass: `lqr.backward` on the deviations (ds, dv) with Levenberg-Marquardt
regularization of the control Hessian, Q~_uu = Q_uu + mu I, giving dv = k + K ds
(`regularize="control"`); or Tassa et al.'s state regularization, mu I on V_ss with V updated
from the unregularized Q (`regularize="state"`, their eq. 10-11). The
predicted change of a step alpha is alpha dV_1 + alpha^2 dV_2, the unregularized quadratic
model's change under the gains themselves (`_predicted_change`: exact at every alpha, whatever
mu made the gains; docs/maths.md sec. 5.2). A forward pass v = v_hat + alpha k + K (s - s_hat)
over alpha = 1, 1/2, ... accepts the first rollout whose cost falls by more than 0 and by at
least `min_ratio` times the prediction. mu's schedule is Tassa et al.'s: after a success
delta = min(1/f, delta/f), mu = mu delta (0 below mu_min); after a failure (Q~_uu not
positive definite, or no step accepted) delta = max(f, delta f), mu = max(mu_min, mu delta).
The planner stops when the predicted fall is below tol |cost| both at the current mu and
at mu = 0 (mu_min where Q_uu is singular without regularization) ("converged"), or when mu
passes mu_max ("no_descent": no step decreases the cost even at the largest regularization),
keeping the best plan it found.

Everything here runs on NumPy with MuJoCo; shapes: T steps, dU actions, nS MuJoCo tangent
states, dX task states.
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from policysearch import costs, lqr
from policysearch.config import GAIT_PLANNER, GaitConfig
from policysearch.config import ILQRConfig as Config
from policysearch.dynamics import LinearDynamics
from policysearch.tasks.base import Physics

SPEC = mujoco.mjtState.mjSTATE_INTEGRATION  # everything mj_step reads

__all__ = ["Config", "Plant", "Trajectory", "Gains", "Schedule", "Result", "backward", "iterate", "optimize",
           "feedback", "controller_gains", "known_dynamics", "mpc", "squash", "GaitConfig", "GAIT_PLANNER",
           "plan_gait", "tracking_gains", "derivative_outliers", "states_of", "regain"]


class Trajectory(NamedTuple):
    """A deterministic rollout of the model."""

    X: np.ndarray  # [T, dX] task states
    U: np.ndarray  # [T, dU] actions the motors got
    V: np.ndarray  # [T, dU] the planner's variable (= U without limits)
    states: np.ndarray  # [T, nstate] MuJoCo states (SPEC) at each step
    cost: np.ndarray  # [T] per-step costs
    diverged: bool


class Gains(NamedTuple):
    """A backward pass's result: dv = k + K ds around the trajectory it was computed on."""

    k: np.ndarray  # [T, dU] open-loop steps
    K: np.ndarray  # [T, dU, nS] feedback on s - s_hat
    dV: np.ndarray  # [2]: the predicted cost change is alpha dV[0] + alpha^2 dV[1]
    ok: bool  # every regularized Q_uu was positive definite


class Schedule(NamedTuple):
    """The regularization schedule."""

    mu: float
    delta: float = 1.0


class Result(NamedTuple):
    """What `optimize` returns."""

    traj: Trajectory  # the best plan found
    gains: Gains | None  # the last accepted step's gains (None if no step was accepted)
    G: np.ndarray | None  # [T, dX, nS] dx/ds along the plan the gains were computed on
    costs: list[float]  # total cost after each iteration (the first entry: the initial plan)
    schedule: Schedule
    reason: str  # "converged", "no_descent", "iterations" or "diverged" (the initial plan)
    iterations: int
    model_steps: int  # control steps simulated


def squash(v: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """u = mid + half tanh(v) and du/dv (elementwise), for limits lo < hi [dU]."""
    mid, half = 0.5 * (hi + lo), 0.5 * (hi - lo)
    th = np.tanh(v)
    return mid + half * th, half * (1.0 - th**2)


def unsquash(u: np.ndarray, lo: np.ndarray, hi: np.ndarray, margin: float = 1e-3) -> np.ndarray:
    """v with squash(v) = u, u clipped to [lo, hi] shrunk by margin x the range."""
    mid, half = 0.5 * (hi + lo), 0.5 * (hi - lo)
    return np.arctanh(np.clip((u - mid) / half, -1 + margin, 1 - margin))


class Plant:
    """One condition's MuJoCo model as the planner's known dynamics, stepped and linearized at
    control-step resolution."""

    def __init__(self, task, condition, config: Config = Config()):
        self.task, self.condition, self.config = task, condition, config
        self.model = task.model(condition)
        self.data = mujoco.MjData(self.model)
        task.reset(self.model, self.data, condition)
        self.start = self.get()
        goal = task.condition_goal(condition)
        self.goal = jnp.asarray(goal) if goal.size else None
        m = self.model
        self.nS = 2 * m.nv + m.na
        self.squashed = config.limits == "squash"
        if self.squashed:
            limited = m.actuator_ctrllimited.astype(bool)
            if not limited.all():
                names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_ACTUATOR, i) or str(i)
                         for i in np.flatnonzero(~limited)]
                raise ValueError(f"limits='squash' needs ctrlrange on every actuator; without: {', '.join(names)}")
            self.lo, self.hi = m.actuator_ctrlrange[:, 0].copy(), m.actuator_ctrlrange[:, 1].copy()
        threads = config.threads or os.cpu_count() or 1
        self.threads = max(1, threads)
        self._datas = [mujoco.MjData(m) for _ in range(self.threads)]
        self._pool = ThreadPoolExecutor(self.threads) if self.threads > 1 else None

    # ----- states

    def get(self, data: mujoco.MjData | None = None) -> np.ndarray:
        s = np.empty(mujoco.mj_stateSize(self.model, SPEC))
        mujoco.mj_getState(self.model, self.data if data is None else data, s, SPEC)
        return s

    def set(self, s: np.ndarray, data: mujoco.MjData | None = None) -> mujoco.MjData:
        d = self.data if data is None else data
        mujoco.mj_setState(self.model, d, s, SPEC)
        mujoco.mj_forward(self.model, d)
        return d

    def x(self, data: mujoco.MjData | None = None) -> np.ndarray:
        """The task's state x [dX] of the data."""
        return self.task.state(Physics.of([self.data if data is None else data]), self.condition)[0]

    def diff(self, s: np.ndarray, s_hat: np.ndarray) -> np.ndarray:
        """s - s_hat in the tangent space [nS] (qpos by mj_differentiatePos)."""
        m = self.model
        qpos = slice(1, 1 + m.nq)  # SPEC starts with time
        qvel = slice(1 + m.nq, 1 + m.nq + m.nv)
        act = slice(1 + m.nq + m.nv, 1 + m.nq + m.nv + m.na)
        dq = np.zeros(m.nv)
        mujoco.mj_differentiatePos(m, dq, 1.0, s_hat[qpos], s[qpos])
        return np.concatenate([dq, s[qvel] - s_hat[qvel], s[act] - s_hat[act]])

    def actions(self, V: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The motors' u and du/dv for the planner's variable V [..., dU]."""
        if self.squashed:
            return squash(V, self.lo, self.hi)
        return V, np.ones_like(V)

    def variable(self, U: np.ndarray) -> np.ndarray:
        """The planner's variable for actions U (inside the limits when squashed)."""
        return unsquash(U, self.lo, self.hi) if self.squashed else np.asarray(U, float)

    # ----- rollouts

    def step_costs(self, X: np.ndarray, V: np.ndarray, t0: int = 0) -> np.ndarray:
        """The planner's per-step cost [T] of states X [T, dX] and variable V [T, dU]: the
        task's cost of (x, u(v)), plus the squash penalty."""
        U = self.actions(V)[0]
        c = np.asarray(costs.evaluate(self.task.cost, jnp.asarray(X[None]), jnp.asarray(U[None]), self.goal, t0))[0]
        if self.squashed and self.config.squash_penalty:
            c = c + self.config.squash_penalty * np.sum(V**2, axis=1)
        return c

    def rollout(self, V: np.ndarray, ref: Trajectory | None = None, gains: Gains | None = None,
                alpha: float = 1.0, policy=None, start: np.ndarray | None = None, t0: int = 0) -> Trajectory:
        """A rollout from `start` (default: the condition's initial state) of the planner's
        variable V [T, dU]; or, with a reference and gains, v = V_ref + alpha k + K (s - s_ref);
        or of policy(t, x) -> u (actions, not v). t0: the time index of the first step (for
        the cost). A state that is not finite or beyond the task's max_abs_state marks the
        rollout diverged (infinite cost)."""
        task, m, d = self.task, self.model, self.data
        T = V.shape[0]
        self.set(self.start if start is None else start)
        X, Vs, states = np.zeros((T, task.dX)), np.zeros_like(V, dtype=float), np.zeros((T, self.start.size))
        diverged = False
        for t in range(T):
            states[t] = self.get()
            x = self.x()
            if not np.all(np.isfinite(x)) or np.any(np.abs(x) > task.max_abs_state):
                # the rest repeats the last state within bounds, so that a restart from them goes on from
                # a state, never from zeros (at t = 0 there is none: the start itself, X left at zeros)
                diverged = True
                X[t:], Vs[t:], states[t:] = X[max(t - 1, 0)], 0.0, states[max(t - 1, 0)]
                break
            X[t] = x
            if policy is not None:
                u = np.asarray(policy(t, x), float)
                Vs[t] = self.variable(u)
            elif gains is not None:
                Vs[t] = ref.V[t] + alpha * gains.k[t] + gains.K[t] @ self.diff(states[t], ref.states[t])
            else:
                Vs[t] = V[t]
            task.apply_push(m, d, self.condition, t0 + t)
            d.ctrl[:] = self.actions(Vs[t])[0]
            mujoco.mj_step(m, d, nstep=task.frame_skip)
            mujoco.mj_forward(m, d)
        c = self.step_costs(X, Vs, t0) if not diverged else np.full(T, np.inf)
        return Trajectory(X, self.actions(Vs)[0], Vs, states, c, diverged)

    # ----- derivatives

    def linearize(self, traj: Trajectory, t0: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """A [T, nS, nS], B [T, nS, dU] of one control step in (s, u) and G [T, dX, nS] = dx/ds,
        at every step of the trajectory (whose first step is the episode's step t0: a push
        acts by time); the time steps are split over the plant's threads."""
        T = traj.U.shape[0]
        nS, dU, dX = self.nS, traj.U.shape[1], self.task.dX
        A, B, G = np.zeros((T, nS, nS)), np.zeros((T, nS, dU)), np.zeros((T, dX, nS))
        chunks = [c for c in np.array_split(np.arange(T), self.threads) if c.size]
        work = partial(self._linearize_steps, traj, t0, A, B, G)
        if self._pool is None or len(chunks) == 1:
            for i, c in enumerate(chunks):
                work(self._datas[i], c)
        else:
            list(self._pool.map(work, self._datas[: len(chunks)], chunks))
        return A, B, G

    def _linearize_steps(self, traj, t0, A, B, G, d: mujoco.MjData, steps: np.ndarray) -> None:
        m, cfg = self.model, self.config
        nS, dU = self.nS, traj.U.shape[1]
        Aj, Bj = np.zeros((nS, nS)), np.zeros((nS, dU))
        for t in steps:
            G[t] = self._state_jacobian(d, traj.states[t])
            self.set(traj.states[t], d)
            self.task.apply_push(m, d, self.condition, t0 + t)
            At, Bt = np.eye(nS), np.zeros((nS, dU))
            d.ctrl[:] = traj.U[t]
            for _ in range(self.task.frame_skip):
                mujoco.mjd_transitionFD(m, d, cfg.fd_eps, cfg.centred, Aj, Bj, None, None)
                At, Bt = Aj @ At, Aj @ Bt + Bj
                mujoco.mj_step(m, d)
            A[t], B[t] = At, Bt

    def _state_jacobian(self, d: mujoco.MjData, s: np.ndarray) -> np.ndarray:
        """dx/ds [dX, nS] at MuJoCo state s by central differences in the tangent space (of
        `task.state`; for a task whose state is MuJoCo's [qpos; qvel], of mj_integratePos alone)."""
        m, eps = self.model, self.config.fd_eps
        qpos = slice(1, 1 + m.nq)
        if getattr(self.task, "state_is_qpos_qvel", False):
            J = np.zeros((m.nq + m.nv, self.nS))
            q0 = s[qpos]
            for i in range(m.nv):
                cols = []
                for sign in (1.0, -1.0):
                    dq = np.zeros(m.nv)
                    dq[i] = sign * eps
                    q = q0.copy()
                    mujoco.mj_integratePos(m, q, dq, 1.0)
                    cols.append(q)
                J[:m.nq, i] = (cols[0] - cols[1]) / (2 * eps)
            J[m.nq:, m.nv:2 * m.nv] = np.eye(m.nv)
            return J
        J = np.zeros((self.task.dX, self.nS))
        for i in range(self.nS):
            xs = []
            for sign in (1.0, -1.0):
                p = s.copy()
                if i < m.nv:
                    dq = np.zeros(m.nv)
                    dq[i] = sign * eps
                    q = p[qpos].copy()
                    mujoco.mj_integratePos(m, q, dq, 1.0)
                    p[qpos] = q
                else:
                    p[1 + m.nq + (i - m.nv)] += sign * eps  # qvel, then act
                self.set(p, d)
                xs.append(self.x(d))
            J[:, i] = (xs[0] - xs[1]) / (2 * eps)
        return J


def cost_expansion(plant: Plant, traj: Trajectory, G: np.ndarray, t0: int = 0):
    """The cost's gradient and Hessian in (s, v) at every step: l_s [T, nS], l_v [T, dU],
    l_ss [T, nS, nS], l_vs [T, dU, nS], l_vv [T, dU, dU] (chained through u(v) when squashed)."""
    dX = traj.X.shape[1]
    q = costs.expand(plant.task.cost, jnp.asarray(traj.X[None]), jnp.asarray(traj.U[None]), plant.goal, t0)
    C, c = np.asarray(q.C), np.asarray(q.c)  # [T, ...] absolute coordinates: grad = C z + c
    z = np.concatenate([traj.X, traj.U], axis=1)
    grad = np.einsum("tij,tj->ti", C, z) + c
    lx, lu = grad[:, :dX], grad[:, dX:]
    lxx, lux, luu = C[:, :dX, :dX], C[:, dX:, :dX], C[:, dX:, dX:]
    Gt = np.swapaxes(G, 1, 2)
    J = plant.actions(traj.V)[1]  # [T, dU] du/dv
    lv, lvv = J * lu, J[:, :, None] * luu * J[:, None, :]
    w = plant.config.squash_penalty if plant.squashed else 0.0
    if w:
        lv, lvv = lv + 2 * w * traj.V, lvv + 2 * w * np.eye(J.shape[1])
    return np.einsum("tsx,tx->ts", Gt, lx), lv, Gt @ lxx @ G, J[:, :, None] * (lux @ G), lvv


@jax.jit
def _lm_backward(A, B, ls, lu, lss, lus, luu, mu):
    T, nS, dU = B.shape
    C = jnp.concatenate([jnp.concatenate([lss, jnp.swapaxes(lus, 1, 2)], 2),
                         jnp.concatenate([lus, luu + mu * jnp.eye(dU)], 2)], 1)
    c = jnp.concatenate([ls, lu], 1)
    F = jnp.concatenate([A, B], 2)
    dyn = LinearDynamics(F, jnp.zeros((T, nS)), jnp.zeros((T, nS, nS)), jnp.zeros(nS), jnp.eye(nS))
    bw = lqr.backward(C, c, dyn)
    return bw.K, bw.k, _predicted_change(A, B, ls, lu, lss, lus, luu, bw.K, bw.k), bw.fail_t


@jax.jit
def _predicted_change(A, B, ls, lu, lss, lus, luu, K, k):
    """dV [2] such that the gains (K, k) change the unregularized quadratic model by exactly
    alpha dV[0] + alpha^2 dV[1] under du = alpha k + K ds, whatever regularization made them.

    The value of those gains is propagated, not the optimum's (Tassa et al. 2012, eq. 11, whose
    sum_t alpha k^T Q_u + alpha^2/2 k^T Q_uu k is exact at alpha = 1 only: its Q_u holds the
    alpha = 1 value). Its gradient is affine in alpha, V_s = V_s^0 + alpha V_s^1 with
    V_s^0 = Q_s^0 + K^T Q_u^0 and V_s^1 = (A + B K)^T V_s^1' + (K^T Q_uu + Q_us^T) k, so that
    dV[0] = sum k^T Q_u^0 and dV[1] = sum k^T B^T V_s^1' + 1/2 k^T Q_uu k; V_ss does not depend
    on alpha. (`lqr.backward`'s own value function is the regularized problem's, whose Q_u and
    Q_uu would mispredict the change once mu > 0.)"""
    nS = A.shape[1]

    def step(carry, inp):
        V0, V1, Vss = carry
        A_t, B_t, ls_t, lu_t, lss_t, lus_t, luu_t, K_t, k_t = inp
        Qs, Qu = ls_t + A_t.T @ V0, lu_t + B_t.T @ V0
        Qss, Qus, Quu = lss_t + A_t.T @ Vss @ A_t, lus_t + B_t.T @ Vss @ A_t, luu_t + B_t.T @ Vss @ B_t
        d = jnp.stack([k_t @ Qu, k_t @ B_t.T @ V1 + 0.5 * k_t @ Quu @ k_t])
        V1 = (A_t + B_t @ K_t).T @ V1 + (K_t.T @ Quu + Qus.T) @ k_t
        V0 = Qs + K_t.T @ Qu
        Vss = Qss + K_t.T @ Quu @ K_t + K_t.T @ Qus + Qus.T @ K_t
        return (V0, V1, 0.5 * (Vss + Vss.T)), d

    zero = jnp.zeros(nS)
    _, dV = jax.lax.scan(step, (zero, zero, jnp.zeros((nS, nS))), (A, B, ls, lu, lss, lus, luu, K, k), reverse=True)
    return jnp.sum(dV, axis=0)


def backward(A, B, ls, lu, lss, lus, luu, mu: float, regularize: str = "control") -> Gains:
    """The regularized backward pass (module docstring) over T steps; the last step has no
    successor. Shapes as in `cost_expansion`, A [T, nS, nS], B [T, nS, dU] (in v).
    regularize="control": Levenberg-Marquardt on Q_uu, by `lqr.backward` on the deviations;
    "state": mu on V_ss (`_state_backward`). ok=False when a regularized Q_uu is not positive
    definite."""
    if regularize == "state":
        return _state_backward(A, B, ls, lu, lss, lus, luu, mu)
    K, k, dV, fail_t = _lm_backward(*(jnp.asarray(a) for a in (A, B, ls, lu, lss, lus, luu)), mu)
    K, k, dV = np.asarray(K), np.asarray(k), np.asarray(dV)
    ok = int(fail_t) < 0 and bool(np.all(np.isfinite(K)) and np.all(np.isfinite(k)))
    return Gains(k, K, dV, ok)


def _state_backward(A, B, ls, lu, lss, lus, luu, mu: float) -> Gains:
    """Tassa et al. 2012's state regularization (their eq. 10-11): mu I added to V_ss in the
    gains, Q~_uu = l_uu + B^T (V_ss + mu I) B, Q~_us = l_us + B^T (V_ss + mu I) A, and the
    value function updated from the unregularized Q. The penalty acts through B, so it is
    strongest where the controls move the state most (and where finite differences across a
    constraint's activation give spuriously large derivatives)."""
    T, nS, dU = B.shape
    k, K = np.zeros((T, dU)), np.zeros((T, dU, nS))
    Vs, Vss = np.zeros(nS), np.zeros((nS, nS))
    dV = np.zeros(2)
    for t in range(T - 1, -1, -1):  # the last step's successor has no cost (V = 0), but mu acts there too
        Qs = ls[t] + A[t].T @ Vs
        Qu = lu[t] + B[t].T @ Vs
        Qss = lss[t] + A[t].T @ Vss @ A[t]
        Qus = lus[t] + B[t].T @ Vss @ A[t]
        Quu = luu[t] + B[t].T @ Vss @ B[t]
        Qus_reg = Qus + mu * B[t].T @ A[t]
        Quu_reg = Quu + mu * B[t].T @ B[t]
        try:
            L = np.linalg.cholesky(0.5 * (Quu_reg + Quu_reg.T))
        except np.linalg.LinAlgError:
            return Gains(k, K, dV, False)
        k[t] = -np.linalg.solve(L.T, np.linalg.solve(L, Qu))
        K[t] = -np.linalg.solve(L.T, np.linalg.solve(L, Qus_reg))
        Vs = Qs + K[t].T @ Quu @ k[t] + K[t].T @ Qu + Qus.T @ k[t]
        Vss = Qss + K[t].T @ Quu @ K[t] + K[t].T @ Qus + Qus.T @ K[t]
        Vss = 0.5 * (Vss + Vss.T)
    ok = bool(np.all(np.isfinite(k)) and np.all(np.isfinite(K)))
    dV = np.asarray(_predicted_change(*(jnp.asarray(a) for a in (A, B, ls, lu, lss, lus, luu, K, k)))) if ok else dV
    return Gains(k, K, dV, ok)


def _grow(config: Config, s: Schedule) -> Schedule:
    delta = max(config.mu_factor, s.delta * config.mu_factor)
    return Schedule(max(config.mu_min, s.mu * delta), delta)


def _shrink(config: Config, s: Schedule) -> Schedule:
    delta = min(1.0 / config.mu_factor, s.delta / config.mu_factor)
    mu = s.mu * delta
    return Schedule(0.0 if mu < config.mu_min else mu, delta)


class Step(NamedTuple):
    """One iteration's outcome."""

    traj: Trajectory  # the new plan (the old one when no step was accepted)
    gains: Gains | None  # the accepted step's gains (around the old plan)
    G: np.ndarray | None  # [T, dX, nS] dx/ds along the old plan
    schedule: Schedule
    alpha: float  # the accepted step size (nan if none)
    event: str  # "", "converged", "no_descent" or "diverged"
    model_steps: int  # control steps simulated


def iterate(plant: Plant, traj: Trajectory, schedule: Schedule, start: np.ndarray | None = None,
            t0: int = 0) -> Step:
    """One iLQR iteration from the plan `traj` (a rollout of `plant`): linearize, the
    regularized backward pass, the line search; mu grows until a step is accepted, the
    predicted fall is below tol |cost| (converged) or mu passes mu_max (no_descent)."""
    config = plant.config
    T = traj.U.shape[0]
    if traj.diverged:
        return Step(traj, None, None, schedule, np.nan, "diverged", 0)
    A, B_u, G = plant.linearize(traj, t0)
    B = B_u * plant.actions(traj.V)[1][:, None, :]  # in v
    ls, lv, lss, lvs, lvv = cost_expansion(plant, traj, G, t0)
    J = float(np.sum(traj.cost))
    steps = 0
    plain = None  # the step at mu = 0 (or mu_min), made once when first needed
    while True:
        gains = backward(A, B, ls, lv, lss, lvs, lvv, schedule.mu, config.regularize)
        if gains.ok and -(gains.dV[0] + gains.dV[1]) < config.tol * abs(J):
            # A large mu shrinks any step (and its predicted fall, as |Q_u|^2 / mu): converged only
            # when the unregularized step predicts no fall either (Tassa et al. ask mu near 0); where
            # Q_uu is singular without regularization (no action cost), the least regularized one
            if plain is None:
                plain = gains if schedule.mu == 0 else backward(A, B, ls, lv, lss, lvs, lvv, 0.0, config.regularize)
                if not plain.ok:
                    plain = backward(A, B, ls, lv, lss, lvs, lvv, config.mu_min, config.regularize)
            if plain.ok and -(plain.dV[0] + plain.dV[1]) < config.tol * abs(J):
                return Step(traj, None, G, schedule, np.nan, "converged", steps)
        if gains.ok:
            for j in range(config.backtracks):
                alpha = 0.5**j
                new = plant.rollout(traj.V, ref=traj, gains=gains, alpha=alpha, start=start, t0=t0)
                steps += T
                expected = -(alpha * gains.dV[0] + alpha**2 * gains.dV[1])
                fall = J - float(np.sum(new.cost))
                if not new.diverged and fall > 0 and fall >= config.min_ratio * expected:
                    return Step(new, gains, G, _shrink(config, schedule), alpha, "", steps)
        schedule = _grow(config, schedule)
        if schedule.mu > config.mu_max:
            return Step(traj, None, G, schedule, np.nan, "no_descent", steps)


def optimize(plant: Plant, V: np.ndarray, iterations: int, schedule: Schedule | None = None,
             start: np.ndarray | None = None, t0: int = 0) -> Result:
    """iLQR from the planner's variable V [T, dU] (actions without limits; see
    `Plant.variable`) for at most `iterations` iterations, from `start` (default: the
    condition's initial state). Returns the best plan and why it stopped."""
    schedule = schedule or Schedule(plant.config.mu_init)
    traj = plant.rollout(V, start=start, t0=t0)
    history, steps = [float(np.sum(traj.cost))], V.shape[0]
    if traj.diverged:
        return Result(traj, None, None, history, schedule, "diverged", 0, steps)
    gains = G = None
    reason, done = "iterations", 0
    for done in range(1, iterations + 1):
        out = iterate(plant, traj, schedule, start, t0)
        steps += out.model_steps
        schedule = out.schedule
        if out.gains is not None:
            traj, gains, G = out.traj, out.gains, out.G
        history.append(float(np.sum(traj.cost)))
        if out.event:
            reason = out.event
            break
    return Result(traj, gains, G, history, schedule, reason, done, steps)


def feedback(plant: Plant, traj: Trajectory, schedule: Schedule | None = None, t0: int = 0) -> tuple[Gains, np.ndarray]:
    """The backward pass's gains around the plan `traj` itself (not around the plan before
    it, as an accepted step's are), with mu grown until every Q~_uu is positive definite.
    Returns (gains, G [T, dX, nS])."""
    config = plant.config
    schedule = schedule or Schedule(plant.config.mu_init)
    A, B_u, G = plant.linearize(traj, t0)
    B = B_u * plant.actions(traj.V)[1][:, None, :]
    terms = cost_expansion(plant, traj, G, t0)
    while True:
        gains = backward(A, B, *terms, schedule.mu, config.regularize)
        if gains.ok or schedule.mu > config.mu_max:
            return gains, G
        schedule = _grow(config, schedule)


def controller_gains(plant: Plant, traj: Trajectory, K_s: np.ndarray, G: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The plan and its feedback K_s [T, dU, nS] (on v and the tangent state) as a linear
    controller on the task's state, u = U + J K_s G^+ (x - X) = K x + k, with J = du/dv (1
    without limits) and G [T, dX, nS] = dx/ds. Returns K [T, dU, dX], k [T, dU]."""
    K = np.einsum("tus,tsx->tux", plant.actions(traj.V)[1][:, :, None] * K_s, np.linalg.pinv(G))
    return K, traj.U - np.einsum("tux,tx->tu", K, traj.X)


def known_dynamics(plant: Plant, traj: Trajectory | list[Trajectory], noise: float = 1e-6,
                   t0: int = 0) -> LinearDynamics:
    """The model's linearization along `traj` in the task's state x, as the LQR family's
    dynamics: x_{t+1} = F_t [x_t; u_t] + f_t with F_t = [G_{t+1} A_t G_t^+, G_{t+1} B_t] (G = dx/ds;
    the identity for tasks whose state is MuJoCo's), f_t through the plan's own next state,
    and a small isotropic noise D_t = noise I (the model is deterministic; the LQR's Gaussian
    marginals need a positive covariance). NumPy arrays: F [T, dX, dX+dU], f [T, dX],
    D [T, dX, dX], x0 [dX], x0_sigma [dX, dX]; step T-1 has no successor (zeros).

    Given several trajectories (e.g. the samples of a controller, with their MuJoCo states),
    F_t is the mean of their linearizations, f_t the mean of their residuals
    x_{t+1} - F_t z_t, and D_t the residuals' covariance plus noise I: the linear model of
    the states actually visited, which averages the two sides of a contact in proportion to
    how often each is visited, as a fit to the samples does (docs/maths.md sec. 3.6). With one
    trajectory it is the linearization above."""
    trajs = [traj] if isinstance(traj, Trajectory) else list(traj)
    if not trajs:
        raise ValueError("known_dynamics needs at least one trajectory")
    T, dX = trajs[0].X.shape
    dU = trajs[0].U.shape[1]
    F = np.zeros((T, dX, dX + dU))
    for tr in trajs:
        A, B, G = plant.linearize(tr, t0)
        Gp = np.linalg.pinv(G)  # [T, nS, dX]
        F[:-1, :, :dX] += G[1:] @ A[:-1] @ Gp[:-1]
        F[:-1, :, dX:] += G[1:] @ B[:-1]
    F /= len(trajs)
    X = np.stack([tr.X for tr in trajs])  # [N, T, dX]
    Z = np.concatenate([X, np.stack([tr.U for tr in trajs])], axis=2)  # [N, T, dX+dU]
    resid = X[:, 1:] - np.einsum("txz,ntz->ntx", F[:-1], Z[:, :-1])  # [N, T-1, dX]
    f = np.zeros((T, dX))
    f[:-1] = resid.mean(0)
    dev = resid - f[None, :-1]
    D = np.zeros((T, dX, dX))
    D[:-1] = np.einsum("nti,ntj->tij", dev, dev) / len(trajs) + noise * np.eye(dX)
    x0 = X[:, 0].mean(0)
    d0 = X[:, 0] - x0
    return LinearDynamics(F, f, D, x0, d0.T @ d0 / len(trajs) + noise * np.eye(dX))


class MPCResult(NamedTuple):
    """What `mpc` returns: the executed closed loop, an exact open-loop replay from the start."""

    X: np.ndarray  # [steps, dX] executed states
    U: np.ndarray  # [steps, dU] executed actions
    states: np.ndarray  # [steps, nstate] MuJoCo states
    window_costs: np.ndarray  # [windows] the planned window's cost at each replanning
    reasons: list[str]  # why each window's optimization stopped
    backtracks: tuple[tuple[int, int], ...] = ()  # (step the guard flagged, step replanned from), in order


def mpc(plant: Plant, steps: int, horizon: int, commit: int, iterations: int, first_iterations: int | None = None,
        V: np.ndarray | None = None, log=None, guard=None, backtrack: int = 0, retries: int = 0,
        start: np.ndarray | None = None, t0: int = 0) -> MPCResult:
    """Receding-horizon iLQR (model-predictive control) on one continuing simulation (the
    "world") from the condition's initial state (or the MuJoCo state `start`, at the
    episode's step `t0`: the cost and a push act by the episode's step): a window of `horizon` control steps is
    optimized from the world's state (warm-started from the last plan, shifted), its first
    `commit` actions are executed, and so on until `steps` are executed. The cost's time
    index is the world's step. The regularization carries from window to window (reset to
    mu_init after a window that ended without descent). first_iterations: the first
    window's iterations (default 3x). log(w, result) is called after each window.

    guard(X [n, dX]) -> [n] bool flags executed states that must not happen (e.g. a fall,
    `task.unhealthy`). With retries > 0, a window whose executed steps the guard flags is
    undone: the world returns to its state `backtrack` steps earlier (at a window's start) and
    the windows from there are replanned with one more iteration each per retry, until the
    flagged step is passed; at most `retries` times per restart point, after which the
    flagged window is kept. The world stays one continuing simulation (an exact replay)."""
    if not (1 <= commit <= horizon):
        raise ValueError(f"mpc: commit={commit} must be in [1, horizon={horizon}]")
    dU = plant.model.nu
    V = np.zeros((horizon, dU)) if V is None else np.asarray(V, float)
    world = (plant.start if start is None else np.asarray(start, float)).copy()
    X, U, S = np.zeros((steps, plant.task.dX)), np.zeros((steps, dU)), np.zeros((steps, plant.start.size))
    schedule = Schedule(plant.config.mu_init)
    window_costs, reasons = {}, {}
    saved, tries, backtracks = {}, {}, []
    boost, boost_until = 0, -1  # extra iterations per window while replanning after a backtrack
    w = 0
    while w < steps:
        saved[w] = (world.copy(), V.copy(), schedule)
        its = (first_iterations or 3 * iterations) if w == 0 else iterations
        its += boost if w <= boost_until else 0
        res = optimize(plant, V, its, schedule, start=world, t0=t0 + w)
        if res.reason == "diverged":  # the warm start blew up: start the window from rest
            res = optimize(plant, np.zeros_like(V), its, schedule, start=world, t0=t0 + w)
        n = min(commit, steps - w)
        if guard is not None and retries > 0 and np.any(guard(res.traj.X[:n])):
            back = max(0, (w - backtrack) // commit * commit)
            if tries.get(back, 0) < retries:
                tries[back] = tries.get(back, 0) + 1
                backtracks.append((w, back))
                boost, boost_until = tries[back], w
                world, V, schedule = saved[back]
                w = back
                continue
        # the regularization carries over, unless this window ended beyond mu_max
        schedule = res.schedule if res.reason not in ("no_descent", "diverged") else Schedule(plant.config.mu_init)
        X[w:w + n], U[w:w + n], S[w:w + n] = res.traj.X[:n], res.traj.U[:n], res.traj.states[:n]
        world = _advance(plant, res.traj.states[n - 1], res.traj.U[n - 1], t0 + w + n - 1)
        window_costs[w], reasons[w] = float(np.sum(res.traj.cost)), res.reason
        V = np.concatenate([res.traj.V[n:], np.repeat(res.traj.V[-1:], n, axis=0)])
        if log is not None:
            log(w, res)
        w += n
    order = sorted(window_costs)
    return MPCResult(X, U, S, np.asarray([window_costs[k] for k in order]), [reasons[k] for k in order],
                     tuple(backtracks))


def _advance(plant: Plant, s: np.ndarray, u: np.ndarray, t: int) -> np.ndarray:
    """The MuJoCo state one control step after state s (at step t) under action u."""
    d = plant.set(s)
    plant.task.apply_push(plant.model, d, plant.condition, t)
    d.ctrl[:] = u
    mujoco.mj_step(plant.model, d, nstep=plant.task.frame_skip)
    mujoco.mj_forward(plant.model, d)
    return plant.get()


def derivative_outliers(A: np.ndarray, factor: float) -> np.ndarray:
    """[T] bool: the steps whose one-step Jacobian A [T, n, n] has a Frobenius norm above
    `factor` times the median over the steps (0: none). Finite differences across a contact's
    or a joint limit's activation give such steps (norms of 1e5 where the others' are 1e2)."""
    norms = np.linalg.norm(A.reshape(len(A), -1), axis=1)
    if factor <= 0:
        return np.zeros(len(A), bool)
    return ~(norms <= factor * np.nanmedian(norms))  # a non-finite norm is an outlier too


def _replace_outliers(A: np.ndarray, B: np.ndarray, bad: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A, B with every `bad` step's pair taken from the nearest good step (the earlier on a tie)."""
    good = np.flatnonzero(~bad)
    if not bad.any() or not good.size:
        return A, B
    A, B = A.copy(), B.copy()
    for t in np.flatnonzero(bad):
        j = good[np.argmin(np.abs(good - t) * 2 + (good > t))]
        A[t], B[t] = A[j], B[j]
    return A, B


def tracking_gains(plant: Plant, gait: MPCResult, track_state: float, track_action: float,
                   untracked: tuple[int, ...] = (), outlier_factor: float = 0.0) -> np.ndarray:
    """Time-varying LQR gains K [H, dU, dX] around an executed gait X [H, dX], U [H, dU] (its
    MuJoCo states saved), for the task's cost plus tracking penalties
    track_state |x - X_t|^2 (but the `untracked` coordinates of x) + track_action |u - U_t|^2:
    u_t = U_t + K_t (x_t - X_t). One backward pass on MuJoCo's linearization along the gait, in
    the motors' commands (not the squashed variable). The linearization is MuJoCo's in its
    tangent space, mapped to the task's state x by G = dx/ds (`known_dynamics`; the identity
    where x is MuJoCo's (qpos, qvel) without a free joint). outlier_factor > 0: a step whose A
    is a `derivative_outliers` step gets the nearest other step's (A, B); without that, one
    such step on a pushed walker's gait gave a gain of 2e4 where the others' are below 50.

    Raises:
      RuntimeError: the backward pass met a control Hessian that is not positive definite.
    """
    task = plant.task
    X, U = gait.X, gait.U
    nominal = Trajectory(X, U, U, gait.states, np.zeros(len(U)), False)
    A, B, G = plant.linearize(nominal)  # B in u: the gains act on the motors' commands
    A, B = _replace_outliers(A, B, derivative_outliers(A, outlier_factor))
    if G.shape[1] != G.shape[2] or not np.allclose(G, np.eye(task.dX)):  # e.g. a free joint's quaternion
        Gp = np.linalg.pinv(G)
        A = np.einsum("txs,tsr,try->txy", G[1:], A[:-1], Gp[:-1])  # in x: G_{t+1} A_t G_t^+
        B = np.einsum("txs,tsu->txu", G[1:], B[:-1])
        A, B = np.concatenate([A, np.zeros_like(A[:1])]), np.concatenate([B, np.zeros_like(B[:1])])
    F = np.concatenate([A, B], axis=2)
    F[-1] = 0.0  # the last step has no successor
    Z = np.concatenate([X, U], axis=1)
    f = np.zeros_like(X)
    f[:-1] = X[1:] - np.einsum("txz,tz->tx", F[:-1], Z[:-1])
    dX, dU = task.dX, U.shape[1]
    dyn = LinearDynamics(jnp.asarray(F), jnp.asarray(f), jnp.zeros((len(U), dX, dX)), jnp.zeros(dX), jnp.eye(dX))
    Q = costs.expand(task.cost, jnp.asarray(X[None]), jnp.asarray(U[None]), plant.goal)
    W = np.full(dX, 2.0 * track_state)  # Hessians of the tracking terms, in absolute coordinates
    W[list(untracked)] = 0.0
    R = 2.0 * track_action
    C = Q.C.at[:, :dX, :dX].add(jnp.diag(W)).at[:, dX:, dX:].add(R * jnp.eye(dU))
    c = Q.c.at[:, :dX].add(-W * X).at[:, dX:].add(-R * U)
    bw = lqr.backward(C, c, dyn)
    if int(bw.fail_t) >= 0:
        raise RuntimeError(f"tracking_gains: the LQR backward pass failed at step {int(bw.fail_t)}")
    return np.asarray(bw.K)


def states_of(plant: Plant, X: np.ndarray) -> np.ndarray:
    """MuJoCo states [T, nstate] of a task's states X [T, dX] at steps 0..T-1, for a task whose
    x is MuJoCo's (qpos, qvel) (`state_is_qpos_qvel`; time from the step, no actuator state).

    Raises:
      ValueError: the task's x is not (qpos, qvel), or X has another width.
    """
    m, task = plant.model, plant.task
    if not getattr(task, "state_is_qpos_qvel", False) or m.na:
        raise ValueError(f"{task.id}: its state x is not MuJoCo's (qpos, qvel); a gait's MuJoCo states cannot be "
                         "rebuilt from it")
    if X.ndim != 2 or X.shape[1] != m.nq + m.nv:
        raise ValueError(f"{task.id}: states X of shape {X.shape}, expected [T, {m.nq + m.nv}] (qpos, qvel)")
    d = mujoco.MjData(m)
    out = np.zeros((len(X), mujoco.mj_stateSize(m, SPEC)))
    for t, x in enumerate(X):
        d.qpos[:], d.qvel[:], d.time = x[:m.nq], x[m.nq:], t * task.dt
        out[t] = plant.get(d)
    return out


def regain(plant: Plant, X: np.ndarray, U: np.ndarray, config: GaitConfig = GaitConfig(),
           untracked: tuple[int, ...] = (), log=None) -> np.ndarray:
    """The tracking gains K [T, dU, dX] of a given gait X [T, dX], U [T, dU] (an open-loop
    rollout from the plant's condition; the task's x is MuJoCo's (qpos, qvel)) with other
    gain settings, the gait itself unchanged: its MuJoCo states rebuilt from X (`states_of`),
    `config.tail` more steps planned by receding-horizon iLQR from where it ends (from step T
    on, so that the cost and a push act at their own steps), and `tracking_gains` over all
    T + tail steps (config's track_state, track_action, outlier_factor); K_t for t < T.
    For a demonstration whose gains are to be re-made (scripts/make_demo.py --nominal).

    Raises:
      ValueError: the states are not rebuilt from X, or U does not replay X (it is not an
        open-loop rollout of this task from its first state).
    """
    states = states_of(plant, X)
    T = len(U)
    if X.shape[0] != T:
        raise ValueError(f"a gait of {X.shape[0]} states and {T} actions; expected as many of each")
    m = plant.model
    qq = slice(1, 1 + m.nq + m.nv)  # SPEC: time, qpos, qvel, ...
    for t in range(T - 1):  # step by step: the gait must be the plant's own, or its gains are another system's
        if not np.allclose(_advance(plant, states[t], U[t], t)[qq], states[t + 1][qq], atol=1e-6):
            raise ValueError(f"{plant.task.id}: the actions do not replay the gait's states (step {t} to {t + 1})")
    end = _advance(plant, states[-1], U[-1], T - 1)
    if config.tail:
        tail = mpc(plant, config.tail, config.horizon, config.commit, config.iters, log=log, start=end, t0=T)
        X, U, states = (np.concatenate([a, b]) for a, b in ((X, tail.X), (U, tail.U), (states, tail.states)))
    gait = MPCResult(X, U, states, np.zeros(0), [])
    return tracking_gains(plant, gait, config.track_state, config.track_action, untracked, config.outlier_factor)[:T]


def plan_gait(task, condition, steps: int, config: GaitConfig = GaitConfig(), untracked: tuple[int, ...] = (),
              log=None) -> tuple[MPCResult, np.ndarray]:
    """Receding-horizon iLQR (`mpc`) of `steps` control steps from the condition's initial
    state (a push of the condition included; a task's `unhealthy` steps, a fall, as the
    guard of config.retries backtracks), and the tracking gains K [steps, dU, dX] around
    the executed closed loop (`tracking_gains`). log(w, result) as in `mpc`."""
    plant = Plant(task, condition, config.planner)
    guard = getattr(task, "unhealthy", None)
    gait = mpc(plant, steps, config.horizon, config.commit, config.iters, 3 * config.iters, log=log,
               guard=None if guard is None else (lambda X: guard(X[None])[0]), backtrack=config.backtrack,
               retries=config.retries)
    return gait, tracking_gains(plant, gait, config.track_state, config.track_action, untracked, config.outlier_factor)
