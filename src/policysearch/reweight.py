"""Sample-reweighting policy search on time-varying linear-Gaussian controllers: the numerics
of the baselines `cem`, `rwr`, `reps` and `reps-pseudo` (Levine & Abbeel 2014, sec. 5.1;
docs/maths.md sec. 5).

Each of them draws N rollouts from the controller p(u_t | x_t) = N(K_t x_t + k_t, S_t),
gives sample i a weight w_{t,i} at every step t (the weights of a step sum to 1), and refits
the controller to the weighted samples. "With Gaussian trajectories, CEM and RWR only differ
in the weights" (sec. 5.1), and so does REPS; they share `weighted_fit`:

- CEM: w = 1/n_elite on the n_elite = ceil(elite_frac N) cheapest samples, 0 elsewhere;
- RWR: w proportional to exp(-beta (c - c_min) / (c_max - c_min));
- REPS: w proportional to exp(-c / eta), with eta minimizing the dual
  g(eta) = eta epsilon + eta log (1/N) sum_i exp(-c_i / eta), so that KL(w || 1/N) = epsilon
  (when epsilon < log N; beyond it the bound cannot bind and eta goes to its lower bound).

The cost c of sample i at step t is its whole cost or its cost from t on (`cost_terms`).
Samples whose `valid` flag is False (diverged rollouts) get weight 0.

Shapes: N samples, T steps, dX states, dU actions. Weights W: [N, T]. The weight functions
run on NumPy (the REPS dual uses SciPy's L-BFGS-B); the fit and the pseudo-rollouts are JAX.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
import scipy.optimize

from policysearch import lingauss
from policysearch.dynamics import LinearDynamics
from policysearch.lingauss import LinearGaussian

Array = jax.Array


def cost_terms(C: np.ndarray, weighting: str) -> np.ndarray:
    """What each sample is weighted by at each step. C: [N, T] per-step costs -> [N, T]:
    the total cost at every t ("episode") or the cost from t to the end ("cost_to_go")."""
    C = np.asarray(C, dtype=np.float64)
    if weighting == "episode":
        return np.broadcast_to(C.sum(axis=1, keepdims=True), C.shape).copy()
    if weighting == "cost_to_go":
        return np.flip(np.cumsum(np.flip(C, axis=1), axis=1), axis=1)
    raise ValueError(f"weighting={weighting!r} is not valid; allowed: episode, cost_to_go")


def _masked(S: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """S [N, T] with invalid samples (valid [N] False) or non-finite costs set to +inf."""
    S = np.where(np.asarray(valid, bool)[:, None], np.asarray(S, dtype=np.float64), np.inf)
    return np.where(np.isfinite(S), S, np.inf)


def _normalize(W: np.ndarray) -> np.ndarray:
    total = W.sum(axis=0, keepdims=True)
    return np.where(total > 0, W / np.where(total > 0, total, 1.0), 0.0)


def cem_weights(S: np.ndarray, valid: np.ndarray, elite_frac: float) -> np.ndarray:
    """Equal weights on the ceil(elite_frac n) cheapest of the n valid samples of each step
    (at least 2 when n >= 2, so that a covariance can be fitted). S: [N, T] -> W [N, T]."""
    S = _masked(S, valid)
    n = int(np.sum(np.isfinite(S[:, 0]))) if S.size else 0
    if n == 0:
        return np.zeros_like(S)
    n_elite = min(n, max(int(np.ceil(elite_frac * n)), min(2, n)))
    rank = np.argsort(np.argsort(S, axis=0, kind="stable"), axis=0, kind="stable")
    return _normalize(((rank < n_elite) & np.isfinite(S)).astype(np.float64))


def rwr_weights(S: np.ndarray, valid: np.ndarray, beta: float) -> np.ndarray:
    """w proportional to exp(-beta (c - c_min) / (c_max - c_min)) over the valid samples of
    each step (equal weights where all costs are equal). S: [N, T] -> W [N, T]."""
    S = _masked(S, valid)
    finite = np.isfinite(S)
    lo = np.min(np.where(finite, S, np.inf), axis=0, keepdims=True)
    hi = np.max(np.where(finite, S, -np.inf), axis=0, keepdims=True)
    span = np.where(hi > lo, hi - lo, 1.0)
    z = np.where(finite, (S - np.where(np.isfinite(lo), lo, 0.0)) / span, np.inf)
    return _normalize(np.exp(-beta * z))


def reps_dual(eta: np.ndarray, S: np.ndarray, epsilon: float) -> tuple[np.ndarray, np.ndarray]:
    """The episodic REPS dual per step and its derivative, for costs S [N, T] (+inf: a
    sample left out) and eta [T] > 0:

        g_t(eta) = eta epsilon - c_min + eta log (1/n) sum_i exp(-(c_i - c_min) / eta),
        g_t'(eta) = epsilon + log (1/n) sum_i exp(-(c_i - c_min) / eta) + sum_i w_i (c_i - c_min) / eta,

    with w the REPS weights at eta and n the valid samples. Returns (g [T], g' [T])."""
    finite = np.isfinite(S)
    n = np.maximum(finite.sum(axis=0), 1)
    c_min = np.min(np.where(finite, S, np.inf), axis=0)
    d = np.where(finite, S - c_min, 0.0)  # >= 0
    z = np.where(finite, -d / eta, -np.inf)
    log_mean = np.log(np.sum(np.exp(z), axis=0)) - np.log(n)  # the largest term is exp(0) = 1
    w = _normalize(np.exp(z))
    g = eta * epsilon - c_min + eta * log_mean
    dg = epsilon + log_mean + np.sum(w * d, axis=0) / eta
    return g, dg


def reps_eta(S: np.ndarray, valid: np.ndarray, epsilon: float) -> np.ndarray:
    """The temperatures eta [T] minimizing the REPS dual of each step (`reps_dual`), by
    L-BFGS-B on eta / span within [1e-6, 1e6], span being the step's cost range (eta only
    matters relative to it). S: [N, T]."""
    S = _masked(S, valid)
    finite = np.isfinite(S)
    lo = np.min(np.where(finite, S, np.inf), axis=0)
    hi = np.max(np.where(finite, S, -np.inf), axis=0)
    span = np.where(np.isfinite(hi - lo) & (hi > lo), hi - lo, 1.0)

    def fun(y):
        g, dg = reps_dual(y * span, S, epsilon)
        return float(np.sum(g / span)), dg  # d(g / span)/dy = g'

    T = S.shape[1]
    res = scipy.optimize.minimize(fun, np.ones(T), jac=True, method="L-BFGS-B",
                                  bounds=[(1e-6, 1e6)] * T, options={"maxiter": 500, "ftol": 1e-14, "gtol": 1e-10})
    return res.x * span


def reps_weights(S: np.ndarray, valid: np.ndarray, eta: np.ndarray) -> np.ndarray:
    """w proportional to exp(-c / eta_t) over the valid samples. S: [N, T], eta: [T] -> W [N, T]."""
    S = _masked(S, valid)
    finite = np.isfinite(S)
    c_min = np.min(np.where(finite, S, np.inf), axis=0, keepdims=True)
    return _normalize(np.where(finite, np.exp(-(S - np.where(np.isfinite(c_min), c_min, 0.0)) / eta), 0.0))


def weight_kl(W: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """KL(w || uniform over the n valid samples) of each step: sum_i w_i log(n w_i). W: [N, T] -> [T]."""
    n = max(int(np.sum(valid)), 1)
    with np.errstate(divide="ignore", invalid="ignore"):
        terms = np.where(W > 0, W * np.log(n * W), 0.0)
    return terms.sum(axis=0)


def effective_samples(W: np.ndarray) -> np.ndarray:
    """Kish's effective sample size 1 / sum_i w_i^2 of each step. W: [N, T] -> [T]."""
    return 1.0 / np.maximum(np.sum(W**2, axis=0), 1e-300)


@jax.jit
def weighted_fit(X: Array, U: Array, W: Array, valid: Array, old: LinearGaussian, prior_samples: float,
                 min_var: float) -> LinearGaussian:
    """The controller refitted to weighted samples, per step, with the old controller's gains
    and covariance as a prior worth `prior_samples` samples (n0) against the weights'
    effective sample size n = 1 / sum_i w_i^2:

        K_t = argmin_K  n sum_i w_ti |u_ti - K x_ti - k|^2 + n0 sum_j v_tj |K[:, j] - Kold_t[:, j]|^2,
        k_t = u_bar - K_t x_bar,
        S_t = (n S_fit + n0 Sold_t) / (n + n0) + min_var I,
        S_fit = sum_i w_ti r_ti r_ti^T / (1 - sum_i w_ti^2),   r = u - K x - k,

    with weighted means x_bar, u_bar and v_tj the variance of x_tj over the valid samples
    (so the prior is as strong along each state coordinate as n0 samples spread like the
    batch). With n0 -> 0 and more samples than dX this is weighted least squares; a
    direction of x the samples do not vary in keeps the old gain. 20 samples, and an elite of
    4, cannot determine a gain matrix of dX columns by themselves (docs/maths.md sec. 5).

    X: [N, T, dX], U: [N, T, dU], W: [N, T] (columns summing to 1), valid: [N] bool (the
    samples the prior's spread is measured on), old: [T, ...]. Returns a LinearGaussian
    [T, ...] (NaN where the fit has no positive-definite S)."""
    dU = U.shape[-1]
    used = valid.astype(X.dtype)
    n_used = jnp.maximum(used.sum(), 1.0)

    def one(x, u, w, K_old, S_old):  # x [N, dX], u [N, dU], w [N]
        n_eff = 1.0 / jnp.maximum(jnp.sum(w**2), 1e-300)
        x_bar, u_bar = w @ x, w @ u
        xc, uc = x - x_bar, u - u_bar
        Cxx = (xc * w[:, None]).T @ xc
        Cxu = (xc * w[:, None]).T @ uc
        mean_used = (used @ x) / n_used
        var = (used @ (x - mean_used) ** 2) / n_used
        lam = prior_samples / n_eff * (var + 1e-8)
        Kt = jnp.linalg.solve(Cxx + jnp.diag(lam), Cxu + lam[:, None] * K_old.T)  # [dX, dU]
        K = Kt.T
        k = u_bar - K @ x_bar
        r = uc - xc @ Kt
        S_fit = (r * w[:, None]).T @ r / jnp.maximum(1.0 - jnp.sum(w**2), 1e-12)
        S = (n_eff * S_fit + prior_samples * S_old) / (n_eff + prior_samples)
        return K, k, 0.5 * (S + S.T) + min_var * jnp.eye(dU)

    K, k, S = jax.vmap(one, in_axes=(1, 1, 1, 0, 0))(X, U, W, old.K, old.S)
    return lingauss.from_covariance(K, k, S)


def _sqrt_psd(A: Array) -> Array:
    """A square root L (A = L L^T) of a symmetric matrix with its negative eigenvalues clipped."""
    lam, V = jnp.linalg.eigh(0.5 * (A + jnp.swapaxes(A, -1, -2)))
    return V * jnp.sqrt(jnp.maximum(lam, 0.0))[..., None, :]


@functools.partial(jax.jit, static_argnums=3)
def pseudo_rollouts(ctrl: LinearGaussian, dyn: LinearDynamics, key: Array, n: int) -> tuple[Array, Array]:
    """n rollouts of the controller through fitted linear-Gaussian dynamics (REPS with
    pseudo-samples): x_0 ~ N(x0_mu, x0_sigma), u_t ~ p(u_t | x_t), x_{t+1} ~ N(F_t [x_t; u_t] + f_t, D_t).

    ctrl: [T, ...], dyn: [T, ...]. Returns X [n, T, dX], U [n, T, dU]."""
    T, dU, dX = ctrl.K.shape
    k0, kx, ku = jax.random.split(key, 3)
    x0 = dyn.x0_mu + jax.random.normal(k0, (n, dX), dyn.x0_mu.dtype) @ _sqrt_psd(dyn.x0_sigma).T
    LD = _sqrt_psd(dyn.D)
    eps_u = jax.random.normal(ku, (T, n, dU), ctrl.K.dtype)
    eps_x = jax.random.normal(kx, (T, n, dX), ctrl.K.dtype)

    def step(x, inp):
        K, k, L, F, f, Ld, eu, ex = inp
        u = x @ K.T + k + eu @ L.T
        x_next = jnp.concatenate([x, u], axis=-1) @ F.T + f + ex @ Ld.T
        return x_next, (x, u)

    _, (X, U) = jax.lax.scan(step, x0, (ctrl.K, ctrl.k, ctrl.chol_S, dyn.F, dyn.f, LD, eps_u, eps_x))
    return jnp.swapaxes(X, 0, 1), jnp.swapaxes(U, 0, 1)
