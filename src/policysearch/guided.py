"""What the guided policy search algorithms share: one network policy for every condition,
trained by supervised learning on the linear-Gaussian controllers' samples
(docs/maths.md sec. 3). `mdgps` (mirror descent) and `gps` (Levine & Abbeel 2014,
Algorithm 1) call these; neither calls the other.

- `NetworkPolicy`: the network as a sampler policy (mean action plus scaled noise);
- `fit_policy`: the supervised fit toward the controllers at the sampled states, with per
  condition-and-step weights (mdgps: 1; gps: the multipliers lambda_{i,t});
- `linearize_all`: the policy as one linear-Gaussian controller per condition;
- `policy_kl`: E_x KL(pi_theta(u|o(x)) || p_i(u|x)) at the sampled states, per condition and step;
- `keep_finite_fit`: accept a fit only when it is finite (else keep the last good network);
- `SampleBuffer`, `init_buffer`, `with_buffer`, `push_buffer`: the earlier iterations' samples
  that the fit may also use (`policy_buffer` of `mdgps` and `gps`);
- `memory_bytes`: their iteration's peak memory estimate;
- `evaluate`, `policy_columns`, `policy_headline`, `policy_curves`: the network alone on the
  training and the test conditions, as metrics, columns and curves.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from policysearch import local_lqr
from policysearch import policy as pol
from policysearch.algos import Curve
from policysearch.arrays import all_finite, nanmean
from policysearch.lingauss import LinearGaussian
from policysearch.sampler import Sampler


def observation_fn(task):
    """x -> o: the task suite's `observation`, the identity for Gymnasium tasks (whose sampler
    state is the observation)."""
    return getattr(task, "observation", None) or (lambda x: x)


class NetworkPolicy:
    """The network as a sampler policy: u = mu(o(x)) + noise_scale * sigma * noise, one
    network for every condition (`guided` algorithms and `trpo`)."""

    kind = "network"  # what `eval` reports it measured

    def __init__(self, config: pol.PolicyConfig, params: pol.PolicyParams, task, noise_scale: float = 1.0,
                 host: bool = False):
        """host: evaluate the network in NumPy (`policy.host_mean`) rather than by a jitted
        call, faster for a few rollouts per call (trpo)."""
        self._config, self._params, self._observe = config, params, observation_fn(task)
        self._std = np.asarray(params.std) * noise_scale
        self._host = pol.host_mean(config, params) if host else None
        self.rowwise = host  # the sampler may pass only the running rows (the jitted call keeps the whole batch)

    def parameters(self) -> dict[str, np.ndarray]:
        """The network's arrays and its whitening, by path (`eval` checks them for NaN)."""
        leaves = jax.tree_util.tree_leaves_with_path(self._params)
        return {jax.tree_util.keystr(path).lstrip("."): np.asarray(a) for path, a in leaves}

    def mean(self, x) -> np.ndarray:
        """mu(o(x)) for states x [..., dX]. NumPy in and out: the jitted call converts its
        arguments itself, faster than a device_put per step (docs/design.md, "trpo")."""
        if self._host is not None:
            return self._host(np.asarray(self._observe(x)))
        return np.asarray(_policy_mean(self._config, self._params, self._observe(x)))

    def __call__(self, t, x, noise):
        return self.mean(x) + self._std * noise


_policy_mean = jax.jit(pol.mean, static_argnums=0)


@functools.partial(jax.jit, static_argnames=("config", "observe"))
def fit_policy(config: pol.PolicyConfig, observe, params, opt_state, ctrl: LinearGaussian, X, use, key,
               weight=None, entropy_penalty=0.0):
    """The supervised fit on samples X [M, N, T, dX] toward the controllers ctrl [M, T, ...]:
    min sum_{i,t,n} w_{i,t} (mu(o_{itn}) - mu_{itn})^T P_{it} (mu(o_{itn}) - mu_{itn}), then
    sigma^2 = (1 - entropy_penalty) / diag(weighted mean of P). That is KL(pi || p_i) weighted
    by w, with the policy's entropy penalized by entropy_penalty (in [0, 1)) per unit weight.
    With config.weighting "uniform" every point's P in the regression is the precisions' mean
    (tr P / dU) I; sigma is still set from the P themselves.

    Conditions with use [M] False (or rollouts with use [M, N] False, or steps with use
    [M, N, T] False) are left out; weight [M, T] (None: all 1) is normalized to mean 1 over the
    points used. With config.augment > 0 the points are the samples and their perturbed copies
    (`augment_states`), each labelled by the controller at its own state. Returns (params,
    opt_state, loss before, loss after), the losses over all those points.
    """
    M, N, T, _ = X.shape
    use = jnp.asarray(use).reshape(jnp.shape(use) + (1,) * (3 - jnp.ndim(use)))
    use = jnp.broadcast_to(use, (M, N, T))  # [M, N, T]
    if config.augment:
        key, k_aug = jax.random.split(key)
        X, use = augment_states(X, use, config.augment, config.augment_std, k_aug, observed_dims(observe, X[0, 0]))
        N = X.shape[1]
    mu, P = jax.vmap(pol.controller_targets)(ctrl, X)  # [M, N, T, dU], [M, T, dU, dU]
    dU = mu.shape[-1]
    prec = jnp.broadcast_to(P[:, None], (M, N) + P.shape[1:]).reshape(-1, dU, dU)
    obs = observe(X).reshape(M * N * T, -1)
    w = jnp.ones((M, T), X.dtype) if weight is None else jnp.asarray(weight, X.dtype)
    w = jnp.broadcast_to(w[:, None, :], (M, N, T)) * use.astype(X.dtype)
    mean_used = jnp.sum(w) / jnp.maximum(jnp.sum(w > 0), 1)
    w = w / jnp.maximum(mean_used, 1e-300)
    w = w.reshape(-1)
    params = pol.rewhiten(params, obs, weights=w)  # the same function, whitened for the new data
    fit_prec = prec
    if config.weighting == "uniform":  # every point weighs the precisions' mean, (tr P / dU) I
        p = w / jnp.sum(w)
        scale = jnp.einsum("n,nuu->", p, prec) / dU
        fit_prec = jnp.broadcast_to(scale * jnp.eye(dU, dtype=prec.dtype), prec.shape)
    params, opt_state, before, after = pol.fit(config, params, opt_state, obs, mu.reshape(-1, dU), fit_prec, w, key)
    if config.weighting == "uniform":  # the noise from the precisions themselves, as pol.fit sets it
        params = params._replace(std=jnp.sqrt(1.0 / jnp.diagonal(jnp.einsum("n,nuv->uv", p, prec))))
    return params._replace(std=params.std * jnp.sqrt(1.0 - entropy_penalty)), opt_state, before, after


def observed_dims(observe, X: jax.Array) -> jax.Array:
    """[dX] bool: the state dimensions the observation o(x) depends on at any of the states X
    [n, dX] (its Jacobian's nonzero columns; for a task's o = x[obs_idx], exactly obs_idx)."""
    J = jax.vmap(jax.jacfwd(observe))(X)  # [n, dO, dX]
    return jnp.any(J != 0, axis=(0, 1))


def augment_states(X: jax.Array, use: jax.Array, copies: int, scale: float, key: jax.Array,
                   dims: jax.Array | None = None):
    """The samples X [M, N, T, dX] and `copies` perturbed copies of each: X' [M, (1 + copies) N,
    T, dX], the copies x + scale * s_{m,t} * eps with eps ~ N(0, I) and s_{m,t} [dX] the spread
    (standard deviation per dimension) of condition m's usable samples at step t; use' the
    copies' usable steps, their originals'. A step with fewer than two usable samples has
    spread 0, so its copies are the sample itself. Only the dimensions dims [dX] (None: all)
    are perturbed: the fit passes the observed ones (`observed_dims`), since a copy that
    differs from its sample only where the network cannot see would give one observation two
    labels."""
    used = use[..., None]  # [M, N, T, 1]; an unused step's state may be anything, inf or NaN too
    count = jnp.sum(used, axis=1)  # [M, T, 1]
    mean = jnp.sum(jnp.where(used, X, 0.0), axis=1) / jnp.maximum(count, 1)
    var = jnp.sum(jnp.where(used, X - mean[:, None], 0.0) ** 2, axis=1) / jnp.maximum(count - 1, 1)
    spread = jnp.where(count >= 2, jnp.sqrt(var), 0.0)  # [M, T, dX]
    if dims is not None:
        spread = jnp.where(jnp.asarray(dims, bool), spread, 0.0)
    eps = jax.random.normal(key, (copies,) + X.shape, X.dtype)
    copies_X = X[None] + scale * spread[None, :, None] * eps  # [C, M, N, T, dX]
    X_all = jnp.concatenate([X[None], copies_X], axis=0)  # [1 + C, M, N, T, dX]
    return _fold(X_all), _fold(jnp.broadcast_to(use[None], (1 + copies,) + use.shape))


def _fold(a: jax.Array) -> jax.Array:
    """[B, M, N, ...] -> [M, B N, ...]: B sets of rollouts per condition as one, set by set."""
    return jnp.moveaxis(a, 0, 1).reshape(a.shape[1], a.shape[0] * a.shape[2], *a.shape[3:])


@functools.partial(jax.jit, static_argnames=("config", "observe"))
def linearize_all(config: pol.PolicyConfig, params, observe, X):
    """The policy linearized at each condition's samples X [M, N, T, dX]: [M, T, ...]."""
    return jax.vmap(lambda x: pol.linearize(config, params, observe, x))(X)


@functools.partial(jax.jit, static_argnames=("config", "observe"))
def policy_kl(config: pol.PolicyConfig, params: pol.PolicyParams, observe, ctrl: LinearGaussian, X,
              use=None) -> jax.Array:
    """E_n KL(pi_theta(u | o(x_n)) || p_i(u | x_n)) at the sampled states X [M, N, T, dX] of
    each condition i, against its controller ctrl [M, T, ...]. Returns [M, T], each >= 0.
    use [M, N, T] (None: all): the states the mean is over; a step with none has KL 0.

    With pi = N(m, Sp) (Sp = diag(sigma^2)) and p = N(K x + k, S), P = S^-1:
    KL = 1/2 [tr(P Sp) + (K x + k - m)^T P (K x + k - m) - dU + log|S| - log|Sp|].
    """
    mu_p, P = jax.vmap(pol.controller_targets)(ctrl, X)  # [M, N, T, dU], [M, T, dU, dU]
    m = pol.mean(config, params, observe(X))  # [M, N, T, dU]
    d = mu_p - m
    var = params.std**2
    dU = var.shape[0]
    use = jnp.ones(X.shape[:3], bool) if use is None else jnp.asarray(use, bool)
    d = jnp.where(use[..., None], d, 0.0)
    count = use.sum(axis=1)  # [M, T]
    quad = jnp.einsum("mntu,mtuv,mntv->mt", d, P, d) / jnp.maximum(count, 1)
    tr = jnp.einsum("mtuu,u->mt", P, var)
    logdet_S = -jnp.linalg.slogdet(P)[1]  # [M, T]
    kl = 0.5 * (tr + quad - dU + logdet_S - jnp.sum(jnp.log(var)))
    return jnp.where(count > 0, jnp.maximum(kl, 0.0), 0.0)


def fit_steps(task, X, ok) -> jax.Array:
    """The sampled steps the network may be fitted to: [M, N, T] bool for states X [M, N, T,
    dX] of the conditions ok [M]. A task may leave out rollouts that failed for good
    (`Task.fit_steps`: the walker's that fell), where a controller's linear feedback acts far
    outside the region it was fitted in and its action is no label (docs/design.md, "Walker")."""
    X = np.asarray(X)
    steps = getattr(task, "fit_steps", None)
    keep = (np.stack([np.asarray(steps(x), bool) for x in X]) if steps is not None
            else np.ones(X.shape[:3], bool))
    return jnp.asarray(keep) & jnp.asarray(ok)[:, None, None]


def start_step(config: pol.PolicyConfig, task, iteration: int, params, opt_state, ctrl: LinearGaussian, traj,
               key, weight=None, entropy_penalty=0.0):
    """What an iteration of `mdgps` and `gps` begins with, from the rollouts traj: the states X
    [M, N, T, dX], the conditions whose rollouts are all usable (ok [M]), the steps the network
    may be fitted to (keep [M, N, T], `fit_steps`), and the network. On the first iteration
    (iteration 0) the network is first fitted to the initial controllers ctrl, so that its
    linearization means something. Returns (X, ok, keep, params, opt_state)."""
    X = jnp.asarray(traj.X)
    ok = ~jnp.asarray(traj.diverged).any(axis=1)
    keep = fit_steps(task, traj.X, ok)
    if iteration == 0:
        params, opt_state, _, _ = fit_policy(config, task.observation, params, opt_state, ctrl, X, keep, key, weight,
                                             entropy_penalty)
    return X, ok, keep, params, opt_state


class SampleBuffer(NamedTuple):
    """The sampled states of the iterations before this one, newest first (part of a state
    pytree, so it is checkpointed): X [B-1, M, N, T, dX]; ok [B-1, M, N, T] whether that
    iteration's step may be fitted to (`fit_steps`; False also marks a slot not filled yet).
    B = 1 keeps nothing."""

    X: jax.Array
    ok: jax.Array


def init_buffer(iterations: int, M: int, N: int, T: int, dX: int) -> SampleBuffer:
    """An empty buffer for a fit on the samples of the last `iterations` iterations (>= 1)."""
    return SampleBuffer(jnp.zeros((iterations - 1, M, N, T, dX)), jnp.zeros((iterations - 1, M, N, T), bool))


def with_buffer(buf: SampleBuffer, X: jax.Array, keep: jax.Array) -> tuple[jax.Array, jax.Array]:
    """This iteration's samples X [M, N, T, dX] (the steps keep [M, N, T] usable) and the
    buffer's, as one set for `fit_policy`: X [M, B N, T, dX] and use [M, B N, T]. Raises
    ValueError when the buffer's rollouts per condition are not this iteration's."""
    keep = jnp.broadcast_to(jnp.asarray(keep, bool), X.shape[:3])
    if buf.X.shape[0] == 0:
        return X, keep
    if buf.X.shape[1:] != X.shape:
        raise ValueError(f"the sample buffer holds [M, N, T, dX] = {list(buf.X.shape[1:])} per iteration, "
                         f"this iteration's samples are {list(X.shape)}")
    X_all = jnp.concatenate([X[None], buf.X], axis=0)  # [B, M, N, T, dX]
    use_all = jnp.concatenate([keep[None], buf.ok], axis=0)  # [B, M, N, T]
    return _fold(X_all), _fold(use_all)


def push_buffer(buf: SampleBuffer, X: jax.Array, keep: jax.Array) -> SampleBuffer:
    """The buffer with this iteration's samples (usable steps keep [M, N, T]) in front and its
    oldest iteration dropped."""
    if buf.X.shape[0] == 0:
        return buf
    keep = jnp.broadcast_to(jnp.asarray(keep, bool), X.shape[:3])
    return SampleBuffer(jnp.concatenate([X[None], buf.X[:-1]], axis=0),
                        jnp.concatenate([keep[None], buf.ok[:-1]], axis=0))


def memory_bytes(config, task) -> int:
    """An iteration's peak memory for `mdgps` and `gps` (config: either's), estimated from the
    sizes: the core's (`local_lqr.memory_bytes`) plus the policy fit's targets per sample step
    (observation, action, precision), the network's evaluation rollouts, the sample buffer's
    states with the fit's targets at them (policy_buffer - 1 earlier iterations), and the
    network and its fit (`policy.memory_bytes`). With `policy.augment` copies every sampled
    step holds 1 + augment points (the copies' states too)."""
    copies = config.policy.augment
    per_step = (1 + copies) * 8 * 3 * (task.dO + task.dU + task.dU * task.dU) + copies * 8 * task.dX
    core = local_lqr.memory_bytes(config.traj, task, config.samples + config.eval_rollouts, per_step)
    past = (config.policy_buffer - 1) * len(task.train_conditions) * config.samples * task.T
    return core + past * (8 * task.dX + per_step) + pol.memory_bytes(config.policy, task.dO, task.dU)


def s_step(config: pol.PolicyConfig, observe, params, opt_state, ctrl: LinearGaussian, X_fit, use_fit, keep, key,
           weight=None, entropy_penalty=0.0) -> tuple[tuple, list[str]]:
    """The S-step of `mdgps` and `gps`: `fit_policy` on X_fit/use_fit (this iteration's samples
    and the buffer's) toward ctrl, kept only where it is finite (`keep_finite_fit`). An
    iteration none of whose steps is usable (keep [M, N, T] all False: every rollout diverged
    or, on the walker, fell) has nothing new to fit: the network as it was, NaN losses and the
    event "policy:no_usable_samples". Returns ((params, opt_state, before, after), events)."""
    if not bool(jnp.any(keep)):
        return (params, opt_state, float("nan"), float("nan")), ["policy:no_usable_samples"]
    fit = fit_policy(config, observe, params, opt_state, ctrl, X_fit, use_fit, key, weight, entropy_penalty)
    return keep_finite_fit((params, opt_state), fit)


def keep_finite_fit(old, new) -> tuple[tuple, list[str]]:
    """(params, opt_state, before, after) of a fit, or the old network and state with the
    event "policy:nonfinite_fit" when the fit produced a non-finite number."""
    (params, opt_state), (new_params, new_opt, before, after) = old, new
    if not (bool(all_finite(new_params)) and bool(all_finite(new_opt))):
        return (params, opt_state, float(before), float("nan")), ["policy:nonfinite_fit"]
    return (new_params, new_opt, float(before), float(after)), []


def evaluate(policy_config: pol.PolicyConfig, params: pol.PolicyParams, rollouts: int, task, iteration: int,
             sampler: Sampler) -> dict:
    """The policy's mean action rolled out on the training and the test conditions.

    Returns policy/train_metric, policy/test_metric (means over conditions), per-condition
    policy/train{m} and policy/test{m}, and policy extras (e.g. policy/train_inserted). The
    noise key is fixed by the iteration, so evaluation never touches the training's keys.
    """
    if rollouts == 0:
        return {}
    out = {}
    key = jax.random.fold_in(jax.random.PRNGKey(7), int(iteration))
    net = NetworkPolicy(policy_config, params, task, noise_scale=0.0)
    for split in ("train", "test"):
        conds = task.conditions(split)
        if not conds:
            continue
        traj = sampler.sample(task, net, conds, rollouts, key)
        values, extras = [], {}
        for m, c in enumerate(conds):
            value = nanmean(task.metric(traj.X[m], traj.U[m], c))
            out[f"policy/{split}{m}"] = value
            values.append(value)
            for name, v in task.metric_extras(traj.X[m], traj.U[m], c).items():
                extras.setdefault(name, []).append(float(np.mean(v)))
        out[f"policy/{split}_metric"] = nanmean(values)
        for name, v in extras.items():
            out[f"policy/{split}_{name}"] = float(np.mean(v))
    return out


def policy_columns(task) -> list[str]:
    """The network's metrics.csv columns (after the LQR family's)."""
    cols = ["policy/train_metric", "policy/test_metric", "policy/loss_before", "policy/loss_after", "time/policy_s"]
    for split in ("train", "test"):
        cols += [f"policy/{split}_{name}" for name in task.extra_metric_names]
        cols += [f"policy/{split}{m}" for m in range(len(task.conditions(split)))]
    return cols


def policy_headline(task) -> list[tuple[str, str]]:
    return local_lqr.headline(task)[:2] + [("pol train", "policy/train_metric"), ("pol test", "policy/test_metric"),
                                           ("kl", "kl"), ("step", "step_mult")]


def policy_curves(task) -> list[Curve]:
    metric = task.metric_name
    per_cond = [Curve(f"cond{m}/metric", f"c{m}", metric, "thin") for m in range(len(task.train_conditions))]
    return per_cond + [
        Curve("metric", "controllers, mean", metric),
        Curve("policy/train_metric", "policy, train", metric),
        Curve("policy/test_metric", "policy, test", metric, "dashed"),
        Curve("cost", "controllers, mean", "total cost"),
    ]
