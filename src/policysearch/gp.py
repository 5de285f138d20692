"""Gaussian-process dynamics with moment matching, the model of PILCO (Deisenroth & Rasmussen
2011; docs/maths.md sec. 5.3).

One independent GP per output dimension a = 1..E, zero mean, squared-exponential kernel with
automatic relevance determination,

    k_a(z, z') = sf_a^2 exp(-1/2 (z - z')^T Lambda_a^{-1} (z - z')),  Lambda_a = diag(ell_a^2),

and Gaussian observation noise sn_a^2. The marginal likelihood and the deterministic-input
predictions are tinygp's (`tinygp.GaussianProcess`); what no GP library provides is written
here: the exact mean, covariance and input-output covariance of the GP's prediction at a
Gaussian input z ~ N(m, S) (`moment_match`), which PILCO propagates through time.

Pure functions over NamedTuples; shapes in the docstrings (n training points, D inputs, E
outputs). Everything is float64.
"""

from __future__ import annotations

from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import tinygp

from policysearch import optim

JITTER = 1e-8  # added to the kernel matrix's diagonal (relative to sf^2)


class GPParams(NamedTuple):
    """The hyperparameters of E independent GPs, as logarithms."""

    log_ell: jax.Array  # [E, D] length-scales
    log_sf: jax.Array  # [E] signal standard deviations
    log_sn: jax.Array  # [E] noise standard deviations


class GPModel(NamedTuple):
    """E GPs conditioned on data, ready to predict (`condition`)."""

    params: GPParams
    Z: jax.Array  # [n, D] training inputs
    beta: jax.Array  # [E, n] (K_a + sn_a^2 I)^{-1} y_a
    iK: jax.Array  # [E, n, n] (K_a + sn_a^2 I)^{-1}


def initial_params(Z: jax.Array, Y: jax.Array) -> GPParams:
    """A start for the hyperparameter fit from the data's spread: length-scales the inputs'
    standard deviations, signal the outputs', noise a tenth of it (PILCO's reference code
    starts the same way). Z: [n, D], Y: [n, E]."""
    zs = jnp.maximum(jnp.std(Z, axis=0), 1e-6)
    ys = jnp.maximum(jnp.std(Y, axis=0), 1e-6)
    E = Y.shape[1]
    return GPParams(jnp.tile(jnp.log(zs), (E, 1)), jnp.log(ys), jnp.log(0.1 * ys))


def kernel(log_ell: jax.Array, log_sf: jax.Array) -> tinygp.kernels.Kernel:
    """One output's kernel as a tinygp kernel. log_ell: [D], log_sf: []."""
    return jnp.exp(2 * log_sf) * tinygp.transforms.Linear(jnp.exp(-log_ell), tinygp.kernels.ExpSquared())


def _diagonal(log_sf, log_sn) -> jax.Array:
    """What the kernel matrix adds on its diagonal: the noise variance and a jitter relative to
    the signal variance. log_sf, log_sn: [] -> []."""
    return jnp.exp(2 * log_sn) + JITTER * jnp.exp(2 * log_sf)


def _gp(log_ell, log_sf, log_sn, Z) -> tinygp.GaussianProcess:
    return tinygp.GaussianProcess(kernel(log_ell, log_sf), Z, diag=_diagonal(log_sf, log_sn))


def neg_log_likelihood(params: GPParams, Z: jax.Array, Y: jax.Array) -> jax.Array:
    """The negative log marginal likelihood of each output's GP. Z: [n, D], Y: [n, E] -> [E]."""
    one = lambda le, lf, ln, y: -_gp(le, lf, ln, Z).log_probability(y)  # noqa: E731
    # one output at a time, not vmap: batched LAPACK deadlocked under autodiff (see `_spd_solve`)
    return jax.lax.map(lambda a: one(*a), (params.log_ell, params.log_sf, params.log_sn, Y.T))


def curb(params: GPParams, zs: jax.Array, ys: jax.Array, max_ell: float = 100.0, max_snr: float = 500.0,
         power: int = 30) -> jax.Array:
    """A penalty per output that is ~0 inside a box and steep outside: length-scales up to
    `max_ell` times the inputs' spread zs [D], and a signal-to-noise ratio sf/sn up to
    `max_snr`; sn is also kept above 1e-6 ys. The hyperparameter fit of few, nearly
    deterministic points otherwise runs to zero noise and a singular kernel (PILCO's
    reference code curbs its hyperparameters the same way). -> [E]"""
    ell = jnp.sum(((params.log_ell - jnp.log(zs)) / jnp.log(max_ell)) ** power, axis=1)
    snr = ((params.log_sf - params.log_sn) / jnp.log(max_snr)) ** power
    floor = 1e3 * jax.nn.relu(jnp.log(1e-6 * ys) - params.log_sn) ** 2
    return ell + snr + floor


@partial(jax.jit, static_argnames=("iters",))
def fit(Z: jax.Array, Y: jax.Array, start: GPParams, iters: int = 100) -> tuple[GPParams, jax.Array]:
    """The hyperparameters maximizing the marginal likelihood of each output (with `curb`),
    by `iters` L-BFGS steps from `start` on the sum over outputs (they are independent, so
    this is each output's fit, with one line search). Z: [n, D], Y: [n, E]. Returns (params,
    the negative log likelihood per output [E] at them). A non-finite step keeps the best
    finite parameters met so far."""
    zs = jnp.maximum(jnp.std(Z, axis=0), 1e-6)
    ys = jnp.maximum(jnp.std(Y, axis=0), 1e-6)

    def loss(p):
        return jnp.sum(neg_log_likelihood(p, Z, Y) + curb(p, zs, ys)) / Z.shape[0]

    params, _ = optim.minimize(loss, start, iters)
    return params, neg_log_likelihood(params, Z, Y)


@jax.jit
def condition(params: GPParams, Z: jax.Array, Y: jax.Array) -> GPModel:
    """E GPs with hyperparameters `params` conditioned on inputs Z [n, D] and targets Y [n, E]."""
    n = Z.shape[0]

    def one(le, lf, ln, y):
        K = kernel(le, lf)(Z, Z) + _diagonal(lf, ln) * jnp.eye(n)
        iK = _spd_solve(K, jnp.eye(n))[1]
        return iK @ y, iK

    beta, iK = jax.lax.map(lambda a: one(*a), (params.log_ell, params.log_sf, params.log_sn, Y.T))  # see `_spd_solve`
    return GPModel(params, Z, beta, iK)


def predict(model: GPModel, z: jax.Array) -> tuple[jax.Array, jax.Array]:
    """The GPs' mean and latent variance at deterministic inputs z [q, D] -> ([q, E], [q, E])."""
    p = model.params
    k = jax.vmap(lambda le, lf: kernel(le, lf)(z, model.Z), out_axes=1)(p.log_ell, p.log_sf)  # [q, E, n]
    mean = jnp.einsum("qen,en->qe", k, model.beta)
    var = jnp.exp(2 * p.log_sf)[None] - jnp.einsum("qen,enm,qem->qe", k, model.iK, k)
    return mean, var


def _spd_solve(A: jax.Array, B: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(log |A|, A^{-1} B) for one symmetric positive-definite A [D, D] and B [D, k], by Cholesky.

    The GP code calls it through `lax.map`, one matrix at a time, never on a batch: jaxlib
    0.10.2's batched LAPACK kernels split a batch over XLA's thread pool, and inside the
    reverse pass of PILCO's `lax.scan` that deadlocked (docs/design.md, "PILCO hangs on jax 0.10")."""
    L = jnp.linalg.cholesky(A)
    logdet = 2 * jnp.sum(jnp.log(jnp.diagonal(L)))
    return logdet, jax.scipy.linalg.cho_solve((L, True), B)


def moment_match(model: GPModel, m: jax.Array, S: jax.Array, noise: bool = True
                 ) -> tuple[jax.Array, jax.Array, jax.Array]:
    """The exact first two moments of the GPs' prediction at a Gaussian input z ~ N(m, S)
    [Deisenroth & Rasmussen 2011, sec. 2.2; Deisenroth's thesis, sec. 2.3.2]: with
    nu_i = z_i - m,

        M_a = sum_i beta_ai q_ai,   q_ai = sf_a^2 |S Lambda_a^{-1} + I|^{-1/2} exp(-1/2 nu_i^T (S + Lambda_a)^{-1} nu_i)
        cov(z, f_a) = S (S + Lambda_a)^{-1} sum_i beta_ai q_ai nu_i
        E[f_a f_b] = beta_a^T Q^{ab} beta_b (+ sf_a^2 - tr(iK_a Q^{aa}) when a = b),
        Q^{ab}_ij = k_a(z_i, m) k_b(z_j, m) |R|^{-1/2} exp(1/2 y_ij^T R^{-1} S y_ij),
        R = S (Lambda_a^{-1} + Lambda_b^{-1}) + I,  y_ij = Lambda_a^{-1} nu_i + Lambda_b^{-1} nu_j.

    m: [D], S: [D, D]. Returns (mean [E], covariance [E, E], cov(z, prediction) [D, E]); with
    `noise` the covariance is the noisy observation's (sn_a^2 on the diagonal). Q is formed
    in log space, and R^{-1} S (symmetric) by one solve, with no inverse of S: S may be
    singular (a deterministic input gives the plain GP prediction)."""
    p, Z, beta, iK = model
    E, D = p.log_ell.shape
    nu = Z - m  # [n, D]
    w = jnp.exp(-2 * p.log_ell)  # [E, D] the diagonals of Lambda_a^{-1}
    sf2 = jnp.exp(2 * p.log_sf)  # [E]
    I = jnp.eye(D)
    # the mean and the input-output covariance, every output at once
    A = S[None] + jnp.eye(D)[None] / w[:, None, :]  # [E, D, D] S + Lambda_a
    logdetA, iA = jax.lax.map(lambda a: _spd_solve(a, I), A)  # [E], [E, D, D]
    sol = jnp.einsum("edc,nc->edn", iA, nu)  # [E, D, n] (S + Lambda_a)^{-1} nu_i
    logdet = logdetA + jnp.sum(jnp.log(w), axis=1)  # log|S Lambda_a^{-1} + I| = log|S + Lambda_a| - log|Lambda_a|
    q = sf2[:, None] * jnp.exp(-0.5 * logdet[:, None] - 0.5 * jnp.einsum("nd,edn->en", nu, sol))  # [E, n]
    bq = beta * q
    M = jnp.sum(bq, axis=1)
    C = jnp.einsum("de,ke->kd", S, jnp.einsum("edn,en->ed", sol, bq)).T  # [D, E]
    # the second moments of every pair a <= b (indices are static: E is a shape)
    ia, ib = np.triu_indices(E)
    logk = 2 * p.log_sf[:, None] - 0.5 * w @ (nu**2).T  # [E, n] log k_a(z_i, m)
    # R = W^{-1/2} B W^{1/2} with B = W^{1/2} S W^{1/2} + I (SPD), W = Lambda_a^{-1} + Lambda_b^{-1}:
    # |R| = |B| and R^{-1} S = W^{-1/2} B^{-1} W^{1/2} S, by Cholesky
    sw = jnp.sqrt(w[ia] + w[ib])  # [P, D]
    logdetR, T = jax.lax.map(lambda v: _spd_solve(v[:, None] * S * v + I, v[:, None] * S), sw)
    T = T / sw[:, :, None]
    T = 0.5 * (T + jnp.swapaxes(T, 1, 2))  # R^{-1} S is symmetric
    y = nu[None] * w[:, None, :]  # [E, n, D] Lambda_a^{-1} nu_i
    ya, yb = y[ia], y[ib]
    ta, tb = jnp.einsum("pnd,pde->pne", ya, T), jnp.einsum("pnd,pde->pne", yb, T)
    qa, qb = 0.5 * jnp.sum(ta * ya, -1), 0.5 * jnp.sum(tb * yb, -1)
    logQ = ((logk[ia] + qa)[:, :, None] + (logk[ib] + qb)[:, None, :] + jnp.einsum("pnd,pmd->pnm", ta, yb)
            - 0.5 * logdetR[:, None, None])
    Q = jnp.exp(logQ)  # [P, n, n]
    second = jnp.einsum("pn,pn->p", beta[ia], jnp.einsum("pnm,pm->pn", Q, beta[ib]))
    diag = np.flatnonzero(ia == ib)  # the pairs a = b, in order a = 0..E-1
    second = second.at[diag].add(sf2 - jnp.einsum("enm,enm->e", iK, Q[diag]))
    EE = jnp.zeros((E, E)).at[ia, ib].set(second).at[ib, ia].set(second)
    V = EE - jnp.outer(M, M)
    if noise:
        V = V + jnp.diag(jnp.exp(2 * p.log_sn))
    return M, 0.5 * (V + V.T), C
