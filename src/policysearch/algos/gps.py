"""`gps`: guided policy search with unknown dynamics (Levine & Abbeel 2014, sec. 4, Algorithm 1;
docs/maths.md sec. 4).

One neural-network policy pi_theta(u | o) for all training conditions and one linear-Gaussian
controller p_i per condition, brought into agreement by multipliers lambda_{i,t} on their KL
(the constrained GPS Lagrangian, with the multipliers raised by a penalty rule). Each
iteration, from N rollouts of every p_i:

1. fit the local models (the LQR family's core, `policysearch.local_lqr`) and linearize the
   policy at the samples: pi_lin,i(u | x) = N(K x + k, S);
2. update every p_i by the KL-constrained LQR, KL(p_i || p_i,old) <= eps, whose objective
   also holds the policy-agreement term sum_t lambda_{i,t} KL(p_i || pi_lin,i): the modified
   dynamic programming is the max-entropy LQR of (l - lambda log pi_lin - eta log p_old) /
   (eta + lambda) (`lqr.augmented_cost`);
3. fit the network on the same samples to minimize sum_{i,t} lambda_{i,t} KL(pi_theta || p_i)
   (a lambda-weighted, precision-weighted regression of the mean, the variance in closed
   form, optionally with its entropy penalized: `guided.fit_policy`);
4. raise the multipliers: lambda_{i,t} += nu KL(pi_theta || p_i) at the sampled states of
   step t (`guided.policy_kl`), capped at max_lambda; a condition whose update was rejected
   keeps its multipliers.

The controllers are what is sampled; the network alone is measured by `evaluate` on the
training and the test conditions. `mdgps` (mirror descent) stands beside it and shares the
network code (`policysearch.guided`), not this module.
"""

from __future__ import annotations

import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from policysearch import guided, local_lqr, lqr
from policysearch import policy as pol
from policysearch.algos import AlgorithmError, Curve
from policysearch.arrays import nanmean
from policysearch.config import GPSConfig as Config
from policysearch.sampler import LinearGaussianPolicy, Sampler, Trajectories

NEEDS = ("cost",)


class Error(AlgorithmError):
    """The gps algorithm cannot go on (no positive-definite update with traj.no_pd="stop")."""


class State(NamedTuple):
    """The run's state (a pytree of arrays; the checkpoint)."""

    iteration: jax.Array  # [] int
    key: jax.Array  # [2] uint32
    samples: jax.Array  # [] int
    env_steps: jax.Array  # [] int
    traj: local_lqr.TrajState  # controllers, their local models and GMM buffers
    policy: pol.PolicyParams
    opt_state: tuple  # Adam's state for policy.net
    lam: jax.Array  # [M, T] the multipliers lambda_{i,t}
    buffer: guided.SampleBuffer  # earlier iterations' samples for the fit (policy_buffer - 1 of them)


def init(config: Config, task, key: jax.Array) -> State:
    k_pol, key = jax.random.split(jnp.asarray(key, jnp.uint32))
    traj = local_lqr.init(config.traj, task)
    params = pol.init(config.policy, task.dO, task.dU, k_pol, config.init_policy_std)
    lam = np.full((len(task.train_conditions), task.T), config.init_lambda)
    buffer = guided.init_buffer(config.policy_buffer, len(task.train_conditions), config.samples, task.T, task.dX)
    return State(jnp.asarray(0), key, jnp.asarray(0), jnp.asarray(0), traj, params,
                 pol.optimizer(config.policy).init(params.net), jnp.asarray(lam), buffer)


def policy(config: Config, state: State, task) -> LinearGaussianPolicy:
    """The sampler policy of an iteration: the linear-Gaussian controllers."""
    return LinearGaussianPolicy(state.traj.ctrl)


EVAL_SPLITS = ("train", "test")  # one network for every condition


def eval_policy(config: Config, state: State, task, noise: bool = False) -> guided.NetworkPolicy:
    """What `render` shows and `eval` measures: the network's mean action (with its noise if noise)."""
    return guided.NetworkPolicy(config.policy, state.policy, task, noise_scale=1.0 if noise else 0.0)


def raise_multipliers(lam: jax.Array, kl: jax.Array, use: jax.Array, nu: float, max_lambda: float) -> jax.Array:
    """lambda + nu KL for the conditions in use [M] (the others keep theirs), capped at
    max_lambda. lam, kl: [M, T]."""
    return jnp.where(use[:, None], jnp.minimum(lam + nu * kl, max_lambda), lam)


def step(config: Config, task, state: State, traj: Trajectories, known=None) -> tuple[State, dict]:
    """One iteration of Algorithm 1 from rollouts of the controllers. Returns (state, metrics).
    known: [M, ...] dynamics from a known model instead of the fitted ones (`gps-known`).

    Raises Error when a condition has no positive-definite update and traj.no_pd is "stop",
    and ValueError when the state, the trajectories and the task do not match.
    """
    conds = task.train_conditions
    local_lqr.check_inputs(task, state.traj, traj.X, traj.U, traj.diverged, conds)
    M, N = traj.diverged.shape
    key, k_init, k_fit, k_traj = jax.random.split(state.key, 4)
    t0 = time.perf_counter()
    observe = task.observation
    X, ok, keep, params, opt_state = guided.start_step(config.policy, task, int(state.iteration), state.policy,
                                                 state.opt_state, state.traj.ctrl, traj, k_init, state.lam,
                                                 config.entropy_penalty)
    t1 = time.perf_counter()
    lin = guided.linearize_all(config.policy, params, observe, X)
    ts, info = local_lqr.update(config.traj, task.cost, state.traj, traj.X, traj.U, traj.diverged,
                                task.condition_goals(conds), k_traj, agreement=lqr.Agreement(lin, state.lam),
                                known=known)
    local_lqr.check_no_pd(config.traj, conds, info, Error)
    t2 = time.perf_counter()
    X_fit, use_fit = guided.with_buffer(state.buffer, X, keep)
    (params, opt_state, before, after), events = guided.s_step(
        config.policy, observe, params, opt_state, ts.ctrl, X_fit, use_fit, keep, k_fit, state.lam,
        config.entropy_penalty)
    kl = guided.policy_kl(config.policy, params, observe, ts.ctrl, X, keep)  # [M, T]
    # A condition whose update was rejected (its controller fell back) keeps its multipliers:
    # the KL to a fallen-back controller at the new samples measures the rejection, not the
    # disagreement the penalty step is for.
    use = ok & jnp.all(jnp.isfinite(kl), axis=1) & (jnp.asarray(info.status) == local_lqr.OK)
    lam = raise_multipliers(state.lam, jnp.where(use[:, None], kl, 0.0), use, config.nu, config.max_lambda)
    t3 = time.perf_counter()

    metrics = local_lqr.metrics(task, conds, traj.X, traj.U, ts, info)
    metrics["events"] = ";".join(filter(None, [metrics["events"], *events]))
    kl_total, lam_mean = np.asarray(kl).sum(-1), np.asarray(lam).mean(-1)
    for m in range(M):
        metrics[f"cond{m}/policy_kl"] = float(kl_total[m])
        metrics[f"cond{m}/lambda"] = float(lam_mean[m])
    metrics.update({
        "policy_kl": nanmean(kl_total), "lambda": float(lam_mean.mean()),
        "policy/loss_before": before, "policy/loss_after": after,
        "time/update_s": t2 - t1, "time/policy_s": (t1 - t0) + (t3 - t2),
    })
    state = State(state.iteration + 1, key, state.samples + M * N, state.env_steps + M * N * task.T, ts,
                  params, opt_state, lam, guided.push_buffer(state.buffer, X, keep))
    return state, metrics


def evaluate(config: Config, task, state: State, sampler: Sampler) -> dict:
    """The network's mean action on the training and the test conditions (`guided.evaluate`)."""
    return guided.evaluate(config.policy, state.policy, config.eval_rollouts, task, int(state.iteration), sampler)


def memory_bytes(config: Config, task) -> int:
    """An iteration's peak memory, estimated from the sizes (`guided.memory_bytes`)."""
    return guided.memory_bytes(config, task)


def columns(config: Config, task) -> list[str]:
    per_cond = [f"cond{m}/{k}" for m in range(len(task.train_conditions)) for k in ("policy_kl", "lambda")]
    return local_lqr.columns(task) + ["policy_kl", "lambda"] + guided.policy_columns(task) + per_cond


def headline(config: Config, task) -> list[tuple[str, str]]:
    return guided.policy_headline(task)[:4] + [("pol kl", "policy_kl"), ("lambda", "lambda"), ("step", "step_mult")]


def curves(config: Config, task) -> list[Curve]:
    return guided.policy_curves(task) + [Curve("policy_kl", "sum_t KL(policy || controller), mean", "agreement"),
                                         Curve("lambda", "lambda, mean", "agreement", "dashed")]
