"""Trust-region policy optimization's numerics (Schulman et al. 2015, the paper's sec. 5-6;
docs/maths.md sec. 4). Pure functions on arrays; the algorithm around them is
`policysearch.algos.trpo`.

- `gaussian_logp`, `gaussian_kl`, `gaussian_entropy`: a diagonal Gaussian policy
  N(mean, diag(exp(log_std))^2) with a state-independent log std;
- `conjugate_gradient`: x = A^-1 b from matrix-vector products (A symmetric positive definite);
- `fisher_vector_product`: v -> (H + damping I) v, H the Hessian of the mean KL at the old
  parameters (which equals the Fisher information matrix there);
- `max_step`: the step sqrt(2 delta / s^T A s) s along the natural gradient s;
- `line_search`: the first of step, step/2, step/4, ... that improves the surrogate within
  the KL bound (all candidates evaluated in one batch), else no step;
- `gae`: generalized advantage estimation over fixed-horizon rollouts with a validity mask;
- `vine_surrogate`: paper 1's importance-sampled, self-normalized surrogate over the K actions
  tried at each state of the rollout set.
"""

from __future__ import annotations

from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp

Array = jax.Array

LOG_2PI = float(jnp.log(2.0 * jnp.pi))


def gaussian_logp(mean: Array, log_std: Array, u: Array) -> Array:
    """log N(u; mean, diag(exp(2 log_std))): mean, u [..., dU], log_std [dU]; returns [...]."""
    z = (u - mean) * jnp.exp(-log_std)
    return -0.5 * jnp.sum(z**2, -1) - jnp.sum(log_std) - 0.5 * mean.shape[-1] * LOG_2PI


def gaussian_kl(mean0: Array, log_std0: Array, mean1: Array, log_std1: Array) -> Array:
    """KL(N0 || N1) of diagonal Gaussians: means [..., dU], log stds [dU]; returns [...] >= 0."""
    var0, var1 = jnp.exp(2 * log_std0), jnp.exp(2 * log_std1)
    return jnp.sum(log_std1 - log_std0 + (var0 + (mean0 - mean1) ** 2) / (2 * var1) - 0.5, -1)


def gaussian_entropy(log_std: Array) -> Array:
    """Entropy of N(., diag(exp(2 log_std))) [dU]; a scalar."""
    return jnp.sum(log_std) + 0.5 * log_std.shape[-1] * (1.0 + LOG_2PI)


def conjugate_gradient(matvec: Callable[[Array], Array], b: Array, iters: int, tol: float = 1e-10) -> Array:
    """Approximately solves A x = b for symmetric positive-definite A given by matvec, in at
    most iters steps (fewer when the squared residual falls below tol). b: [n]; returns [n]."""

    def cond(c):
        i, _, _, _, rr = c
        return (i < iters) & (rr > tol)

    def body(c):
        i, x, r, p, rr = c
        Ap = matvec(p)
        alpha = rr / jnp.maximum(p @ Ap, 1e-300)
        x, r = x + alpha * p, r - alpha * Ap
        rr_new = r @ r
        return i + 1, x, r, r + (rr_new / jnp.maximum(rr, 1e-300)) * p, rr_new

    _, x, _, _, _ = jax.lax.while_loop(cond, body, (0, jnp.zeros_like(b), b, b, b @ b))
    return x


def fisher_vector_product(kl_fn: Callable[[Array], Array], theta: Array, damping: float) -> Callable[[Array], Array]:
    """v -> (d^2 kl / d theta^2 at theta) v + damping v, by forward-over-reverse differentiation.

    kl_fn(theta') is the mean KL(pi_old || pi_theta') over the batch, theta [n] the old
    parameters (flat), where kl_fn has zero value and gradient.
    """
    grad = jax.grad(kl_fn)
    return lambda v: jax.jvp(grad, (theta,), (v,))[1] + damping * v


def max_step(direction: Array, Adir: Array, max_kl: float) -> Array:
    """The step along direction [n] to the edge of the quadratic KL model: 1/2 s^T A s = max_kl.
    Adir = A direction. A non-positive curvature gives no step."""
    shs = direction @ Adir
    return jnp.where(shs > 0, jnp.sqrt(2.0 * max_kl / jnp.maximum(shs, 1e-300)), 0.0) * direction


class SearchResult(NamedTuple):
    theta: Array  # [n] the accepted parameters (the old ones when nothing was accepted)
    accepted: Array  # [] bool
    fraction: Array  # [] the accepted fraction of the full step (0 when none)
    improvement: Array  # [] surrogate(theta) - surrogate(theta_old)
    kl: Array  # [] mean KL of the accepted parameters (0 when none)


def line_search(surrogate: Callable[[Array], Array], kl_fn: Callable[[Array], Array], theta: Array, step: Array,
                max_kl: float, backtracks: int = 10, ratio: float = 0.5) -> SearchResult:
    """The largest of step * ratio^j, j = 0 .. backtracks - 1, whose surrogate improves on
    theta's and whose mean KL is at most max_kl (both finite); none: theta unchanged.

    surrogate, kl_fn: flat parameters [n] -> scalar; theta, step: [n]. Every candidate is
    evaluated at once (vmap), so the search costs one batched pass, not up to `backtracks`.
    """
    fractions = ratio ** jnp.arange(backtracks, dtype=theta.dtype)
    candidates = theta[None] + fractions[:, None] * step[None]
    f0 = surrogate(theta)
    f = jax.vmap(surrogate)(candidates)
    kl = jax.vmap(kl_fn)(candidates)
    ok = jnp.isfinite(f) & jnp.isfinite(kl) & (f > f0) & (kl <= max_kl)
    first = jnp.argmax(ok)
    accepted = ok[first]
    return SearchResult(jnp.where(accepted, candidates[first], theta), accepted,
                        jnp.where(accepted, fractions[first], 0.0),
                        jnp.where(accepted, f[first] - f0, 0.0), jnp.where(accepted, kl[first], 0.0))


@jax.jit  # (un-jitted, its scan was traced and compiled again on every call: 0.18 s each)
def gae(rewards: Array, values: Array, valid: Array, terminated: Array, gamma: float, lam: float,
        end_values: Array | None = None) -> tuple[Array, Array]:
    """Generalized advantage estimates and value targets over rollouts of H steps.

    Args:
      rewards [N, H]: reward of the action at step k; values [N, H]: V(x_k);
      valid [N, H] bool: step k was taken (a prefix of each row);
      terminated [N] bool: the rollout ended in a terminal state (its value after the last
        valid step is 0); otherwise it was cut (by the horizon or a step budget) and is
        bootstrapped with end_values;
      end_values [N]: V of the state each rollout's last action reached (None: V at its last
        valid state, for when that state was not observed).
    Returns:
      (advantages, returns) [N, H]: A_k = sum_j (gamma lam)^j delta_{k+j} with
      delta_k = r_k + gamma V(x_{k+1}) - V(x_k), and returns = A + V; 0 where not valid.
    """
    valid = valid.astype(bool)
    next_valid = jnp.concatenate([valid[:, 1:], jnp.zeros_like(valid[:, :1])], axis=1)
    next_values = jnp.concatenate([values[:, 1:], jnp.zeros_like(values[:, :1])], axis=1)
    after = values if end_values is None else jnp.broadcast_to(end_values[:, None], values.shape)
    end_value = jnp.where(terminated[:, None], 0.0, after)  # after the last valid step
    v_next = jnp.where(next_valid, next_values, end_value)
    delta = jnp.where(valid, rewards + gamma * v_next - values, 0.0)

    def back(a_next, inp):
        d, nv = inp
        a = d + gamma * lam * jnp.where(nv, a_next, 0.0)
        return a, a

    _, adv = jax.lax.scan(back, jnp.zeros(rewards.shape[0], rewards.dtype), (delta.T, next_valid.T), reverse=True)
    adv = jnp.where(valid, adv.T, 0.0)
    return adv, jnp.where(valid, adv + values, 0.0)


def vine_surrogate(logp_new: Array, logp_old: Array, q: Array) -> Array:
    """Paper 1's vine surrogate: the mean over the S states of sum_k w_k Q_k / sum_k w_k, with
    w_k = pi_new(a_k | s) / pi_old(a_k | s) for the K actions tried at each state.

    logp_new, logp_old, q: [S, K]. Q is centred per state first (the estimate does not change:
    the weights are self-normalized), which keeps it well scaled.
    """
    w = jax.nn.softmax(logp_new - logp_old, axis=-1)  # w_k / sum_k w_k, computed stably
    return jnp.mean(jnp.sum(w * (q - jnp.mean(q, axis=-1, keepdims=True)), axis=-1))
