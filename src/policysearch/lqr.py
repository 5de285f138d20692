"""KL-constrained LQR on fitted time-varying linear-Gaussian dynamics.

Problem (Levine & Abbeel 2014, sec. 3.1; docs/maths.md sec. 2):

    min_p  E_p[sum_t l(x_t, u_t)]   s.t.  D_KL(p(tau) || p_old(tau)) <= epsilon,

over linear-Gaussian controllers p(u_t|x_t) = N(K_t x_t + k_t, S_t), with the
dynamics p(x_{t+1}|x_t,u_t) = N(F_t z_t + f_t, D_t), z_t = [x_t; u_t], and a
quadratic cost 1/2 z^T C_t z + c_t^T z + cc_t. The Lagrangian with dual eta is
minimized by the max-entropy LQR solution for the augmented cost

    l~(x, u) = l(x, u) / eta - log p_old(u | x),

whose quadratic terms are C/eta + [[K^T P K, -K^T P], [-P K, P]] and
c/eta + [K^T P k; -P k] with K, k, P = S^-1 the old controller's.

Backward pass (paper eq. 1), from V_T = 0, v_T = 0:
    Q_t = C~_t + F_t^T V_{t+1} F_t,   q_t = c~_t + F_t^T (v_{t+1} + V_{t+1} f_t)
    K_t = -Quu^-1 Qux,  k_t = -Quu^-1 qu,  S_t = Quu^-1
    V_t = Qxx + Qxu K_t,  v_t = qx + Qxu k_t.

The dual eta is found in log space so that the KL lands within 10% of epsilon;
a Q_uu that is not positive definite is repaired by raising eta.

Shapes: T steps, dX state, dU action, dZ = dX + dU. The dynamics' last step
(T-1) is all zeros: it has no successor.
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax import lax

from policysearch.costs import QuadraticCost
from policysearch.dynamics import LinearDynamics
from policysearch.lingauss import LinearGaussian, from_precision


def _sym(A):
    return 0.5 * (A + jnp.swapaxes(A, -1, -2))


class Backward(NamedTuple):
    """Result of one backward pass."""

    K: jax.Array  # [T, dU, dX]
    k: jax.Array  # [T, dU]
    Quu: jax.Array  # [T, dU, dU] (the new controller's precision)
    V: jax.Array  # [T, dX, dX] value Hessian V_t
    v: jax.Array  # [T, dX] value gradient v_t
    fail_t: jax.Array  # [] largest t whose Quu is not PD, -1 if none


class Agreement(NamedTuple):
    """Constrained GPS's policy-agreement term (Levine & Abbeel 2014, sec. 4; docs/maths.md
    sec. 4): weight_t * KL(p(u|x) || policy(u|x)) added to the trajectory objective, with the
    policy linearized as a linear-Gaussian controller."""

    policy: LinearGaussian  # [T, ...] the policy's linearization at the samples
    weight: jax.Array  # [T] the multipliers lambda_t >= 0


def _neg_log_quadratic(ctrl: LinearGaussian):
    """Quadratic and linear terms of -log ctrl(u|x) in z = [x; u] (constants dropped):
    [[K^T P K, -K^T P], [-P K, P]] and [K^T P k; -P k]. Returns [T,dZ,dZ], [T,dZ]."""
    K, k, P = ctrl.K, ctrl.k, ctrl.P
    KtP = jnp.swapaxes(K, -1, -2) @ P  # [T, dX, dU]
    top = jnp.concatenate([KtP @ K, -KtP], axis=-1)
    bottom = jnp.concatenate([-P @ K, P], axis=-1)
    C = jnp.concatenate([top, bottom], axis=-2)
    c = jnp.concatenate([(KtP @ k[..., None])[..., 0], -(P @ k[..., None])[..., 0]], axis=-1)
    return C, c


def augmented_cost(cost: QuadraticCost, prev: LinearGaussian, eta: jax.Array, agreement: Agreement | None = None):
    """Quadratic terms of l/eta - log p_old(u|x). Returns C~ [T,dZ,dZ], c~ [T,dZ].

    With a policy-agreement term (weights lambda_t, linearized policy pi), the Lagrangian
    E_p[l] + lambda_t KL(p || pi) + eta (KL(p || p_old) - eps) has the max-entropy solution
    of (l - lambda_t log pi - eta log p_old) / (eta + lambda_t), which is this with
    lambda_t = 0.
    """
    C_kl, c_kl = _neg_log_quadratic(prev)
    if agreement is None:
        return cost.C / eta + C_kl, cost.c / eta + c_kl
    C_pi, c_pi = _neg_log_quadratic(agreement.policy)
    lam = agreement.weight
    scale = 1.0 / (eta + lam)  # [T]
    C = (cost.C + lam[:, None, None] * C_pi + eta * C_kl) * scale[:, None, None]
    c = (cost.c + lam[:, None] * c_pi + eta * c_kl) * scale[:, None]
    return C, c


def backward(C: jax.Array, c: jax.Array, dyn: LinearDynamics) -> Backward:
    """LQR backward pass. C: [T, dZ, dZ], c: [T, dZ], dyn with F [T, dX, dZ]."""
    dX = dyn.F.shape[1]

    def step(carry, inp):
        V, v = carry
        C_t, c_t, F_t, f_t = inp
        Q = _sym(C_t + F_t.T @ V @ F_t)
        q = c_t + F_t.T @ (v + V @ f_t)
        Quu, Qux, qu = Q[dX:, dX:], Q[dX:, :dX], q[dX:]
        L = jnp.linalg.cholesky(Quu)
        bad = ~jnp.all(jnp.isfinite(L))
        K_t = -jax.scipy.linalg.cho_solve((L, True), Qux)
        k_t = -jax.scipy.linalg.cho_solve((L, True), qu)
        V_new = _sym(Q[:dX, :dX] + Q[:dX, dX:] @ K_t)
        v_new = q[:dX] + Q[:dX, dX:] @ k_t
        return (V_new, v_new), (K_t, k_t, Quu, V_new, v_new, bad)

    init = (jnp.zeros((dX, dX), C.dtype), jnp.zeros((dX,), C.dtype))
    _, (K, k, Quu, V, v, bad) = lax.scan(step, init, (C, c, dyn.F, dyn.f), reverse=True)
    T = C.shape[0]
    fail_t = jnp.max(jnp.where(bad, jnp.arange(T), -1))
    return Backward(K, k, Quu, V, v, fail_t)


def forward(ctrl: LinearGaussian, dyn: LinearDynamics):
    """Gaussian state-action marginals under ctrl and linear dynamics.

    Returns mu: [T, dZ] and sigma: [T, dZ, dZ] of z_t = [x_t; u_t].
    """

    def step(carry, inp):
        mu_x, sig_x = carry
        K, k, S, F, f, D = inp
        mu_u = K @ mu_x + k
        sig_xu = sig_x @ K.T
        sig = jnp.block([[sig_x, sig_xu], [sig_xu.T, _sym(K @ sig_xu + S)]])
        mu = jnp.concatenate([mu_x, mu_u])
        nxt = (F @ mu + f, _sym(F @ sig @ F.T + D))
        return nxt, (mu, sig)

    init = (dyn.x0_mu, dyn.x0_sigma)
    _, (mu, sig) = lax.scan(step, init, (ctrl.K, ctrl.k, ctrl.S, dyn.F, dyn.f, dyn.D))
    return mu, sig


def _logdet_chol(L):
    return 2.0 * jnp.sum(jnp.log(jnp.diagonal(L, axis1=-2, axis2=-1)), axis=-1)


def kl_per_step(new: LinearGaussian, old: LinearGaussian, mu_x: jax.Array, sig_x: jax.Array):
    """E_{x_t ~ N(mu_x, sig_x)} KL(new(u|x_t) || old(u|x_t)) for each t.

    mu_x: [T, dX], sig_x: [T, dX, dX] (the new controller's state marginals).
    Summed over t this is the KL between the two trajectory distributions,
    since they share the dynamics. Returns [T], each >= 0.
    """
    dU = new.K.shape[-2]
    dK = new.K - old.K
    m = (dK @ mu_x[..., None])[..., 0] + new.k - old.k
    Pold = old.P
    tr_S = jnp.einsum("tij,tji->t", Pold, new.S)
    quad = jnp.einsum("ti,tij,tj->t", m, Pold, m)
    tr_K = jnp.einsum("tji,tjk,tkl,tli->t", dK, Pold, dK, sig_x)
    logdet = _logdet_chol(old.chol_S) - _logdet_chol(new.chol_S)
    return jnp.maximum(0.5 * (tr_S + quad + tr_K - dU + logdet), 0.0)


def trajectory_kl(new: LinearGaussian, old: LinearGaussian, dyn: LinearDynamics) -> jax.Array:
    """D_KL(p_new(tau) || p_old(tau)) under shared dynamics (a scalar)."""
    mu, sig = forward(new, dyn)
    dX = dyn.F.shape[1]
    return jnp.sum(kl_per_step(new, old, mu[:, :dX], sig[:, :dX, :dX]))


def expected_cost(cost: QuadraticCost, mu: jax.Array, sig: jax.Array) -> jax.Array:
    """Laplace estimate E[l(z_t)] for z_t ~ N(mu [T,dZ], sig [T,dZ,dZ]). Returns [T]."""
    return (
        0.5 * jnp.einsum("ti,tij,tj->t", mu, cost.C, mu)
        + jnp.einsum("ti,ti->t", cost.c, mu)
        + cost.cc
        + 0.5 * jnp.einsum("tij,tji->t", cost.C, sig)
    )


@jax.jit
def estimate_cost(ctrl: LinearGaussian, dyn: LinearDynamics, cost: QuadraticCost) -> jax.Array:
    """Expected total cost of ctrl under linear dynamics and quadratic cost (scalar)."""
    mu, sig = forward(ctrl, dyn)
    return jnp.sum(expected_cost(cost, mu, sig))


class DualConfig(NamedTuple):
    """Settings of the dual search on eta (docs/maths.md sec. 2; reference code defaults)."""

    min_eta: float = 1e-8
    max_eta: float = 1e16
    tol: float = 0.1  # stop when |KL - epsilon| < tol * epsilon
    max_iters: int = 50
    del0: float = 1e-4  # first raise of eta when Q_uu is not PD; doubles each failure


class Update(NamedTuple):
    """Result of the KL-constrained update of one condition."""

    ctrl: LinearGaussian
    eta: jax.Array  # [] final dual variable
    kl: jax.Array  # [] KL of the new controller to the old one
    iterations: jax.Array  # [] dual-search iterations used
    converged: jax.Array  # [] bool: KL <= (1 + tol) epsilon and every Q_uu PD
    pd_failed: jax.Array  # [] bool: no PD solution even at max_eta
    fail_t: jax.Array  # [] time step of the PD failure (-1 if none)
    expected_cost: jax.Array  # [] Laplace estimate of the new controller's cost under dyn and cost


def _zeros(tree):
    """Zeros with the shapes and dtypes of tree's leaves (a while loop's first carry)."""
    return jax.tree.map(jnp.zeros_like, tree)


def no_update(prev: LinearGaussian) -> Update:
    """A placeholder Update shaped like one for controllers shaped like prev (all zeros)."""
    z = jnp.zeros((), prev.K.dtype)
    return Update(_zeros(prev), z, z, jnp.asarray(0), jnp.asarray(False), jnp.asarray(False), jnp.asarray(0), z)


def _solve_pd(cost, dyn, prev, eta, cfg: DualConfig, agreement: Agreement | None = None):
    """Backward pass at eta, raising eta (eta += del, del *= 2) until every Q_uu is PD.

    The first pass at eta itself is the loop's first iteration, so the backward pass is
    traced (and compiled) once.
    """

    def attempt(eta):
        C, c = augmented_cost(cost, prev, eta, agreement)
        return backward(C, c, dyn)

    def cond(s):
        n, eta, _, bw = s
        return (n == 0) | ((bw.fail_t >= 0) & (eta < cfg.max_eta))

    def body(s):
        n, eta, dl, _ = s
        first = n == 0
        eta = jnp.where(first, eta, jnp.minimum(eta + dl, cfg.max_eta))
        return n + 1, eta, jnp.where(first, dl, 2.0 * dl), attempt(eta)

    T, dU, dX = prev.K.shape
    zero_bw = Backward(_zeros(prev.K), _zeros(prev.k), _zeros(prev.P), jnp.zeros((T, dX, dX), eta.dtype),
                       jnp.zeros((T, dX), eta.dtype), jnp.asarray(0))
    start = (jnp.asarray(0), eta, jnp.asarray(cfg.del0, eta.dtype), zero_bw)
    _, eta, _, bw = lax.while_loop(cond, body, start)
    return eta, bw


@partial(jax.jit, static_argnames=("cfg",))
def kl_constrained_update(
    cost: QuadraticCost,
    dyn: LinearDynamics,
    prev: LinearGaussian,
    eta0: jax.Array,
    epsilon: jax.Array,
    cfg: DualConfig = DualConfig(),
    agreement: Agreement | None = None,
) -> Update:
    """New controller minimizing the expected cost with D_KL(p || prev) ~= epsilon.

    cost: quadratic cost expansion [T, ...]; dyn: fitted dynamics; prev: the
    controller the samples came from; eta0: [] starting dual (last iteration's);
    epsilon: [] KL bound (kl_step * step_mult * T); agreement: constrained GPS's
    policy-agreement term (None: none), which enters the objective but not the KL
    bound (see `augmented_cost`).

    The search runs in log eta. Until the root is bracketed it moves by factors of
    10 (as the reference code's geometric bisection does at its ends); once a KL
    above and below epsilon are known it takes false-position steps on
    log KL(log eta) (Illinois variant), which converges in a few passes because
    log KL is smooth and decreasing in log eta.
    """
    dX = dyn.F.shape[1]
    lo_b, hi_b = jnp.log(cfg.min_eta), jnp.log(cfg.max_eta)

    def evaluate(eta):
        eta, bw = _solve_pd(cost, dyn, prev, eta, cfg, agreement)
        ctrl = from_precision(bw.K, bw.k, jnp.where(bw.fail_t >= 0, prev.P, bw.Quu))
        mu, sig = forward(ctrl, dyn)
        kl = jnp.sum(kl_per_step(ctrl, prev, mu[:, :dX], sig[:, :dX, :dX]))
        return eta, ctrl, kl, bw.fail_t, jnp.sum(expected_cost(cost, mu, sig))

    class S(NamedTuple):
        it: jax.Array
        eta: jax.Array
        ctrl: LinearGaussian
        kl: jax.Array
        fail_t: jax.Array
        J: jax.Array  # expected cost of ctrl (the step adaptation's next prediction)
        lo: jax.Array  # log eta known to give KL > eps (or the lower bound)
        f_lo: jax.Array  # log(KL/eps) there (nan if unknown)
        hi: jax.Array  # log eta known to give KL < eps (or the upper bound)
        f_hi: jax.Array
        side: jax.Array  # which end moved last: +1 lo, -1 hi, 0 none (Illinois)
        done: jax.Array

    def is_done(eta, kl, fail_t):
        hit = jnp.abs(kl - epsilon) < cfg.tol * epsilon
        inactive = (kl < epsilon) & (jnp.log(eta) <= lo_b + 1e-9)  # unconstrained optimum is inside the ball
        return hit | inactive | (fail_t >= 0) | ~jnp.isfinite(kl)

    def body(s: S) -> S:
        bracketed = jnp.isfinite(s.f_lo) & jnp.isfinite(s.f_hi)
        width = s.hi - s.lo
        regula = s.lo + width * s.f_lo / (s.f_lo - s.f_hi)  # f_lo > 0 > f_hi
        regula = jnp.clip(regula, s.lo + 0.02 * width, s.hi - 0.02 * width)
        log_eta = jnp.log(s.eta)
        step = jnp.where(
            s.kl > epsilon,  # KL too big: raise eta
            jnp.minimum(log_eta + jnp.log(10.0), 0.5 * (log_eta + s.hi)),
            jnp.maximum(log_eta - jnp.log(10.0), 0.5 * (log_eta + s.lo)),
        )
        # The first iteration evaluates eta0 itself (one traced evaluation serves every pass).
        log_next = jnp.where(s.it == 0, jnp.log(s.eta), jnp.where(bracketed, regula, step))
        eta, ctrl, kl, fail_t, J = evaluate(jnp.exp(log_next))
        f = jnp.log(kl / epsilon)
        big = kl > epsilon
        lo, f_lo = jnp.where(big, jnp.log(eta), s.lo), jnp.where(big, f, s.f_lo)
        hi, f_hi = jnp.where(big, s.hi, jnp.log(eta)), jnp.where(big, s.f_hi, f)
        side = jnp.where(big, 1, -1)
        # Illinois: when the same end moves twice in a row, halve the other end's value.
        f_hi = jnp.where(big & (s.side == 1), 0.5 * f_hi, f_hi)
        f_lo = jnp.where(~big & (s.side == -1), 0.5 * f_lo, f_lo)
        return S(s.it + 1, eta, ctrl, kl, fail_t, J, lo, f_lo, hi, f_hi, side, is_done(eta, kl, fail_t))

    eta0 = jnp.clip(eta0, cfg.min_eta, cfg.max_eta)
    ctrl0, zero = _zeros(prev), jnp.zeros((), eta0.dtype)
    kl0, fail0, J0 = zero, jnp.asarray(0), zero
    nan = jnp.asarray(jnp.nan, eta0.dtype)
    # Before the first evaluation nothing is bracketed; the first pass (it == 0) evaluates eta0
    # and sets one end of the bracket, exactly as the general update does.
    s0 = S(jnp.asarray(0), eta0, ctrl0, kl0, fail0, J0, lo_b, nan, hi_b, nan, jnp.asarray(0), jnp.asarray(False))
    s = lax.while_loop(lambda s: (s.it == 0) | ((~s.done) & (s.it < cfg.max_iters)), body, s0)
    converged = (s.kl < (1.0 + cfg.tol) * epsilon) & (s.fail_t < 0)
    return Update(s.ctrl, s.eta, s.kl, s.it, converged, s.fail_t >= 0, s.fail_t, s.J)


def step_multiplier(
    step_mult: jax.Array,
    previous: jax.Array,
    predicted: jax.Array,
    actual: jax.Array,
    min_mult: float = 0.01,
    max_mult: float = 10.0,
) -> jax.Array:
    """Step-size adaptation from predicted versus actual improvement.

    previous = J(old ctrl, old dyn), predicted = J(new ctrl, old dyn),
    actual = J(new ctrl, new dyn), all Laplace estimates (docs/maths.md sec. 2):
    mult = pred_impr / (2 max(1e-4, pred_impr - actual_impr)) in [0.1, 5].
    """
    pred_impr = previous - predicted
    actual_impr = previous - actual
    mult = pred_impr / (2.0 * jnp.maximum(1e-4, pred_impr - actual_impr))
    mult = jnp.clip(jnp.nan_to_num(mult, nan=0.1), 0.1, 5.0)
    return jnp.clip(step_mult * mult, min_mult, max_mult)
