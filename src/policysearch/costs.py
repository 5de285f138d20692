"""Quadratic expansion of a task cost l(x, u, t) by automatic differentiation.

Around each sampled point z_i = [x_t; u_t] of sample i the cost is expanded to
second order, l(z) ~ l_i + g_i^T (z - z_i) + 1/2 (z - z_i)^T H_i (z - z_i), and
rewritten in absolute coordinates

    l(z) ~ 1/2 z^T C z + c^T z + cc,   C = H_i,  c = g_i - H_i z_i,
                                       cc = l_i - g_i^T z_i + 1/2 z_i^T H_i z_i,

then averaged over samples (docs/maths.md sec. 2, "Cost expansion"). The LQR works
with these absolute-coordinate terms, like the fitted dynamics x' = F z + f.
"""

from __future__ import annotations

from functools import partial
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp

CostFn = Callable[..., jax.Array]
"""A task cost l(x [dX], u [dU], t []) -> scalar, or l(x, u, t, goal [dG]) when a goal is
passed, written in JAX."""


class QuadraticCost(NamedTuple):
    """Per-time-step quadratic cost 1/2 z^T C z + c^T z + cc over z = [x; u]."""

    C: jax.Array  # [T, dX+dU, dX+dU]
    c: jax.Array  # [T, dX+dU]
    cc: jax.Array  # [T]


def _bind(cost: CostFn, goal: jax.Array | None) -> Callable[[jax.Array, jax.Array, jax.Array], jax.Array]:
    return cost if goal is None else (lambda x, u, t: cost(x, u, t, goal))


@partial(jax.jit, static_argnums=0)
def evaluate(cost: CostFn, X: jax.Array, U: jax.Array, goal: jax.Array | None = None, t0=0) -> jax.Array:
    """Cost of every sample and time step. X: [N, T, dX], U: [N, T, dU], goal: [dG] or None
    (then cost takes (x, u, t)), t0: the time index of the first step (a branch from step t0)
    -> [N, T]."""
    ts = t0 + jnp.arange(X.shape[1])
    per_t = jax.vmap(_bind(cost, goal), in_axes=(0, 0, 0))
    return jax.vmap(per_t, in_axes=(0, 0, None))(X, U, ts)


def _expand_one(cost: CostFn, x: jax.Array, u: jax.Array, t: jax.Array):
    """Second-order expansion at one point, in absolute coordinates (cost takes (x, u, t))."""
    dX = x.shape[0]
    z = jnp.concatenate([x, u])

    def l_of_z(z):
        return cost(z[:dX], z[dX:], t)

    l = l_of_z(z)
    g = jax.grad(l_of_z)(z)
    H = jax.hessian(l_of_z)(z)
    H = 0.5 * (H + H.T)
    c = g - H @ z
    cc = l - g @ z + 0.5 * z @ H @ z
    return H, c, cc


@partial(jax.jit, static_argnums=0)
def expand(cost: CostFn, X: jax.Array, U: jax.Array, goal: jax.Array | None = None, t0=0) -> QuadraticCost:
    """Sample-averaged quadratic expansion. X: [N, T, dX], U: [N, T, dU], goal: [dG] or None
    (then cost takes (x, u, t)), t0: the time index of the first step (a planning window
    from step t0).

    `cost` is a static argument: pass the same (hashable) function each call, e.g.
    a task's bound `cost` method, so the compiled expansion is reused.
    """
    ts = t0 + jnp.arange(X.shape[1])
    bound = _bind(cost, goal)
    one = lambda x, u, t: _expand_one(bound, x, u, t)  # noqa: E731
    per_t = jax.vmap(one, in_axes=(0, 0, 0))
    C, c, cc = jax.vmap(per_t, in_axes=(0, 0, None))(X, U, ts)
    return QuadraticCost(C.mean(0), c.mean(0), cc.mean(0))
