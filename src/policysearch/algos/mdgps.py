"""`mdgps`: mirror-descent guided policy search with fitted local dynamics.

One neural-network policy pi_theta(u | o) for all training conditions, guided by one
linear-Gaussian controller p_i per condition (Levine & Abbeel 2014, sec. 4, in the mirror
descent form; docs/maths.md sec. 3). Each iteration, from N rollouts of every p_i:

1. linearize the policy at the samples: pi_lin,i(u | x) = N(K x + k, S) (`policy.linearize`);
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

import functools
import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from policysearch import local_lqr
from policysearch import policy as pol
from policysearch.algos import AlgorithmError, Curve
from policysearch.config import MDGPSConfig as Config
from policysearch.lingauss import LinearGaussian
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


def init(config: Config, task, key: jax.Array) -> State:
    k_pol, key = jax.random.split(jnp.asarray(key, jnp.uint32))
    traj = local_lqr.init(config.traj, task)
    params = pol.init(config.policy, task.dO, task.dU, k_pol, config.init_policy_std)
    return State(jnp.asarray(0), key, jnp.asarray(0), jnp.asarray(0), traj, params,
                 pol.optimizer(config.policy).init(params.net))


def policy(config: Config, state: State, task) -> LinearGaussianPolicy:
    """The sampler policy of an iteration: the linear-Gaussian controllers."""
    return LinearGaussianPolicy(state.traj.ctrl)


class NetworkPolicy:
    """The network as a sampler policy: u = mu(o(x)) + noise_scale * sigma * noise, one
    network for every condition."""

    def __init__(self, config: pol.PolicyConfig, params: pol.PolicyParams, task, noise_scale: float = 1.0):
        self._config, self._params, self._task = config, params, task
        self._std = np.asarray(params.std) * noise_scale

    def __call__(self, t, x, noise):
        obs = jnp.asarray(self._task.observation(x))
        return np.asarray(_policy_mean(self._config, self._params, obs)) + self._std * noise


_policy_mean = jax.jit(pol.mean, static_argnums=0)


def eval_policy(config: Config, state: State, task) -> NetworkPolicy:
    """What `render` shows and `evaluate` measures: the network's mean action."""
    return NetworkPolicy(config.policy, state.policy, task, noise_scale=0.0)


@functools.partial(jax.jit, static_argnames=("config", "observe"))
def _fit_policy(config: pol.PolicyConfig, observe, params, opt_state, ctrl: LinearGaussian, X, use, key):
    """S-step on samples X [M, N, T, dX] toward the controllers ctrl [M, T, ...]; conditions
    with use [M] False are left out. Returns (params, opt_state, loss before, loss after)."""
    M, N, T, _ = X.shape
    mu, P = jax.vmap(pol.controller_targets)(ctrl, X)  # [M, N, T, dU], [M, T, dU, dU]
    dU = mu.shape[-1]
    prec = jnp.broadcast_to(P[:, None], (M, N) + P.shape[1:]).reshape(-1, dU, dU)
    obs = observe(X).reshape(M * N * T, -1)
    weight = jnp.repeat(use.astype(X.dtype), N * T)
    params = pol.rewhiten(params, obs, weights=weight)  # the same function, whitened for the new data
    return pol.fit(config, params, opt_state, obs, mu.reshape(-1, dU), prec, weight, key)


@functools.partial(jax.jit, static_argnames=("config", "observe"))
def _linearize_all(config: pol.PolicyConfig, params, observe, X):
    """The policy linearized at each condition's samples X [M, N, T, dX]: [M, T, ...]."""
    return jax.vmap(lambda x: pol.linearize(config, params, observe, x))(X)


def step(config: Config, task, state: State, traj: Trajectories) -> tuple[State, dict]:
    """One MDGPS iteration from rollouts of the controllers. Returns (state, metrics).

    Raises ValueError when the state, the trajectories and the task do not match."""
    conds = task.train_conditions
    local_lqr.check_inputs(task, state.traj, traj.X, traj.U, traj.diverged, conds)
    M, N = traj.diverged.shape
    key, k_init, k_fit, k_traj = jax.random.split(state.key, 4)
    t0 = time.perf_counter()
    X = jnp.asarray(traj.X)
    ok = ~jnp.asarray(traj.diverged).any(axis=1)
    params, opt_state = state.policy, state.opt_state
    if int(state.iteration) == 0:  # match the initial controllers first, so that the linearization means something
        params, opt_state, _, _ = _fit_policy(config.policy, task.observation, params, opt_state,
                                              state.traj.ctrl, X, ok, k_init)
    t1 = time.perf_counter()
    lin = _linearize_all(config.policy, params, task.observation, X)
    anchor = lin if config.step_rule == "policy" else None
    ts, info = local_lqr.update(config.traj, task.cost, state.traj, traj.X, traj.U, traj.diverged,
                                task.condition_goals(conds), k_traj, reference=lin, anchor=anchor)
    local_lqr.check_no_pd(config.traj, conds, info, Error)
    t2 = time.perf_counter()
    # S-step on every condition's samples toward its (new, or fallen-back) controller.
    new_params, new_opt, before, after = _fit_policy(config.policy, task.observation, params, opt_state,
                                                     ts.ctrl, X, ok, k_fit)
    events = []
    if not bool(ok.any()):
        before = after = float("nan")  # nothing to fit
    elif not (bool(local_lqr._finite(new_params)) and bool(local_lqr._finite(new_opt))):
        events.append("policy:nonfinite_fit")  # keep the last good network
        before, after = float(before), float("nan")
    else:
        params, opt_state, before, after = new_params, new_opt, float(before), float(after)
    t3 = time.perf_counter()

    metrics = local_lqr.metrics(task, conds, traj.X, traj.U, ts, info)
    metrics["events"] = ";".join(filter(None, [metrics["events"], *events]))
    metrics.update({"policy/loss_before": before, "policy/loss_after": after,
                    "time/update_s": t2 - t1, "time/policy_s": (t1 - t0) + (t3 - t2)})
    state = State(state.iteration + 1, key, state.samples + M * N, state.env_steps + M * N * task.T, ts,
                  params, opt_state)
    return state, metrics


def evaluate(config: Config, task, state: State, sampler: Sampler) -> dict:
    """The policy's mean action rolled out on the training and the test conditions.

    Returns policy/train_metric, policy/test_metric (means over conditions), per-condition
    policy/train{m} and policy/test{m}, and policy extras (e.g. policy/train_inserted). The
    noise key is fixed by the iteration, so evaluation never touches the training's keys.
    """
    if config.eval_rollouts == 0:
        return {}
    out = {}
    key = jax.random.fold_in(jax.random.PRNGKey(7), int(state.iteration))
    net = eval_policy(config, state, task)
    for split in ("train", "test"):
        conds = task.conditions(split)
        if not conds:
            continue
        traj = sampler.sample(task, net, conds, config.eval_rollouts, key)
        values, extras = [], {}
        for m, c in enumerate(conds):
            value = local_lqr.nanmean(task.metric(traj.X[m], traj.U[m], c))
            out[f"policy/{split}{m}"] = value
            values.append(value)
            for name, v in task.metric_extras(traj.X[m], traj.U[m], c).items():
                extras.setdefault(name, []).append(float(np.mean(v)))
        out[f"policy/{split}_metric"] = local_lqr.nanmean(values)
        for name, v in extras.items():
            out[f"policy/{split}_{name}"] = float(np.mean(v))
    return out


def memory_bytes(config: Config, task) -> int:
    """An iteration's peak memory, estimated from the sizes: the core's (`local_lqr.memory_bytes`)
    plus the policy fit's targets per sample step (observation, action, precision) and the
    network's evaluation rollouts."""
    per_step = 8 * 3 * (task.dO + task.dU + task.dU * task.dU)
    return local_lqr.memory_bytes(config.traj, task, config.samples + config.eval_rollouts, per_step)


def columns(config: Config, task) -> list[str]:
    cols = local_lqr.columns(task)
    cols += ["policy/train_metric", "policy/test_metric", "policy/loss_before", "policy/loss_after", "time/policy_s"]
    for split in ("train", "test"):
        cols += [f"policy/{split}_{name}" for name in task.extra_metric_names]
        cols += [f"policy/{split}{m}" for m in range(len(task.conditions(split)))]
    return cols


def headline(config: Config, task) -> list[tuple[str, str]]:
    return local_lqr.headline(task)[:2] + [("pol train", "policy/train_metric"), ("pol test", "policy/test_metric"),
                                           ("kl", "kl"), ("step", "step_mult")]


def curves(config: Config, task) -> list[Curve]:
    metric = task.metric_name
    per_cond = [Curve(f"cond{m}/metric", f"c{m}", metric, "thin") for m in range(len(task.train_conditions))]
    return per_cond + [
        Curve("metric", "controllers, mean", metric),
        Curve("policy/train_metric", "policy, train", metric),
        Curve("policy/test_metric", "policy, test", metric, "dashed"),
        Curve("cost", "controllers, mean", "total cost"),
    ]
