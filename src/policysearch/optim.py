"""L-BFGS over a pytree that keeps the best finite point it met (optax's L-BFGS inside a
`lax.scan` of a fixed number of steps, so that it compiles once and runs under `jit`)."""

from __future__ import annotations

import math
from typing import Callable

import jax
import jax.numpy as jnp
import optax


def minimize(loss: Callable, x0, iters: int, backtracking: bool = False):
    """`iters` L-BFGS steps on the scalar `loss` from the pytree x0. Its line search is
    optax's zoom search (values and gradients at each trial), or with `backtracking` a
    backtracking search on values alone (cheaper where a gradient costs several values).
    A step to a non-finite point is not taken: the search goes on from the best point.
    Returns (the best finite point met, its loss; x0 and inf when none was finite)."""
    if backtracking:
        # every search starts from the full L-BFGS step (by default it starts from the last
        # accepted step size, which then can only shrink)
        opt = optax.lbfgs(linesearch=optax.scale_by_backtracking_linesearch(
            max_backtracking_steps=15, increase_factor=math.inf, max_learning_rate=1.0))
        value_and_grad = lambda x, state: jax.value_and_grad(loss)(x)  # noqa: E731
    else:
        opt = optax.lbfgs()
        from_state = optax.value_and_grad_from_state(loss)
        value_and_grad = lambda x, state: from_state(x, state=state)  # noqa: E731

    def pick(cond, a, b):
        return jax.tree.map(lambda u, v: jnp.where(cond, u, v), a, b)

    def body(carry, _):
        x, state, best, best_v = carry
        v, g = value_and_grad(x, state)
        better = jnp.isfinite(v) & (v < best_v)
        best, best_v = pick(better, x, best), jnp.where(better, v, best_v)
        updates, state = opt.update(g, state, x, value=v, grad=g, value_fn=loss)
        new = optax.apply_updates(x, updates)
        finite = jnp.all(jnp.array([jnp.all(jnp.isfinite(a)) for a in jax.tree.leaves(new)]))
        return (pick(finite, new, best), state, best, best_v), None

    (x, _, best, best_v), _ = jax.lax.scan(body, (x0, opt.init(x0), x0, jnp.inf), None, length=iters)
    v = loss(x)
    better = jnp.isfinite(v) & (v < best_v)
    return pick(better, x, best), jnp.where(better, v, best_v)
