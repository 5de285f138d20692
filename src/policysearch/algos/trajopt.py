"""`lqr`: trajectory optimization under unknown dynamics (one controller per condition).

Levine & Abbeel 2014, "Learning Neural Network Policies with Guided Policy Search
under Unknown Dynamics", sec. 3 (REFERENCE.md sec. 1-2). Each iteration, for each
condition:

1. sample N rollouts of the current linear-Gaussian controller p_k;
2. fit time-varying linear-Gaussian dynamics to them, with a normal-inverse-Wishart
   prior from a GMM fitted to the transitions of recent iterations (or no prior);
3. expand the task cost to second order around the samples;
4. adapt the step size from the improvement the last local model predicted versus
   the improvement this iteration's model measures;
5. solve the KL-constrained LQR: p_{k+1} minimizes the expected cost subject to
   D_KL(p_{k+1} || p_k) <= kl_step * step_mult * T.

The algorithm is `init(config, task, key) -> LQRState` and
`step(config, task, state, trajectories) -> (LQRState, metrics)`. The state is a
pytree of arrays and is the checkpoint.
"""

from __future__ import annotations

import dataclasses
import time
from typing import Literal, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from policysearch import costs, gmm, lingauss, lqr
from policysearch.dynamics import LinearDynamics, NIWPrior, fit_dynamics
from policysearch.lingauss import LinearGaussian
from policysearch.sampler import LinearGaussianPolicy, Trajectories
from policysearch.tasks.base import Task


class NumericalError(RuntimeError):
    """The trajectory update cannot proceed (e.g. no PD solution at any eta)."""


@dataclasses.dataclass(frozen=True)
class LQRConfig:
    """KL-constrained LQR with fitted local dynamics (Levine & Abbeel 2014, sec. 3).

    Defaults are the paper's (5 samples with the GMM prior) and, where it is silent,
    the authors' reference code's.
    """

    samples: int = 5  # rollouts per condition per iteration (paper: 5 with the GMM, 20 without)
    kl_step: float = 1.0  # epsilon = kl_step * step_mult * T (reference experiments: 1.0)
    min_step_mult: float = 0.01
    max_step_mult: float = 10.0
    prior: Literal["gmm", "none"] = "gmm"  # dynamics prior
    prior_strength: float = 1.0  # multiplies the prior's pseudo-counts m and n0
    max_clusters: int = 20  # GMM clusters at most
    min_samples_per_cluster: int = 40  # transitions per GMM cluster
    buffer_size: int = 20  # recent trajectories per condition kept for the GMM
    gmm_iters: int = 100  # EM iterations at most (fit from scratch)
    # EM iterations at most when warm-starting from the last iteration's mixture (the reference
    # code runs these to convergence too; one step per iteration learns as well and is 6x
    # cheaper, measured in docs/design.md; gmm_warm_iters = gmm_iters restores the reference rule)
    gmm_warm_iters: int = 1
    dynamics_reg: float = 1e-6  # added to Sigma_{xu,xu} before conditioning
    init: Literal["lqr", "pd"] = "lqr"  # initial controller: LQR holding x0, or PD around x0
    init_var: float = 1.0  # initial controller's action variance (reference code: 1.0)
    init_gain: float = 1.0  # PD position gain (init="pd") or LQR state cost (init="lqr")
    init_vel_mult: float = 0.5  # PD velocity gain relative to position gain (init="pd")
    reject_shrink: float = 0.5  # step_mult factor after a rejected (diverged) iteration

    def __post_init__(self):
        checks = [
            ("samples", self.samples >= 2, ">= 2"),
            ("kl_step", self.kl_step > 0, "> 0"),
            ("min_step_mult", 0 < self.min_step_mult <= self.max_step_mult, "in (0, max_step_mult]"),
            ("prior_strength", self.prior_strength > 0, "> 0"),
            ("max_clusters", self.max_clusters >= 2, ">= 2"),
            ("min_samples_per_cluster", self.min_samples_per_cluster >= 1, ">= 1"),
            ("buffer_size", self.buffer_size >= 1, ">= 1"),
            ("gmm_iters", self.gmm_iters >= 0, ">= 0"),
            ("gmm_warm_iters", self.gmm_warm_iters >= 0, ">= 0"),
            ("init_var", self.init_var > 0, "> 0"),
            ("init_gain", self.init_gain > 0, "> 0"),
            ("reject_shrink", 0 < self.reject_shrink < 1, "in (0, 1)"),
        ]
        for name, ok, allowed in checks:
            if not ok:
                raise ValueError(f"lqr.{name}={getattr(self, name)!r} is out of range; allowed: {allowed}")
        if self.prior not in ("gmm", "none"):
            raise ValueError(f"lqr.prior={self.prior!r} is not valid; allowed: gmm, none")
        if self.init not in ("lqr", "pd"):
            raise ValueError(f"lqr.init={self.init!r} is not valid; allowed: lqr, pd")


class LQRState(NamedTuple):
    """Everything the run needs to continue (a pytree; saved as the checkpoint).

    Arrays carry a leading condition axis M. `prev_*` describe the last accepted
    iteration's local model: the controller its samples came from, the dynamics
    fitted to them, and the cost expansion around them.
    """

    iteration: jax.Array  # [] int, iterations completed
    key: jax.Array  # [2] uint32 PRNG key
    samples: jax.Array  # [] int, rollouts so far
    env_steps: jax.Array  # [] int, control steps simulated so far
    ctrl: LinearGaussian  # [M, T, ...] controllers to sample next
    eta: jax.Array  # [M] dual variables
    step_mult: jax.Array  # [M]
    has_prev: jax.Array  # [M] bool
    prev_ctrl: LinearGaussian  # [M, T, ...]
    prev_dyn: LinearDynamics  # [M, T, ...]
    prev_cost: costs.QuadraticCost  # [M, T, ...]
    buf_X: jax.Array  # [M, B, T, dX] recent trajectories for the GMM
    buf_U: jax.Array  # [M, B, T, dU]
    buf_count: jax.Array  # [M] int, valid rows of the buffer (newest last)
    gmm: gmm.GMM  # [M, max_clusters, ...] last GMM per condition (first gmm_k rows used), for warm starts
    gmm_k: jax.Array  # [M] int, clusters of the last GMM (0: none yet)


def _stack(items):
    return jax.tree.map(lambda *a: jnp.stack(a), *items)


def _index(tree, i):
    return jax.tree.map(lambda a: a[i], tree)


def _set(tree, i, value):
    return jax.tree.map(lambda a, v: a.at[i].set(v), tree, value)


def initial_controller(config: LQRConfig, task: Task, condition) -> LinearGaussian:
    supplied = task.initial_controller(condition)
    if supplied is not None:
        return supplied
    x0 = task.initial_state(condition)
    if config.init == "pd":
        return lingauss.init_pd(
            x0, task.dU, task.T, task.pos_idx, task.vel_idx,
            gains=config.init_gain, vel_mult=config.init_vel_mult, init_var=config.init_var,
        )
    return lingauss.init_lqr(
        x0, task.dU, task.T, task.dt, task.pos_idx, task.vel_idx,
        state_cost=config.init_gain, init_var=config.init_var, accel_gain=task.accel_gain(condition),
    )


def init(config: LQRConfig, task: Task, key: jax.Array, split: str = "train") -> LQRState:
    """Initial controllers for every condition of `split` and an empty history."""
    conds = task.conditions(split)
    M, T, dX, dU = len(conds), task.T, task.dX, task.dU
    ctrl = _stack([initial_controller(config, task, c) for c in conds])
    dZ = dX + dU
    zeros = lambda *s: jnp.zeros((M,) + s)  # noqa: E731
    dyn = LinearDynamics(zeros(T, dX, dZ), zeros(T, dX), zeros(T, dX, dX), zeros(dX), zeros(dX, dX))
    cost = costs.QuadraticCost(zeros(T, dZ, dZ), zeros(T, dZ), zeros(T))
    B = config.buffer_size
    return LQRState(
        iteration=jnp.asarray(0),
        key=jnp.asarray(key, jnp.uint32),
        samples=jnp.asarray(0),
        env_steps=jnp.asarray(0),
        ctrl=ctrl,
        eta=jnp.ones(M),
        step_mult=jnp.ones(M),
        has_prev=jnp.zeros(M, bool),
        prev_ctrl=ctrl,
        prev_dyn=dyn,
        prev_cost=cost,
        buf_X=zeros(B, T, dX),
        buf_U=zeros(B, T, dU),
        buf_count=jnp.zeros(M, jnp.int32),
        gmm=gmm.GMM(zeros(config.max_clusters), zeros(config.max_clusters, 2 * dX + dU),
                    zeros(config.max_clusters, 2 * dX + dU, 2 * dX + dU)),
        gmm_k=jnp.zeros(M, jnp.int32),
    )


def policy(state: LQRState) -> LinearGaussianPolicy:
    """The sampler policy for the current controllers."""
    return LinearGaussianPolicy(state.ctrl)


def _push(buf: jax.Array, new: jax.Array) -> jax.Array:
    """Appends new [N, ...] to the fixed-size buffer [B, ...], dropping the oldest."""
    B = buf.shape[0]
    return jnp.concatenate([buf, new])[-B:]


def _prior(config: LQRConfig, key, bX, bU, count, X, U, last: gmm.GMM, last_k: int):
    """GMM prior from the buffer of recent trajectories (rows B - count .. B-1 valid).

    The mixture always has max_clusters slots, of which the first K are active
    (K grows with the data as the reference code's rule says), so EM compiles
    once. It warm-starts from the last iteration's mixture when K is unchanged,
    as the reference code does. Returns (prior, mixture, K).
    """
    B, T = bX.shape[:2]
    points = gmm.transitions(bX, bU)  # [B*(T-1), Dp]
    valid = (jnp.arange(B) >= B - count).astype(points.dtype)
    weights = jnp.repeat(valid, T - 1)
    n_points = int(count) * (T - 1)
    K = gmm.num_clusters(n_points, config.max_clusters, config.min_samples_per_cluster)
    active = jnp.arange(config.max_clusters) < K
    if K == last_k:
        init, iters = last, config.gmm_warm_iters
    else:
        init = gmm.init_random_assignment(key, points, weights, config.max_clusters, active=active)
        iters = config.gmm_iters
    mix, _ = gmm.fit(key, points, config.max_clusters, weights=weights, init=init,
                     max_iters=iters, active=active)
    return gmm.niw_prior(mix, X, U, n_points, config.prior_strength), mix, K


def _nanmean(values) -> float:
    values = np.asarray(values, dtype=float)
    return float(np.nanmean(values)) if np.any(~np.isnan(values)) else float("nan")


def _mean_finite(values) -> float:
    finite = [v for v in values if np.isfinite(v)]
    return float(np.mean(finite)) if finite else float("nan")


def _finite(tree) -> bool:
    return all(bool(jnp.all(jnp.isfinite(a))) for a in jax.tree.leaves(tree))


def local_model(config: LQRConfig, task: Task, state: LQRState, m: int, X: jax.Array, U: jax.Array,
                key: jax.Array, times: dict[str, float]):
    """Condition m's local model from its new samples X [N, T, dX], U [N, T, dU]: the dynamics
    fitted with the GMM prior (or none) and the cost expanded around the samples.

    Returns (state with the condition's GMM updated, dynamics, cost, (buf_X, buf_U, count): the
    condition's trajectory buffer with the samples pushed, to be stored if the update is
    accepted). Adds the seconds spent to times["gmm"] and times["dynamics"].
    """
    N = X.shape[0]
    bX = _push(state.buf_X[m], X)
    bU = _push(state.buf_U[m], U)
    count = jnp.minimum(state.buf_count[m] + N, config.buffer_size)
    prior = None
    if config.prior == "gmm":
        t0 = time.perf_counter()
        last = jax.tree.map(lambda a: a[m], state.gmm)
        prior, mix, K = _prior(config, key, bX, bU, count, X, U, last, int(state.gmm_k[m]))
        state = state._replace(gmm=_set(state.gmm, m, mix), gmm_k=state.gmm_k.at[m].set(K))
        jax.block_until_ready(prior)
        times["gmm"] += time.perf_counter() - t0
    t1 = time.perf_counter()
    dyn = fit_dynamics(X, U, prior, config.dynamics_reg)
    cost = costs.expand(task.cost, X, U)
    jax.block_until_ready(cost)
    times["dynamics"] += time.perf_counter() - t1
    return state, dyn, cost, (bX, bU, count)


def step(config: LQRConfig, task: Task, state: LQRState, traj: Trajectories, split: str = "train"):
    """One iteration from the rollouts of `state.ctrl`. Returns (state, metrics).

    A condition whose rollouts diverged (non-finite or exploding state, MuJoCo
    instability) or whose update is not finite is rejected: its controller is
    recomputed from the last accepted local model with a smaller step, and the
    event is reported in the metrics. Raises NumericalError when no positive-
    definite solution exists at any eta.
    """
    conds = task.conditions(split)
    M, N = traj.diverged.shape
    T = task.T
    key, *cond_keys = jax.random.split(state.key, M + 1)
    state = state._replace(key=key)
    times = dict(dynamics=0.0, gmm=0.0, traj=0.0)
    out = {f"cond{m}/{k}": np.nan for m in range(M) for k in ("cost", "metric", "eta", "step_mult", "kl", "dual_iters")}
    events = []
    extras: dict[str, list[float]] = {}

    for m in range(M):
        X, U = jnp.asarray(traj.X[m]), jnp.asarray(traj.U[m])
        sample_cost = record_samples(task, traj, m, conds[m], out, extras)
        ctrl_m = _index(state.ctrl, m)

        if traj.diverged[m].any() or not np.all(np.isfinite(sample_cost)):
            events.append(f"cond{m}:diverged")
            state = _reject(config, state, m)
            continue

        state, dyn, cost, (bX, bU, count) = local_model(config, task, state, m, X, U, cond_keys[m], times)
        t2 = time.perf_counter()

        # Step adaptation from the last local model's prediction.
        step_mult = state.step_mult[m]
        if bool(state.has_prev[m]):
            prev = (_index(state.prev_ctrl, m), _index(state.prev_dyn, m), _index(state.prev_cost, m))
            previous = lqr.estimate_cost(prev[0], prev[1], prev[2])
            predicted = lqr.estimate_cost(ctrl_m, prev[1], prev[2])
            actual = lqr.estimate_cost(ctrl_m, dyn, cost)
            step_mult = lqr.step_multiplier(
                step_mult, previous, predicted, actual, config.min_step_mult, config.max_step_mult
            )

        upd = lqr.kl_constrained_update(cost, dyn, ctrl_m, state.eta[m], config.kl_step * step_mult * T)
        jax.block_until_ready(upd)
        times["traj"] += time.perf_counter() - t2
        if bool(upd.pd_failed) and _finite(dyn):
            raise NumericalError(
                f"condition {m} ({conds[m].name}): no positive-definite Q_uu at time step "
                f"{int(upd.fail_t)} even at eta={float(upd.eta):.3g}; check the cost's and the dynamics' conditioning"
            )
        if bool(upd.pd_failed) or not _finite(upd.ctrl):
            events.append(f"cond{m}:nonfinite_update")
            state = _reject(config, state, m)
            continue
        if not bool(upd.converged):  # the dual search could not bring the KL within the bound
            events.append(f"cond{m}:kl_unmet")
            state = _reject(config, state, m)
            continue

        state = state._replace(
            ctrl=_set(state.ctrl, m, upd.ctrl),
            eta=state.eta.at[m].set(upd.eta),
            step_mult=state.step_mult.at[m].set(step_mult),
            has_prev=state.has_prev.at[m].set(True),
            prev_ctrl=_set(state.prev_ctrl, m, ctrl_m),
            prev_dyn=_set(state.prev_dyn, m, dyn),
            prev_cost=_set(state.prev_cost, m, cost),
            buf_X=state.buf_X.at[m].set(bX),
            buf_U=state.buf_U.at[m].set(bU),
            buf_count=state.buf_count.at[m].set(count),
        )
        out[f"cond{m}/kl"] = float(upd.kl)
        out[f"cond{m}/dual_iters"] = int(upd.iterations)

    state = state._replace(
        iteration=state.iteration + 1,
        samples=state.samples + M * N,
        env_steps=state.env_steps + M * N * T,
    )
    return state, summarize(state, out, extras, events, times)


def record_samples(task: Task, traj: Trajectories, m: int, condition, out: dict, extras: dict) -> np.ndarray:
    """Condition m's sample cost and metric into out (cond{m}/cost, cond{m}/metric) and its
    metric extras appended to extras; returns the samples' total costs [N]."""
    X, U = jnp.asarray(traj.X[m]), jnp.asarray(traj.U[m])
    sample_cost = np.asarray(costs.evaluate(task.cost, X, U)).sum(-1)  # [N]
    out[f"cond{m}/cost"] = float(np.mean(sample_cost))
    # nanmean: a task may leave a rollout out of its metric (the walker's fallen rollouts).
    out[f"cond{m}/metric"] = _nanmean(task.metric(traj.X[m], traj.U[m], condition))
    for name, values in task.metric_extras(traj.X[m], traj.U[m], condition).items():
        extras.setdefault(f"extra/{name}", []).append(float(np.mean(values)))
    return sample_cost


def summarize(state: LQRState, out: dict, extras: dict, events: list[str], times: dict[str, float]) -> dict:
    """An iteration's metrics row: the means over conditions, then every per-condition entry."""
    M = state.eta.shape[0]
    for m in range(M):
        out[f"cond{m}/eta"] = float(state.eta[m])
        out[f"cond{m}/step_mult"] = float(state.step_mult[m])
    return {
        "cost": float(np.nanmean([out[f"cond{m}/cost"] for m in range(M)])),
        "metric": float(np.nanmean([out[f"cond{m}/metric"] for m in range(M)])),
        "eta": float(np.mean(state.eta)),
        "step_mult": float(np.mean(state.step_mult)),
        "kl": _mean_finite([out[f"cond{m}/kl"] for m in range(M)]),
        "events": ";".join(events),
        **{k: float(np.mean(v)) for k, v in extras.items()},
        **{f"time/{k}_s": v for k, v in times.items()},
        **out,
    }


def _reject(config: LQRConfig, state: LQRState, m: int) -> LQRState:
    """Rejects condition m's last update: shrink the step and redo it from the last accepted model.

    Rejected: the rollouts diverged, or this iteration's update was not finite or its KL
    exceeded the bound by more than the tolerance.
    """
    step_mult = jnp.maximum(state.step_mult[m] * config.reject_shrink, config.min_step_mult)
    state = state._replace(step_mult=state.step_mult.at[m].set(step_mult))
    if not bool(state.has_prev[m]):
        return state  # the initial controller itself diverged: nothing to fall back to but new noise
    prev_ctrl, prev_dyn, prev_cost = (_index(a, m) for a in (state.prev_ctrl, state.prev_dyn, state.prev_cost))
    upd = lqr.kl_constrained_update(prev_cost, prev_dyn, prev_ctrl, state.eta[m], config.kl_step * step_mult * prev_ctrl.T)
    # If even that update fails, fall back to the controller whose samples were last accepted.
    ctrl = upd.ctrl if (_finite(upd.ctrl) and bool(upd.converged)) else prev_ctrl
    return state._replace(ctrl=_set(state.ctrl, m, ctrl), eta=state.eta.at[m].set(upd.eta))
