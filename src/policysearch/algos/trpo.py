"""`trpo`: trust-region policy optimization (Schulman et al. 2015; docs/maths.md sec. 4).

A Gaussian MLP policy pi_theta(u | o) = N(mu_theta(o), diag(exp(log_std))^2) with a
state-independent log std, improved each iteration by

    max_theta L(theta)  s.t.  mean_s KL(pi_old(.|s) || pi_theta(.|s)) <= max_kl,

solved as the paper does: the natural-gradient direction s = A^-1 g by conjugate gradient
on Fisher-vector products of the mean KL, the step to the bound's edge, and a backtracking
line search that accepts only a step that improves L within the bound (`policysearch.trpo`).

Two estimators of L (`--trpo.rollouts`):
- `single`: `samples` trajectories of the policy; L = mean over their steps of
  pi_theta / pi_old * A, with A from GAE on a value function fitted to the returns
  (current practice, which paper 1's single path predates);
- `vine` (paper 1, sec. 5.2): `samples` trunk trajectories, a rollout set of `vine_states`
  of their states, `vine_actions` actions per state drawn from pi_old, and from each a branch
  rollout of `vine_horizon` steps from the exact saved simulator state, the K branches of a
  state sharing their action noise after the first step (common random numbers). Q is each
  branch's discounted return; L is the self-normalized importance-sampled mean over the K
  actions (`trpo.vine_surrogate`). Every branch's steps count as environment steps.

Rewards are the task's (Gymnasium tasks) or minus its cost (the task suite). Observations
are whitened by the running statistics of every batch so far; a new whitening changes the
networks' first layers so that the policy stays the same function (`policy.rewhiten_to`).
"""

from __future__ import annotations

import functools
import time
from typing import NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax
import scipy.signal
from jax.flatten_util import ravel_pytree

from policysearch import costs, trpo
from policysearch import policy as pol
from policysearch.algos import AlgorithmError, Curve
from policysearch.arrays import all_finite, nanmean
from policysearch.guided import NetworkPolicy, observation_fn
from policysearch.config import TRPOConfig as Config
from policysearch.errors import InputError
from policysearch.sampler import Sampler, Trajectories, episode_metric, unit_noise
from policysearch.tasks.gym_adapter import GymTask

NEEDS = ("reward", "model")
X_AXIS = ("env_steps", "environment steps (branches included)")
EVAL_SPLITS = ("train", "test")  # one policy for every condition
STD_FLOOR = 1e-2  # the smallest whitening std of an observation coordinate


class Error(AlgorithmError):
    """trpo cannot go on."""


class State(NamedTuple):
    """The run's state (a pytree of arrays; the checkpoint)."""

    iteration: jax.Array  # [] int
    key: jax.Array  # [2] uint32
    samples: jax.Array  # [] int, trajectories of the policy (vine: trunks; branches are not counted)
    env_steps: jax.Array  # [] int, every simulated step, branches included
    policy: pol.PolicyParams  # its std is exp(log_std)
    value: pol.PolicyParams  # the value function V(o) (an MLP with one output; std unused)
    vf_opt: tuple  # Adam's state for value.net
    obs_count: jax.Array  # [] float, observations in the running statistics
    obs_mean: jax.Array  # [dO]
    obs_var: jax.Array  # [dO]
    ret_count: jax.Array  # [] float, steps in the running statistics of the discounted return
    ret_mean: jax.Array  # [] its mean
    ret_var: jax.Array  # [] its variance (rewards are divided by its square root)


class Batch(NamedTuple):
    """Single path: the iteration's trajectories (rows: one rollout each) and their conditions."""

    trunks: Trajectories
    conds: tuple


class VineBatch(NamedTuple):
    trunks: Trajectories
    conds: tuple  # the trunks' conditions
    obs: np.ndarray  # [S, dO] the rollout set's observations
    actions: np.ndarray  # [S, K, dU] the actions tried at each
    q: np.ndarray  # [S, K] the branches' discounted returns over their H steps (nan: diverged)
    end_obs: np.ndarray  # [S, K, dO] each branch's last observation
    end_alive: np.ndarray  # [S, K] bool: the branch ran all H steps (not terminated)
    branch_steps: int  # simulated steps of all branches


def check(config: Config, task) -> None:
    """Settings that do not fit the task: one line (InputError)."""
    if config.rollouts == "vine" and config.vine_horizon > task.T - 1:
        raise InputError(f"trpo.vine_horizon={config.vine_horizon} needs more steps than {task.id}'s horizon allows "
                         f"(T={task.T}: a branch starts at step >= 1, so vine_horizon must be <= {task.T - 1})")


def _orthogonal(net, key: jax.Array, out_gain: float):
    """The MLP with orthogonal weights (gain sqrt 2 on the hidden layers, out_gain on the last)
    and zero biases: Stable-Baselines3's initialization of its actor and critic."""
    layers = list(net.layers)
    keys = jax.random.split(key, len(layers))
    for i, (layer, k) in enumerate(zip(layers, keys)):
        gain = out_gain if i == len(layers) - 1 else float(np.sqrt(2.0))
        w = jax.nn.initializers.orthogonal(gain)(k, layer.weight.shape, layer.weight.dtype)
        net = eqx.tree_at(lambda n, i=i: (n.layers[i].weight, n.layers[i].bias), net, (w, jnp.zeros_like(layer.bias)))
    return net


def init(config: Config, task, key: jax.Array) -> State:
    check(config, task)
    k_pol, k_val, key = jax.random.split(jnp.asarray(key, jnp.uint32), 3)
    net = config.network()
    params = pol.init(net, task.dO, task.dU, k_pol, float(np.exp(config.init_log_std)))
    value = pol.init(net, task.dO, 1, k_val, 1.0)
    if config.init_weights == "orthogonal":
        k_po, k_vo = jax.random.split(k_pol)
        params = params._replace(net=_orthogonal(params.net, k_po, config.init_out_scale))
        value = value._replace(net=_orthogonal(value.net, k_vo, 1.0))
    else:
        last = params.net.layers[-1]
        params = params._replace(net=eqx.tree_at(lambda n: (n.layers[-1].weight, n.layers[-1].bias), params.net,
                                                 (last.weight * config.init_out_scale, jnp.zeros_like(last.bias))))
    vf_opt = optax.adam(config.vf_lr).init(value.net)
    return State(jnp.asarray(0), key, jnp.asarray(0), jnp.asarray(0), params, value, vf_opt,
                 jnp.asarray(0.0), jnp.zeros(task.dO), jnp.ones(task.dO), jnp.asarray(0.0), jnp.asarray(0.0),
                 jnp.asarray(1.0))


def policy(config: Config, state: State, task) -> NetworkPolicy:
    """The sampler policy: the network's mean plus its noise."""
    return NetworkPolicy(config.network(), state.policy, task, host=True)


def eval_policy(config: Config, state: State, task, noise: bool = False) -> NetworkPolicy:
    return NetworkPolicy(config.network(), state.policy, task, noise_scale=1.0 if noise else 0.0, host=True)


# ----------------------------------------------------------------------------- collection


def _conditions(task, first: int, count: int) -> list:
    """count initial conditions numbered from first: reset seeds for Gymnasium tasks (a fresh
    one for every trajectory of the run), the training conditions in turn for the task suite."""
    if isinstance(task, GymTask):  # a Gymnasium task: its conditions are reset seeds
        return [task.condition(first + j) for j in range(count)]
    conds = task.train_conditions
    return [conds[(first + j) % len(conds)] for j in range(count)]


def _concat(parts: list[Trajectories]) -> Trajectories:
    """Trajectories stacked along the condition axis (every part with n = 1)."""
    if len(parts) == 1:
        return parts[0]
    cat = lambda name: None if getattr(parts[0], name) is None else np.concatenate(  # noqa: E731
        [getattr(p, name) for p in parts])
    return Trajectories(*(cat(f) for f in Trajectories._fields))


MAX_ROUND = 128  # the most trajectories one round runs in lockstep


def _trajectories(config: Config, task, state: State, sampler: Sampler, key, record: bool):
    """Rounds of trajectories in lockstep: `samples` in the first; with `iteration_steps` set,
    more until the iteration holds exactly that many steps, each later round running as many as
    reach it at the mean length so far (at least `samples`, at most MAX_ROUND), so that short
    episodes (a falling hopper) keep the batch full rather than running many rounds of a few live
    rollouts. Every round stops when the steps are reached (the sampler's budget), cutting the
    rollouts still running. Returns (trajectories [B, 1, T, ...], their conditions)."""
    parts, conds, steps, r = [], [], 0, 0
    first = int(state.samples)  # trajectories so far: every one gets its own reset seed
    net = policy(config, state, task)
    count, goal = config.samples, config.iteration_steps
    while r == 0 or steps < goal:
        if r > 0:
            mean_length = max(steps / len(conds), 1.0)
            count = int(np.clip(np.ceil((goal - steps) / mean_length), config.samples,
                                max(MAX_ROUND, config.samples)))
        c = _conditions(task, first + len(conds), count)
        traj = sampler.sample(task, net, c, 1, jax.random.fold_in(key, r), record=record,
                              budget=goal - steps if goal else None)
        parts.append(traj)
        conds += c
        steps += int(traj.valid.sum())
        r += 1
    return _concat(parts), tuple(conds)


def collect(config: Config, task, state: State, sampler: Sampler, key: jax.Array):
    """Single path: trajectories of the policy in rounds until `iteration_steps` (`_trajectories`). Vine:
    the trunks (the same), the rollout set and its branch rollouts, all branches in one batch."""
    k_trunk, k_set, k_act, k_branch = jax.random.split(key, 4)
    if config.rollouts == "single":
        return Batch(*_trajectories(config, task, state, sampler, k_trunk, record=False))
    trunks, conds = _trajectories(config, task, state, sampler, k_trunk, record=True)
    S, K, H = config.vine_states, config.vine_actions, config.vine_horizon
    # the rollout set: valid steps from which a branch of H steps fits in the horizon
    usable = trunks.valid[:, 0].copy() & ~trunks.diverged[:, :1]
    usable[:, task.T - H:] = False
    usable[:, 0] = False  # step 0 is the reset state, shared by every trunk of a condition
    rows, steps = np.nonzero(usable)
    if rows.size == 0:
        rows, steps = np.zeros(S, int), np.zeros(S, int)  # nothing usable: branch from the starts
    rng = np.random.default_rng(np.asarray(k_set, np.uint32))
    pick = rng.integers(0, rows.size, S)
    rows, steps = rows[pick], steps[pick]
    X0 = trunks.X[rows, 0, steps]  # [S, dX]
    net = policy(config, state, task)
    first = net.mean(X0)[:, None] + np.asarray(state.policy.std) * unit_noise(k_act, (S, K, task.dU))
    noise = np.repeat(unit_noise(k_branch, (S, 1, H, task.dU)), K, axis=1)  # common random numbers
    noise[:, :, 0] = 0.0
    branch = sampler.sample(task, _Branch(net, first), [conds[r] for r in rows], K, None,
                            start=np.repeat(trunks.physics[rows, 0, steps][:, None], K, axis=1), horizon=H,
                            noise=noise)
    rewards = _rewards(task, [conds[r] for r in rows], branch, steps)  # [S, K, H]
    live = branch.valid & ~branch.diverged[..., None]
    q = np.sum(np.where(live, rewards, 0.0) * config.gamma ** np.arange(H), axis=-1)
    q = np.where(branch.diverged, np.nan, q)
    observe = observation_fn(task)
    last = np.maximum(branch.valid.sum(-1) - 1, 0)  # [S, K] index of each branch's last valid step
    end_x = np.take_along_axis(branch.X, last[..., None, None], axis=2)[:, :, 0]
    end_alive = branch.valid[..., -1] & ~branch.done & ~branch.diverged
    return VineBatch(trunks, conds, np.asarray(observe(jnp.asarray(X0))), first, q,
                     np.asarray(observe(jnp.asarray(end_x))), end_alive, int(branch.valid.sum()))


class _Branch:
    """A branch rollout's policy: the given first actions [S, K, dU], then the network."""

    def __init__(self, net: NetworkPolicy, first: np.ndarray):
        self._net, self._first, self._k = net, first, 0

    def __call__(self, t, x, noise):
        self._k += 1
        return self._first if self._k == 1 else self._net(t, x, noise)


def _rewards(task, conds, traj: Trajectories, t0=None) -> np.ndarray:
    """Per-step rewards [M, N, H]: Gymnasium's, or minus the task's cost at times t0 [M] + k."""
    if traj.rewards is not None:
        return np.asarray(traj.rewards)
    M = traj.X.shape[0]
    t0 = np.zeros(M, int) if t0 is None else np.asarray(t0)
    per_row = jax.vmap(lambda X, U, g, t: costs.evaluate(task.cost, X, U, g, t))
    return -np.asarray(per_row(jnp.asarray(traj.X), jnp.asarray(traj.U), jnp.asarray(task.condition_goals(conds)),
                               jnp.asarray(t0)))


# ----------------------------------------------------------------------------- the update


def _flat(params: pol.PolicyParams):
    return ravel_pytree((params.net, jnp.log(params.std)))


@functools.partial(jax.jit, static_argnames=("net", "cg_iters", "backtracks", "vine"))
def _policy_step(net, params: pol.PolicyParams, obs, actions, signal, weight, max_kl, cg_iters, damping, backtracks,
                 backtrack_ratio,
                 vine: bool):
    """One trust-region step. Single path: obs [n, dO], actions [n, dU], signal = advantages
    [n], weight [n] (0: padding). Vine: obs [S, dO], actions [S, K, dU], signal = Q [S, K],
    weight [S]. Returns (params, stats)."""
    theta0, unravel = _flat(params)
    w = weight / jnp.maximum(jnp.sum(weight), 1e-12)

    def dist(theta):
        mnet, log_std = unravel(theta)
        return pol.mean(net, params._replace(net=mnet), obs), log_std

    m0, s0 = dist(theta0)
    m0, s0 = jax.lax.stop_gradient(m0), jax.lax.stop_gradient(s0)
    if vine:
        logp0 = trpo.gaussian_logp(m0[:, None], s0, actions)

        def surrogate(theta):
            m, s = dist(theta)
            per_state = jax.vmap(lambda a, b, c: trpo.vine_surrogate(a[None], b[None], c[None]))(
                trpo.gaussian_logp(m[:, None], s, actions), logp0, signal)
            return jnp.sum(w * per_state)
    else:
        logp0 = trpo.gaussian_logp(m0, s0, actions)

        def surrogate(theta):
            m, s = dist(theta)
            return jnp.sum(w * jnp.exp(trpo.gaussian_logp(m, s, actions) - logp0) * signal)

    def kl_fn(theta):
        m, s = dist(theta)
        return jnp.sum(w * trpo.gaussian_kl(m0, s0, m, s))

    g = jax.grad(surrogate)(theta0)
    fvp = trpo.fisher_vector_product(kl_fn, theta0, damping)
    direction = trpo.conjugate_gradient(fvp, g, cg_iters)
    step = trpo.max_step(direction, fvp(direction), max_kl)
    finite = jnp.all(jnp.isfinite(step)) & jnp.all(jnp.isfinite(g))
    step = jnp.where(finite, step, 0.0)
    res = trpo.line_search(surrogate, kl_fn, theta0, step, max_kl, backtracks, backtrack_ratio)
    mnet, log_std = unravel(res.theta)
    new = params._replace(net=mnet, std=jnp.exp(log_std))
    stats = {"kl": res.kl, "line_search_ok": res.accepted.astype(jnp.float64), "step_fraction": res.fraction,
             "surrogate_gain": res.improvement, "grad_norm": jnp.linalg.norm(g), "finite": finite,
             "entropy": trpo.gaussian_entropy(log_std)}
    return new, stats


@functools.partial(jax.jit, static_argnames=("net", "steps", "batch", "lr"))
def _value_fit(net, value: pol.PolicyParams, opt_state, obs, target, weight, key, steps, batch, lr):
    """`steps` Adam steps on minibatches (drawn by weight) of the squared error to target.
    obs [n, dO], target [n], weight [n]. Returns (value, opt_state, loss before, loss after)."""
    opt = optax.adam(lr)
    p = weight / jnp.maximum(jnp.sum(weight), 1e-12)

    def loss(vnet, idx=None):
        o, y, ww = (obs, target, p) if idx is None else (obs[idx], target[idx], jnp.full(idx.shape, 1.0 / idx.size))
        v = pol.mean(net, value._replace(net=vnet), o)[..., 0]
        return jnp.sum(ww * (v - y) ** 2)

    def body(carry, k):
        vnet, st = carry
        idx = jax.random.choice(k, obs.shape[0], (batch,), p=p)
        grads = jax.grad(loss)(vnet, idx)
        updates, st = opt.update(grads, st, vnet)
        return (optax.apply_updates(vnet, updates), st), None

    before = loss(value.net)
    (vnet, opt_state), _ = jax.lax.scan(body, (value.net, opt_state), jax.random.split(key, steps))
    return value._replace(net=vnet), opt_state, before, loss(vnet)


@functools.partial(jax.jit, static_argnames=("net",))
def _values(net, value: pol.PolicyParams, obs):
    return pol.mean(net, value, obs)[..., 0]


def _merge_stats(count, mean, var, obs: np.ndarray):
    """Running mean and variance with a batch obs [n, dO] (Chan et al.'s parallel update)."""
    n = obs.shape[0]
    if n == 0:
        return count, mean, var
    bm, bv = obs.mean(0), obs.var(0)
    total = count + n
    delta = bm - mean
    new_mean = mean + delta * n / total
    new_var = (var * count + bv * n + delta**2 * count * n / total) / total
    return total, new_mean, new_var


def discounted_sums(rewards: np.ndarray, gamma: float) -> np.ndarray:
    """R_k = sum_{j <= k} gamma^(k - j) r_j along each row of rewards [B, H] (the running
    discounted return from the episode's start, whose spread scales the rewards)."""
    return scipy.signal.lfilter([1.0], [1.0, -gamma], np.asarray(rewards, np.float64), axis=-1)


def _episode_stats(rewards: np.ndarray, valid: np.ndarray, keep: np.ndarray) -> tuple[float, float, float]:
    """Mean and std of the undiscounted returns and the mean length of the rollouts kept [B]."""
    ret = np.sum(np.where(valid, rewards, 0.0), -1)[keep]
    length = valid.sum(-1)[keep]
    if ret.size == 0:
        return float("nan"), float("nan"), float("nan")
    return float(ret.mean()), float(ret.std()), float(length.mean())


def _bucket(n: int) -> int:
    """The smallest power of two >= max(n, 1): sizes rounded so that a run compiles few shapes."""
    return 1 << max(0, (max(n, 1) - 1).bit_length())


def _pad_to(a: np.ndarray, n: int) -> np.ndarray:
    """a [m, ...] followed by zeros to n rows."""
    return np.concatenate([a, np.zeros((n - a.shape[0],) + a.shape[1:], a.dtype)])


def step(config: Config, task, state: State, batch) -> tuple[State, dict]:
    """One trust-region iteration from collect's batch. Returns (state, metrics)."""
    t0 = time.perf_counter()
    net = config.network()
    observe = observation_fn(task)
    traj, conds = batch.trunks, list(batch.conds)
    M = traj.X.shape[0]
    keep = ~traj.diverged[:, 0]  # [B]: diverged rollouts are dropped
    valid = traj.valid[:, 0] & keep[:, None]  # [B, H]
    obs = np.asarray(observe(jnp.asarray(traj.X[:, 0])))  # [B, H, dO]
    rewards = _rewards(task, conds, traj)[:, 0]  # [B, H]
    terminated = np.asarray(traj.done[:, 0]) if traj.done is not None else np.zeros(len(keep), bool)
    events = [f"trpo:diverged_rollouts={int((~keep).sum())}"] if not keep.all() else []
    count, mean, var, params, value = _whiten(config, state, obs[valid])
    r_count, r_mean, r_var, scale = _reward_scale(config, state, rewards, valid)
    key, k_vf = jax.random.split(state.key)
    metrics: dict = {}

    # the valid steps, flattened and padded with weight 0 to a power of two (few compiled shapes)
    rows, cols = np.nonzero(valid)
    n_valid = rows.size
    size = _bucket(n_valid)
    pad = lambda a: _pad_to(a, size)  # noqa: E731
    flat_obs = jnp.asarray(pad(obs[rows, cols]))
    w = jnp.asarray(pad(np.ones(n_valid)))
    adv, ret = _advantages(config, net, value, observe, traj, rewards * scale, valid, terminated, flat_obs,
                           rows, cols)
    if config.rollouts == "vine":
        new, stats = _vine_step(config, net, params, value, batch, scale, events)
        metrics["branch_steps"] = int(batch.branch_steps)
    else:
        a = adv[rows, cols]
        if n_valid > 1:
            a = (a - a.mean()) / max(float(a.std()), 1e-8)
        new, stats = _policy_step(net, params, flat_obs, jnp.asarray(pad(traj.U[rows, 0, cols])), jnp.asarray(pad(a)),
                                  w, config.max_kl, config.cg_iters, config.cg_damping, config.backtracks,
                                  config.backtrack_ratio, False)
    # the value function, on the trajectories' GAE targets (after the policy step, which used the old one)
    metrics["value_loss"] = float("nan")
    if config.vf_epochs > 0 and n_valid > 0:
        vf_steps = config.vf_epochs * max(1, -(-size // config.vf_batch))  # epochs over the padded batch
        fitted, vf_opt, _, after = _value_fit(net, value, state.vf_opt, flat_obs, jnp.asarray(pad(ret[rows, cols])),
                                              w, k_vf, vf_steps, config.vf_batch, config.vf_lr)
        if bool(all_finite(fitted)) and np.isfinite(float(after)):
            value, metrics["value_loss"] = fitted, float(after)
            state = state._replace(vf_opt=vf_opt)
        else:
            events.append("trpo:nonfinite_value_fit")

    stats = {k: float(v) for k, v in stats.items()}
    if not stats.pop("finite") or not bool(all_finite(new)):
        events.append("trpo:nonfinite_step")
        new = params
        stats.update(kl=0.0, line_search_ok=0.0, step_fraction=0.0, surrogate_gain=0.0)
    steps_now = int(traj.valid.sum()) + metrics.get("branch_steps", 0)
    metrics.update({
        **_episodes(task, traj, conds, rewards, keep, terminated, events), **stats,
        "env_steps_iteration": steps_now, "events": ";".join(events), "time/update_s": time.perf_counter() - t0,
    })
    state = state._replace(iteration=state.iteration + 1, key=key, samples=state.samples + M,
                           env_steps=state.env_steps + steps_now, policy=new, value=value,
                           obs_count=jnp.asarray(count), obs_mean=jnp.asarray(mean), obs_var=jnp.asarray(var),
                           ret_count=jnp.asarray(r_count), ret_mean=jnp.asarray(r_mean), ret_var=jnp.asarray(r_var))
    return state, metrics


def _whiten(config: Config, state: State, obs: np.ndarray):
    """The running observation statistics merged with this batch's valid observations obs [n, dO],
    and the policy and value function re-expressed under them (the same functions).
    Returns (count, mean [dO], var [dO], policy, value)."""
    count, mean, var = _merge_stats(float(state.obs_count), np.asarray(state.obs_mean), np.asarray(state.obs_var),
                                    obs)
    params, value = state.policy, state.value
    if config.normalize_obs and count > 0:
        m1, s1 = jnp.asarray(mean), jnp.asarray(np.maximum(np.sqrt(var), STD_FLOOR))
        params, value = pol.rewhiten_to(params, m1, s1), pol.rewhiten_to(value, m1, s1)
    return count, mean, var, params, value


def _reward_scale(config: Config, state: State, rewards: np.ndarray, valid: np.ndarray):
    """The running statistics of the discounted return merged with this batch's (rewards, valid
    [B, H]), and the factor the value function's rewards are scaled by: 1 / their running std
    (1 with normalize_reward off). Returns (count, mean, var, scale)."""
    r_count, r_mean, r_var = float(state.ret_count), float(state.ret_mean), float(state.ret_var)
    if not config.normalize_reward:
        return r_count, r_mean, r_var, 1.0
    sums = discounted_sums(np.where(valid, rewards, 0.0), config.gamma)[valid]
    r_count, r_mean, r_var = _merge_stats(r_count, np.asarray([r_mean]), np.asarray([r_var]),
                                          sums[np.isfinite(sums)][:, None])  # a NaN reward is skipped
    return r_count, float(r_mean[0]), float(r_var[0]), 1.0 / np.sqrt(float(r_var[0]) + 1e-8)


def _advantages(config: Config, net, value, observe, traj: Trajectories, rewards, valid, terminated, flat_obs,
                rows, cols) -> tuple[np.ndarray, np.ndarray]:
    """GAE's advantages and returns [B, H] of the trunks' (scaled) rewards [B, H], with the value
    function at their valid steps (flat_obs, at (rows, cols)) and, where the sampler observed it,
    at the state after each rollout's last action (a cut rollout is bootstrapped from it)."""
    B, H = valid.shape
    v = np.zeros((B, H))
    v[rows, cols] = np.asarray(_values(net, value, flat_obs))[:rows.size]
    end_v = None
    if traj.final is not None:
        final_obs = np.asarray(observe(jnp.asarray(traj.final[:, 0])))
        end_v = np.asarray(_values(net, value, jnp.asarray(_pad_to(final_obs, _bucket(B)))))[:B]
        end_v = np.where(np.isfinite(end_v), end_v, 0.0)
    Bp = _bucket(B)  # rows padded too, for GAE's compiled scan
    grow = lambda a: jnp.asarray(_pad_to(a, Bp))  # noqa: E731
    adv, ret = trpo.gae(grow(rewards), grow(v), grow(valid), grow(terminated), config.gamma, config.gae_lambda,
                        None if end_v is None else grow(end_v))
    return np.asarray(adv)[:B], np.asarray(ret)[:B]


def _vine_step(config: Config, net, params, value, batch, scale: float, events: list):
    """The policy step on the vine's branches: Q of each branch is its H (scaled) rewards, then
    the value function at its last state (0 after a termination), so that a branch sees past its
    own horizon. A state with a non-finite Q is left out (and counted in events)."""
    tail = np.asarray(_values(net, value, jnp.asarray(batch.end_obs)))
    q = np.asarray(batch.q) * scale + config.gamma ** config.vine_horizon * np.where(batch.end_alive, tail, 0.0)
    ok_states = np.all(np.isfinite(q), -1)
    if not ok_states.all():
        events.append(f"trpo:diverged_branches={int((~ok_states).sum())}")
    q = np.where(ok_states[:, None], q, 0.0)
    return _policy_step(net, params, jnp.asarray(batch.obs), jnp.asarray(batch.actions), jnp.asarray(q),
                        jnp.asarray(ok_states, float), config.max_kl, config.cg_iters, config.cg_damping,
                        config.backtracks, config.backtrack_ratio, True)


def _episodes(task, traj: Trajectories, conds, rewards, keep, terminated, events: list) -> dict:
    """The reported returns and metric: of whole episodes (terminated or run to the horizon), not
    of those cut by iteration_steps (all kept rollouts if every one was cut)."""
    whole = keep & (terminated | (traj.valid[:, 0].sum(-1) == traj.valid.shape[-1]))
    report = whole if whole.any() else keep
    if not whole.any() and keep.any():  # iteration_steps is shorter than an episode at `samples` in lockstep
        events.append("trpo:every_rollout_cut")
    ret_mean, ret_std, length = _episode_stats(rewards, traj.valid[:, 0], report)
    metric = ret_mean
    if not isinstance(task, GymTask):  # the task suite: its own metric
        per = [task.metric(traj.X[m], traj.U[m], c) for m, c in enumerate(conds) if report[m]]
        metric = nanmean(np.concatenate(per)) if per else float("nan")
    return {"metric": metric, "return_mean": ret_mean, "return_std": ret_std, "episode_length": length}


def evaluate(config: Config, task, state: State, sampler: Sampler) -> dict:
    """The policy's mean action on the training and the test conditions: policy/{split}_metric."""
    it = int(state.iteration)  # iterations completed, this one included
    if config.eval_rollouts == 0 or (it != 1 and it % config.eval_every):
        return {}
    out = {}
    key = jax.random.fold_in(jax.random.PRNGKey(7), int(state.iteration))
    mean_policy = eval_policy(config, state, task)
    for split in EVAL_SPLITS:
        conds = list(task.conditions(split))
        if not conds:
            continue
        traj = sampler.sample(task, mean_policy, conds, config.eval_rollouts, key)
        values = [nanmean(episode_metric(task, traj, m, c)) for m, c in enumerate(conds)]
        out[f"policy/{split}_metric"] = nanmean(values)
    return out


def columns(config: Config, task) -> list[str]:
    cols = ["metric", "return_mean", "return_std", "episode_length", "kl", "entropy", "line_search_ok",
            "step_fraction", "surrogate_gain", "grad_norm", "value_loss", "env_steps_iteration"]
    if config.rollouts == "vine":
        cols.append("branch_steps")
    return cols + ["policy/train_metric", "policy/test_metric", "events", "time/update_s"]


def headline(config: Config, task) -> list[tuple[str, str]]:
    return [("return", "return_mean"), ("metric", "metric"), ("mean action", "policy/train_metric"), ("kl", "kl"),
            ("ls", "line_search_ok")]


def curves(config: Config, task) -> list[Curve]:
    return [Curve("return_mean", "return of the sampled trajectories", "return"),
            Curve("policy/train_metric", "the mean action, training conditions", "metric"),
            Curve("policy/test_metric", "the mean action, test conditions", "metric", "dashed"),
            Curve("kl", "mean KL of the step", "trust region", "thin")]


def memory_bytes(config: Config, task) -> int:
    """An iteration's arrays: the trajectories (and branches) with their physics states, and the
    policy and value networks with the step's vectors (gradient, conjugate-gradient
    directions, Adam's moments: about ten copies of their parameters)."""
    per_step = 8 * (2 * task.dX + 2 * task.dU + 64)
    steps = config.samples * task.T + config.iteration_steps
    if config.rollouts == "vine":
        steps += config.vine_states * config.vine_actions * config.vine_horizon
    nets = pol.mlp_params(task.dO, config.width, config.depth, task.dU) + pol.mlp_params(task.dO, config.width,
                                                                                           config.depth, 1)
    return int(steps * per_step * 4 + 8 * 10 * nets)
