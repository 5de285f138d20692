"""`lqr`: trajectory optimization under unknown dynamics, one controller per condition
(Levine & Abbeel 2014, sec. 3; the LQR with fitted local models, "LQR-FLM").

Each iteration samples `samples` rollouts of every condition's linear-Gaussian controller
and improves the controllers with the LQR family's core (`policysearch.local_lqr`): local
dynamics with the GMM prior, the cost expanded at the samples, step adaptation, and the
KL-constrained update against the sampled controller, accepted or rejected per condition.
"""

from __future__ import annotations

import time
from typing import NamedTuple

import jax
import jax.numpy as jnp

from policysearch import local_lqr
from policysearch.algos import AlgorithmError, Curve, controller_curves
from policysearch.config import LQRFLMConfig as Config
from policysearch.sampler import LinearGaussianPolicy, Trajectories

NEEDS = ("cost",)


class Error(AlgorithmError):
    """The lqr algorithm cannot go on (no positive-definite update with no_pd="stop")."""


class State(NamedTuple):
    """Everything the run needs to continue (a pytree; saved as the checkpoint)."""

    iteration: jax.Array  # [] int, iterations completed
    key: jax.Array  # [2] uint32 PRNG key
    samples: jax.Array  # [] int, rollouts so far
    env_steps: jax.Array  # [] int, control steps simulated so far
    traj: local_lqr.TrajState  # [M, ...] controllers and their local-model history


def init(config: Config, task, key: jax.Array) -> State:
    """Initial controllers for every training condition and an empty history."""
    return State(jnp.asarray(0), jnp.asarray(key, jnp.uint32), jnp.asarray(0), jnp.asarray(0),
                 local_lqr.init(config, task))


def policy(config: Config, state: State, task) -> LinearGaussianPolicy:
    """The sampler policy: the current controllers, one per condition."""
    return LinearGaussianPolicy(state.traj.ctrl)


def step(config: Config, task, state: State, traj: Trajectories) -> tuple[State, dict]:
    """One iteration from rollouts of `policy(...)`. Returns (state, metrics).

    Raises Error when a condition has no positive-definite update and config.no_pd is "stop",
    and ValueError when the state, the trajectories and the task do not match.
    """
    conds = task.train_conditions
    local_lqr.check_inputs(task, state.traj, traj.X, traj.U, traj.diverged, conds)
    M, N = traj.diverged.shape
    key, sub = jax.random.split(state.key)
    t0 = time.perf_counter()
    ts, info = local_lqr.update(config, task.cost, state.traj, traj.X, traj.U, traj.diverged,
                                task.condition_goals(conds), sub)
    local_lqr.check_no_pd(config, conds, info, Error)
    metrics = local_lqr.metrics(task, conds, traj.X, traj.U, ts, info)
    metrics["time/update_s"] = time.perf_counter() - t0
    state = State(state.iteration + 1, key, state.samples + M * N, state.env_steps + M * N * task.T, ts)
    return state, metrics


def memory_bytes(config: Config, task) -> int:
    """An iteration's peak memory, estimated from the sizes (`local_lqr.memory_bytes`)."""
    return local_lqr.memory_bytes(config, task, config.samples)


def columns(config: Config, task) -> list[str]:
    return local_lqr.columns(task)


def headline(config: Config, task) -> list[tuple[str, str]]:
    return local_lqr.headline(task)


def curves(config: Config, task) -> list[Curve]:
    return controller_curves(task)
