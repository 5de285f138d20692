"""Mirror-descent guided policy search (MDGPS) with fitted local dynamics.

One neural-network policy pi_theta(u | o) for all training conditions, guided by one
linear-Gaussian controller p_i per condition (Levine & Abbeel 2014, sec. 4; the mirror
descent form of REFERENCE.md sec. 3). Each iteration, from N rollouts of every p_i:

1. local models: dynamics fitted with the GMM prior and the cost expanded at the samples
   (as `trajopt`);
2. linearize the policy at the samples: pi_lin,i(u | x) = N(K x + k, S) (`policy.linearize`);
3. step adaptation from the last iteration's prediction, with J the Laplace estimate of the
   expected cost: "classic" (as lqr) previous = J(p_old, old model), predicted = J(p_i, old
   model), actual = J(p_i, new model); "policy" (the reference code's rule for sampling the
   policy) uses pi_lin_old and pi_lin in place of p_old and p_i in previous and actual;
4. C-step: p_i <- argmin E_p[cost] s.t. KL(p || pi_lin,i) <= eps (the KL-constrained LQR
   with the linearized policy as the reference distribution);
5. S-step: fit the network to the new controllers' action means at the sampled states,
   weighted by their precisions (`policy.fit`), and set its noise in closed form.

On the first iteration the policy is first fitted to the initial controllers, so that its
linearization means something. The policy sees the task's observation o = x[obs_idx]
(partial on the peg tasks), the controllers the full state. `evaluate` rolls the policy's
mean out on the training and the test conditions.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Literal, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from policysearch import lqr
from policysearch import policy as pol
from policysearch.algos import trajopt
from policysearch.algos.trajopt import LQRConfig, LQRState
from policysearch.lingauss import LinearGaussian
from policysearch.sampler import Sampler, Trajectories
from policysearch.tasks.base import Task


@dataclasses.dataclass(frozen=True)
class MDGPSConfig:
    """MDGPS: the C-step's settings (`traj`, as the lqr algorithm's) and the policy's."""

    samples: int = 5  # rollouts of each controller per iteration
    traj: LQRConfig = LQRConfig()  # dynamics, GMM prior, KL step, initial controllers
    policy: pol.PolicyConfig = pol.PolicyConfig()
    init_policy_std: float = 1.0  # policy noise before its first fit
    eval_rollouts: int = 1  # rollouts of the policy's mean per condition in `evaluate` (0: none)
    # Step adaptation from the controllers' predicted and actual costs ("classic", as lqr), or
    # from the policy's linearizations ("policy", the reference code's rule for sampling the policy).
    step_rule: Literal["classic", "policy"] = "classic"

    def __post_init__(self):
        if self.samples < 2:
            raise ValueError(f"mdgps.samples={self.samples} is out of range; allowed: >= 2")
        if self.init_policy_std <= 0:
            raise ValueError(f"mdgps.init_policy_std={self.init_policy_std} is out of range; allowed: > 0")
        if self.eval_rollouts < 0:
            raise ValueError(f"mdgps.eval_rollouts={self.eval_rollouts} is out of range; allowed: >= 0")
        if self.step_rule not in ("classic", "policy"):
            raise ValueError(f"mdgps.step_rule={self.step_rule!r} is not valid; allowed: classic, policy")


class MDGPSState(NamedTuple):
    """The run's state (a pytree of arrays; the checkpoint)."""

    iteration: jax.Array  # [] int
    key: jax.Array  # [2] uint32
    samples: jax.Array  # [] int, rollouts used for training so far
    env_steps: jax.Array  # [] int
    traj: LQRState  # controllers, their local models and GMM buffers (its own counters unused)
    policy: pol.PolicyParams
    opt_state: tuple  # Adam's state for policy.net
    pol_lin: LinearGaussian  # [M, T, ...] the policy linearized at the last accepted samples


def init(config: MDGPSConfig, task: Task, key: jax.Array) -> MDGPSState:
    k_traj, k_pol, key = jax.random.split(jnp.asarray(key, jnp.uint32), 3)
    traj = trajopt.init(_traj_config(config), task, k_traj)
    params = pol.init(config.policy, task.dO, task.dU, k_pol, config.init_policy_std)
    return MDGPSState(
        iteration=jnp.asarray(0), key=key, samples=jnp.asarray(0), env_steps=jnp.asarray(0), traj=traj,
        policy=params, opt_state=pol.optimizer(config.policy).init(params.net), pol_lin=traj.ctrl,
    )


def _traj_config(config: MDGPSConfig) -> LQRConfig:
    return dataclasses.replace(config.traj, samples=config.samples)


def policy(state: MDGPSState):
    """The sampler policy of this iteration: the linear-Gaussian controllers."""
    return trajopt.policy(state.traj)


class NetworkPolicy:
    """The network as a sampler policy: u = mu(o(x)) + noise_scale * sigma * noise, one
    network for every condition."""

    def __init__(self, config: pol.PolicyConfig, params: pol.PolicyParams, task: Task, noise_scale: float = 1.0):
        self._config, self._params, self._task = config, params, task
        self._std = np.asarray(params.std) * noise_scale

    def __call__(self, t, x, noise):
        obs = jnp.asarray(self._task.observation(x))
        return np.asarray(_policy_mean(self._config, self._params, obs)) + self._std * noise


_policy_mean = jax.jit(pol.mean, static_argnums=0)


def network_policy(config: MDGPSConfig, state: MDGPSState, task: Task, noise_scale: float = 1.0) -> NetworkPolicy:
    return NetworkPolicy(config.policy, state.policy, task, noise_scale)


def _fit_policy(config: MDGPSConfig, task: Task, state: MDGPSState, ctrl: LinearGaussian, X: np.ndarray,
                key: jax.Array):
    """S-step on samples X [M, N, T, dX] toward the controllers ctrl [M, T, ...]."""
    M, N, T, _ = X.shape
    Xj = jnp.asarray(X)
    mu, P = jax.vmap(pol.controller_targets)(ctrl, Xj)  # [M, N, T, dU], [M, T, dU, dU]
    prec = jnp.broadcast_to(P[:, None], (M, N) + P.shape[1:])
    obs = task.observation(Xj).reshape(M * N * T, -1)
    params = pol.rewhiten(state.policy, obs)  # the same function, whitened for the new data
    dU = task.dU
    params, opt_state, before, after = pol.fit(
        config.policy, params, state.opt_state, obs, mu.reshape(-1, dU), prec.reshape(-1, dU, dU),
        jnp.ones(M * N * T), key,
    )
    if not (trajopt._finite(params) and trajopt._finite(opt_state)):
        return state, float(before), float("nan")  # keep the last good network; the caller logs it
    return state._replace(policy=params, opt_state=opt_state), float(before), float(after)


def step(config: MDGPSConfig, task: Task, state: MDGPSState, traj: Trajectories):
    """One MDGPS iteration from rollouts of state's controllers. Returns (state, metrics)."""
    tcfg = _traj_config(config)
    conds = task.train_conditions
    M, N = traj.diverged.shape
    T = task.T
    key, k_init, k_fit, *cond_keys = jax.random.split(state.key, M + 3)
    state = state._replace(key=key)
    times = dict(dynamics=0.0, gmm=0.0, traj=0.0, policy=0.0)
    out = {f"cond{m}/{k}": np.nan for m in range(M) for k in ("cost", "metric", "eta", "step_mult", "kl", "dual_iters")}
    events, extras = [], {}
    first = int(state.iteration) == 0
    if first:  # match the initial controllers first, so that the linearization means something
        t0 = time.perf_counter()
        state, _, _ = _fit_policy(config, task, state, state.traj.ctrl, traj.X, k_init)
        times["policy"] += time.perf_counter() - t0

    ts = state.traj
    for m in range(M):
        X, U = jnp.asarray(traj.X[m]), jnp.asarray(traj.U[m])
        sample_cost = trajopt.record_samples(task, traj, m, conds[m], out, extras)
        ctrl_m = trajopt._index(ts.ctrl, m)
        if traj.diverged[m].any() or not np.all(np.isfinite(sample_cost)):
            events.append(f"cond{m}:diverged")
            ts = trajopt._reject(tcfg, ts, m)
            continue

        ts, dyn, cost, (bX, bU, count) = trajopt.local_model(tcfg, task, ts, m, X, U, cond_keys[m], times)
        t2 = time.perf_counter()
        lin = pol.linearize(config.policy, state.policy, task.observation, X)
        step_mult = ts.step_mult[m]
        if bool(ts.has_prev[m]):
            prev_dyn, prev_cost = trajopt._index(ts.prev_dyn, m), trajopt._index(ts.prev_cost, m)
            if config.step_rule == "policy":
                previous = lqr.estimate_cost(trajopt._index(state.pol_lin, m), prev_dyn, prev_cost)
                actual = lqr.estimate_cost(lin, dyn, cost)
            else:
                previous = lqr.estimate_cost(trajopt._index(ts.prev_ctrl, m), prev_dyn, prev_cost)
                actual = lqr.estimate_cost(ctrl_m, dyn, cost)
            predicted = lqr.estimate_cost(ctrl_m, prev_dyn, prev_cost)
            step_mult = lqr.step_multiplier(step_mult, previous, predicted, actual, tcfg.min_step_mult,
                                            tcfg.max_step_mult)
        upd = lqr.kl_constrained_update(cost, dyn, lin, ts.eta[m], tcfg.kl_step * step_mult * T)
        jax.block_until_ready(upd)
        times["traj"] += time.perf_counter() - t2
        if bool(upd.pd_failed):
            # Unlike lqr's, this reference is the policy's linearization, which can be badly
            # conditioned for an iteration; the condition falls back as for a rejected update.
            events.append(f"cond{m}:no_pd_t{int(upd.fail_t)}")
            ts = trajopt._reject(tcfg, ts, m)
            continue
        if not trajopt._finite(upd.ctrl) or not bool(upd.converged):
            events.append(f"cond{m}:{'kl_unmet' if trajopt._finite(upd.ctrl) else 'nonfinite_update'}")
            ts = trajopt._reject(tcfg, ts, m)
            continue
        ts = ts._replace(
            ctrl=trajopt._set(ts.ctrl, m, upd.ctrl), eta=ts.eta.at[m].set(upd.eta),
            step_mult=ts.step_mult.at[m].set(step_mult), has_prev=ts.has_prev.at[m].set(True),
            prev_ctrl=trajopt._set(ts.prev_ctrl, m, ctrl_m), prev_dyn=trajopt._set(ts.prev_dyn, m, dyn),
            prev_cost=trajopt._set(ts.prev_cost, m, cost), buf_X=ts.buf_X.at[m].set(bX),
            buf_U=ts.buf_U.at[m].set(bU), buf_count=ts.buf_count.at[m].set(count),
        )
        state = state._replace(pol_lin=trajopt._set(state.pol_lin, m, lin))
        out[f"cond{m}/kl"] = float(upd.kl)
        out[f"cond{m}/dual_iters"] = int(upd.iterations)
    state = state._replace(traj=ts)

    # S-step on every condition's samples toward its (new, or fallen-back) controller.
    t0 = time.perf_counter()
    ok = ~traj.diverged.any(axis=1)
    loss_before = loss_after = np.nan
    if ok.any():
        sel = np.flatnonzero(ok)
        ctrl = jax.tree.map(lambda a: a[sel], ts.ctrl)
        state, loss_before, loss_after = _fit_policy(config, task, state, ctrl, traj.X[sel], k_fit)
        if not np.isfinite(loss_after):
            events.append("policy:nonfinite_fit")
    times["policy"] += time.perf_counter() - t0

    state = state._replace(iteration=state.iteration + 1, samples=state.samples + M * N,
                           env_steps=state.env_steps + M * N * T)
    metrics = trajopt.summarize(ts, out, extras, events, times)
    metrics.update({"policy/loss_before": loss_before, "policy/loss_after": loss_after})
    return state, metrics


def evaluate(config: MDGPSConfig, task: Task, state: MDGPSState, sampler: Sampler) -> dict:
    """The policy's mean action rolled out on the training and the test conditions.

    Returns policy/train_metric, policy/test_metric (means over conditions), per-condition
    policy/train{m} and policy/test{m}, and policy extras (e.g. policy/train_inserted). The
    noise key is fixed by the iteration, so evaluation never touches the training's keys.
    """
    if config.eval_rollouts == 0:
        return {}
    out = {}
    key = jax.random.fold_in(jax.random.PRNGKey(7), int(state.iteration))
    net = network_policy(config, state, task, noise_scale=0.0)
    for split in ("train", "test"):
        conds = task.conditions(split)
        if not conds:
            continue
        traj = sampler.sample(task, net, conds, config.eval_rollouts, key)
        values, extras = [], {}
        for m, c in enumerate(conds):
            value = trajopt._nanmean(task.metric(traj.X[m], traj.U[m], c))
            out[f"policy/{split}{m}"] = value
            values.append(value)
            for name, v in task.metric_extras(traj.X[m], traj.U[m], c).items():
                extras.setdefault(name, []).append(float(np.mean(v)))
        out[f"policy/{split}_metric"] = trajopt._nanmean(values)
        for name, v in extras.items():
            out[f"policy/{split}_{name}"] = float(np.mean(v))
    return out


def columns(task: Task) -> list[str]:
    """metrics.csv columns of this algorithm beyond the lqr algorithm's."""
    cols = ["policy/train_metric", "policy/test_metric", "policy/loss_before", "policy/loss_after", "time/policy_s",
            "time/eval_s"]
    for split in ("train", "test"):
        cols += [f"policy/{split}_{name}" for name in task.extra_metric_names]
        cols += [f"policy/{split}{m}" for m in range(len(task.conditions(split)))]
    return cols
