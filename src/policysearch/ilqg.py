"""iLQG with the known model (Li & Todorov 2004; Tassa, Erez & Todorov 2012): the planner
that Levine & Abbeel 2014 (sec. 5.1) show as a reference line. docs/maths.md sec. 5.

It plans in MuJoCo's own state s = (qpos in the tangent space, qvel, act), of dimension
nS = 2 nv + na, whose derivatives MuJoCo gives by finite differences (`mjd_transitionFD`);
one control step is the task's frame_skip physics steps, chained:

    A = A_n ... A_1,   B = sum_j A_n ... A_{j+1} B_j   (the control held over the n steps).

The task's cost is a function of its state x = g(s) (`task.state`) and u; its expansion is
carried to s with the Jacobian G = dg/ds (central differences), Gauss-Newton style:
l_s = G^T l_x, l_ss = G^T l_xx G, l_us = l_ux G.

Backward pass with Tassa et al.'s regularization of the value function's curvature,

    Q~_uu = l_uu + B^T (V_ss + mu I) B,   Q~_us = l_us + B^T (V_ss + mu I) A,
    k = -Q~_uu^-1 Q_u,   K = -Q~_uu^-1 Q~_us,

and the value function updated from the unregularized Q (their eq. 11),

restarted with a larger mu when a Q_uu is not positive definite; then a backtracking line
search u = u_hat + alpha k + K (s - s_hat) over alpha = 1, 1/2, ..., accepting the first
rollout whose cost falls by at least `min_ratio` times the predicted reduction. mu falls after
an accepted step and grows after a failed one (the Levenberg-Marquardt schedule).

Everything here runs on NumPy with MuJoCo; shapes: T steps, dU actions, nS MuJoCo tangent
states, dX task states.
"""

from __future__ import annotations

from typing import NamedTuple

import jax.numpy as jnp
import mujoco
import numpy as np

from policysearch import costs
from policysearch.tasks.base import Physics

SPEC = mujoco.mjtState.mjSTATE_INTEGRATION  # everything mj_step reads


class Trajectory(NamedTuple):
    """A deterministic rollout of the model."""

    X: np.ndarray  # [T, dX] task states
    U: np.ndarray  # [T, dU] actions
    states: np.ndarray  # [T, nstate] MuJoCo states (SPEC) at each step
    cost: np.ndarray  # [T] per-step costs
    diverged: bool


class Gains(NamedTuple):
    """A backward pass's result."""

    k: np.ndarray  # [T, dU] open-loop steps
    K: np.ndarray  # [T, dU, nS] feedback on s - s_hat
    dV: np.ndarray  # [2]: the predicted cost change is alpha dV[0] + alpha^2 dV[1]
    ok: bool  # every Q_uu was positive definite


class Model:
    """One condition's MuJoCo model as the planner's known dynamics."""

    def __init__(self, task, condition):
        self.task, self.condition = task, condition
        self.model = task.model(condition)
        self.data = mujoco.MjData(self.model)
        task.reset(self.model, self.data, condition)
        self.start = self._get()
        goal = task.condition_goal(condition)
        self.goal = jnp.asarray(goal) if goal.size else None
        m = self.model
        self.nS = 2 * m.nv + m.na

    def _get(self) -> np.ndarray:
        s = np.empty(mujoco.mj_stateSize(self.model, SPEC))
        mujoco.mj_getState(self.model, self.data, s, SPEC)
        return s

    def _set(self, s: np.ndarray) -> None:
        mujoco.mj_setState(self.model, self.data, s, SPEC)
        mujoco.mj_forward(self.model, self.data)

    def _x(self) -> np.ndarray:
        return self.task.state(Physics.of([self.data]), self.condition)[0]

    def step_costs(self, X: np.ndarray, U: np.ndarray) -> np.ndarray:
        return np.asarray(costs.evaluate(self.task.cost, jnp.asarray(X[None]), jnp.asarray(U[None]), self.goal))[0]

    def diff(self, s: np.ndarray, s_hat: np.ndarray) -> np.ndarray:
        """s - s_hat in the tangent space [nS] (qpos by mj_differentiatePos)."""
        m = self.model
        qpos = slice(1, 1 + m.nq)  # SPEC starts with time
        qvel = slice(1 + m.nq, 1 + m.nq + m.nv)
        act = slice(1 + m.nq + m.nv, 1 + m.nq + m.nv + m.na)
        dq = np.zeros(m.nv)
        mujoco.mj_differentiatePos(m, dq, 1.0, s_hat[qpos], s[qpos])
        return np.concatenate([dq, s[qvel] - s_hat[qvel], s[act] - s_hat[act]])

    def rollout(self, U: np.ndarray, ref: Trajectory | None = None, gains: Gains | None = None,
                alpha: float = 1.0, policy=None) -> Trajectory:
        """A rollout from the condition's initial state: the actions U [T, dU], or with a
        reference and gains u = U_ref + alpha k + K (s - s_ref), or policy(t, x) -> u."""
        task, m, d = self.task, self.model, self.data
        T = U.shape[0]
        self._set(self.start)
        X, Us, states = np.zeros((T, task.dX)), np.zeros_like(U), np.zeros((T, self.start.size))
        diverged = False
        for t in range(T):
            states[t] = self._get()
            x = self._x()
            if not np.all(np.isfinite(x)) or np.any(np.abs(x) > task.max_abs_state):
                diverged = True
                X[t:], Us[t:] = X[max(t - 1, 0)], 0.0
                break
            X[t] = x
            if policy is not None:
                u = policy(t, x)
            elif gains is not None:
                u = ref.U[t] + alpha * gains.k[t] + gains.K[t] @ self.diff(states[t], ref.states[t])
            else:
                u = U[t]
            Us[t] = u
            d.ctrl[:] = u
            mujoco.mj_step(m, d, nstep=task.frame_skip)
            mujoco.mj_forward(m, d)
        c = self.step_costs(X, Us) if not diverged else np.full(T, np.inf)
        return Trajectory(X, Us, states, c, diverged)

    def linearize(self, traj: Trajectory, eps: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """A [T, nS, nS], B [T, nS, dU] of one control step and G [T, dX, nS] = dx/ds, at
        every step of the trajectory."""
        m, d, task = self.model, self.data, self.task
        T, nS, dU = traj.U.shape[0], self.nS, traj.U.shape[1]
        A, B, G = np.zeros((T, nS, nS)), np.zeros((T, nS, dU)), np.zeros((T, task.dX, nS))
        Aj, Bj = np.zeros((nS, nS)), np.zeros((nS, dU))
        for t in range(T):
            self._set(traj.states[t])
            G[t] = self._state_jacobian(traj.states[t], eps)
            self._set(traj.states[t])
            At, Bt = np.eye(nS), np.zeros((nS, dU))
            d.ctrl[:] = traj.U[t]
            for _ in range(task.frame_skip):
                mujoco.mjd_transitionFD(m, d, eps, True, Aj, Bj, None, None)
                At, Bt = Aj @ At, Aj @ Bt + Bj
                mujoco.mj_step(m, d)
            A[t], B[t] = At, Bt
        return A, B, G

    def _state_jacobian(self, s: np.ndarray, eps: float) -> np.ndarray:
        """dx/ds [dX, nS] at MuJoCo state s by central differences in the tangent space."""
        m, d = self.model, self.data
        qpos = slice(1, 1 + m.nq)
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
                self._set(p)
                xs.append(self._x())
            J[:, i] = (xs[0] - xs[1]) / (2 * eps)
        return J


def cost_expansion(model: Model, traj: Trajectory, G: np.ndarray):
    """The cost's gradient and Hessian in (s, u) at every step: l_s [T, nS], l_u [T, dU],
    l_ss [T, nS, nS], l_us [T, dU, nS], l_uu [T, dU, dU]."""
    dX = traj.X.shape[1]
    q = costs.expand(model.task.cost, jnp.asarray(traj.X[None]), jnp.asarray(traj.U[None]), model.goal)
    C, c = np.asarray(q.C), np.asarray(q.c)  # [T, ...] absolute coordinates: grad = C z + c
    z = np.concatenate([traj.X, traj.U], axis=1)
    grad = np.einsum("tij,tj->ti", C, z) + c
    lx, lu = grad[:, :dX], grad[:, dX:]
    lxx, lux, luu = C[:, :dX, :dX], C[:, dX:, :dX], C[:, dX:, dX:]
    Gt = np.swapaxes(G, 1, 2)
    return (np.einsum("tsx,tx->ts", Gt, lx), lu, Gt @ lxx @ G, lux @ G, luu)


def backward(A, B, ls, lu, lss, lus, luu, mu: float) -> Gains:
    """The regularized backward pass (module docstring) over T steps; the last step has no
    successor. Returns Gains with ok=False at the first Q_uu that is not positive definite."""
    T, nS, dU = B.shape
    k, K = np.zeros((T, dU)), np.zeros((T, dU, nS))
    Vs, Vss = np.zeros(nS), np.zeros((nS, nS))
    dV = np.zeros(2)
    for t in range(T - 1, -1, -1):
        if t == T - 1:
            Qs, Qu, Qss, Qus, Quu = ls[t], lu[t], lss[t], lus[t], luu[t]
            Qus_reg, Quu_reg = Qus, Quu
        else:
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
        solve = lambda R: np.linalg.solve(L.T, np.linalg.solve(L, R))  # noqa: E731
        k[t], K[t] = -solve(Qu), -solve(Qus_reg)
        dV += np.array([k[t] @ Qu, 0.5 * k[t] @ Quu @ k[t]])
        # the value function from the unregularized Q (Tassa et al. 2012, eq. 11)
        Vs = Qs + K[t].T @ Quu @ k[t] + K[t].T @ Qu + Qus.T @ k[t]
        Vss = Qss + K[t].T @ Quu @ K[t] + K[t].T @ Qus + Qus.T @ K[t]
        Vss = 0.5 * (Vss + Vss.T)
    return Gains(k, K, dV, bool(np.all(np.isfinite(k)) and np.all(np.isfinite(K))))
