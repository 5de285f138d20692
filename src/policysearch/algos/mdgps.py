"""`mdgps`: mirror-descent guided policy search with fitted local dynamics.

One neural-network policy pi_theta(u | o) for all training conditions, guided by one
linear-Gaussian controller p_i per condition (Levine & Abbeel 2014, sec. 4, in the mirror
descent form; docs/maths.md sec. 3). Each iteration, from N rollouts per condition of the
network with its noise (sample "policy", the default, from the second iteration on; the
reference code's on-policy variant) or of every p_i (sample "controllers"):

1. linearize the policy at the samples: pi_lin,i(u | x) = N(K x + k, S) (`policy.linearize`);
   when the network was rolled out, pi_lin,i stands for the controller the samples came from;
2. C-step with the LQR family's core (`policysearch.local_lqr`): local models, step adaptation
   and p_i <- argmin E_p[cost] s.t. KL(p || pi_lin,i) <= eps. The step rule "classic" anchors
   the adaptation on the controllers (as lqr); "policy" (the reference code's rule when the
   policy is sampled) on pi_lin_old and pi_lin;
3. S-step: fit the network to the new controllers' action means at the sampled states,
   weighted by their precisions (`policy.fit`), and set its noise in closed form.

On the first iteration the policy is first fitted to the initial controllers, so that its
linearization means something. The policy sees the task's observation o = x[obs_idx]
(partial on the peg tasks), the controllers the full state. `evaluate` rolls the policy's
mean out on the training and the test conditions.
"""

from __future__ import annotations

import time
from typing import NamedTuple

import jax
import jax.numpy as jnp

from policysearch import guided, local_lqr
from policysearch import policy as pol
from policysearch.algos import AlgorithmError, Curve
from policysearch.config import MDGPSConfig as Config
from policysearch.sampler import LinearGaussianPolicy, Sampler, Trajectories

NEEDS = ("cost",)


class Error(AlgorithmError):
    """The mdgps algorithm cannot go on (no positive-definite C-step with traj.no_pd="stop")."""


class State(NamedTuple):
    """The run's state (a pytree of arrays; the checkpoint)."""

    iteration: jax.Array  # [] int
    key: jax.Array  # [2] uint32
    samples: jax.Array  # [] int, rollouts used for training so far
    env_steps: jax.Array  # [] int
    traj: local_lqr.TrajState  # controllers, their local models and GMM buffers
    policy: pol.PolicyParams
    opt_state: tuple  # Adam's state for policy.net
    buffer: guided.SampleBuffer  # earlier iterations' samples for the fit (policy_buffer - 1 of them)


def init(config: Config, task, key: jax.Array) -> State:
    k_pol, key = jax.random.split(jnp.asarray(key, jnp.uint32))
    traj = local_lqr.init(config.traj, task)
    params = pol.init(config.policy, task.dO, task.dU, k_pol, config.init_policy_std)
    buffer = guided.init_buffer(config.policy_buffer, len(task.train_conditions), config.samples, task.T, task.dX)
    return State(jnp.asarray(0), key, jnp.asarray(0), jnp.asarray(0), traj, params,
                 pol.optimizer(config.policy).init(params.net), buffer)


def on_policy(config: Config, state: State) -> bool:
    """Whether this iteration rolls out the network (sample "policy", after the first iteration:
    the first samples the initial controllers, which the network is then fitted to)."""
    return config.sample == "policy" and int(state.iteration) > 0


def policy(config: Config, state: State, task) -> LinearGaussianPolicy | guided.NetworkPolicy:
    """The sampler policy of an iteration: the linear-Gaussian controllers, or the network with
    its noise when sampling on policy."""
    if on_policy(config, state):
        return guided.NetworkPolicy(config.policy, state.policy, task, noise_scale=1.0)
    return LinearGaussianPolicy(state.traj.ctrl)


EVAL_SPLITS = ("train", "test")  # one network for every condition


def eval_policy(config: Config, state: State, task, noise: bool = False) -> guided.NetworkPolicy:
    """What `render` shows and `eval` measures: the network's mean action (with its noise if noise)."""
    return guided.NetworkPolicy(config.policy, state.policy, task, noise_scale=1.0 if noise else 0.0)


def step(config: Config, task, state: State, traj: Trajectories) -> tuple[State, dict]:
    """One MDGPS iteration from rollouts of the controllers. Returns (state, metrics).

    Raises ValueError when the state, the trajectories and the task do not match."""
    conds = task.train_conditions
    local_lqr.check_inputs(task, state.traj, traj.X, traj.U, traj.diverged, conds)
    M, N = traj.diverged.shape
    key, k_init, k_fit, k_traj = jax.random.split(state.key, 4)
    t0 = time.perf_counter()
    X, _, keep, params, opt_state = guided.start_step(config.policy, task, int(state.iteration), state.policy,
                                                 state.opt_state, state.traj.ctrl, traj, k_init)
    t1 = time.perf_counter()
    lin = guided.linearize_all(config.policy, params, task.observation, X)
    anchor = lin if config.step_rule == "policy" else None
    traj_state = state.traj
    if on_policy(config, state):
        # The network was rolled out: its linearization is the controller the samples came from
        # (the step adaptation's "actual" and the fallback's anchor).
        traj_state = traj_state._replace(ctrl=lin)
    ts, info = local_lqr.update(config.traj, task.cost, traj_state, traj.X, traj.U, traj.diverged,
                                task.condition_goals(conds), k_traj, reference=lin, anchor=anchor)
    local_lqr.check_no_pd(config.traj, conds, info, Error)
    t2 = time.perf_counter()
    # S-step on every condition's samples toward its (new, or fallen-back) controller.
    X_fit, use_fit = guided.with_buffer(state.buffer, X, keep)  # and the last policy_buffer - 1 iterations'
    (params, opt_state, before, after), events = guided.s_step(config.policy, task.observation, params, opt_state,
                                                               ts.ctrl, X_fit, use_fit, keep, k_fit)
    t3 = time.perf_counter()

    metrics = local_lqr.metrics(task, conds, traj.X, traj.U, ts, info)
    metrics["events"] = ";".join(filter(None, [metrics["events"], *events]))
    metrics.update({"policy/loss_before": before, "policy/loss_after": after,
                    "time/update_s": t2 - t1, "time/policy_s": (t1 - t0) + (t3 - t2)})
    state = State(state.iteration + 1, key, state.samples + M * N, state.env_steps + M * N * task.T, ts,
                  params, opt_state, guided.push_buffer(state.buffer, X, keep))
    return state, metrics


def evaluate(config: Config, task, state: State, sampler: Sampler) -> dict:
    """The network's mean action on the training and the test conditions (`guided.evaluate`)."""
    return guided.evaluate(config.policy, state.policy, config.eval_rollouts, task, int(state.iteration), sampler)


def memory_bytes(config: Config, task) -> int:
    """An iteration's peak memory, estimated from the sizes (`guided.memory_bytes`)."""
    return guided.memory_bytes(config, task)


def columns(config: Config, task) -> list[str]:
    return local_lqr.columns(task) + guided.policy_columns(task)


def headline(config: Config, task) -> list[tuple[str, str]]:
    return guided.policy_headline(task)


def curves(config: Config, task) -> list[Curve]:
    return guided.policy_curves(task)
