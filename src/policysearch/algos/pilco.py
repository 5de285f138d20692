"""`pilco`: PILCO (Deisenroth & Rasmussen 2011), the model-based baseline of Levine & Abbeel
2014, sec. 5.1, on one time-varying linear controller per condition (docs/maths.md sec. 5.3).

Each iteration
1. samples `samples` rollouts of every condition's controller u_t = K_t x_t + k_t + noise and
   adds their transitions (x_t, u_t) -> x_{t+1} - x_t to a buffer of the whole history;
2. fits E = dX independent Gaussian processes (`policysearch.gp`) to up to `max_points` of
   them: half from this iteration's transitions, half from the older ones (`recent_frac`);
3. per condition, propagates the state distribution from the sampled initial states through
   the GPs by moment matching, with the controller's action noise, and minimizes the
   predicted expected cost sum_t E[l(x_t, u_t, t)] over (K_t, k_t) by L-BFGS on its exact
   gradient (automatic differentiation through the propagation: PILCO's analytic policy
   gradient). The expected cost of the task's own cost function at each step is the
   third-degree cubature rule over z_t = [x_t; u_t], exact for quadratic costs.

The action covariance stays the initial controller's (times `noise_scale`): PILCO's policy is
deterministic, and the covariance is only the exploration of the samples. A condition whose
optimization ends non-finite keeps its controller and logs `cond<m>:nonfinite`; a GP fit
that ends non-finite is started again from the data's spread (`gp:refit`).
"""

from __future__ import annotations

import os
import time
from concurrent.futures import ThreadPoolExecutor
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from policysearch import gp, lingauss, local_lqr, optim
from policysearch.algos import AlgorithmError, Curve, condition_columns, controller_curves
from policysearch.algos.reweight import check_trajectories, record_condition, sample_costs
from policysearch.arrays import nanmean
from policysearch.config import PILCOConfig
from policysearch.lingauss import LinearGaussian
from policysearch.sampler import LinearGaussianPolicy, Trajectories

NEEDS = ("cost",)
Config = PILCOConfig


class Error(AlgorithmError):
    """PILCO cannot go on."""


class State(NamedTuple):
    """Everything the run needs to continue (a pytree; saved as the checkpoint)."""

    iteration: jax.Array  # [] int, iterations completed
    key: jax.Array  # [2] uint32 PRNG key (the GP's choice of points)
    samples: jax.Array  # [] int, real rollouts so far
    env_steps: jax.Array  # [] int, control steps simulated so far
    ctrl: LinearGaussian  # [M, T, ...] the controllers to sample next
    gp_params: gp.GPParams  # [dX, dX + dU], [dX], [dX]: the last fit's hyperparameters (the next fit's start)
    gp_fitted: jax.Array  # [] bool: gp_params come from a fit (else the first fit starts from the data)
    inputs: jax.Array  # [C, dX + dU] buffer of transitions' (x_t, u_t), a ring of capacity C = buffer_points
    targets: jax.Array  # [C, dX] their x_{t+1} - x_t
    stored: jax.Array  # [] int, transitions ever written (the ring's next slot is stored % C)


def init(config: Config, task, key: jax.Array) -> State:
    """`lqr`'s initial controller for every training condition (its covariance times
    `noise_scale`), an empty buffer."""
    ctrl = local_lqr.initial_controllers(config, task, task.train_conditions)
    ctrl = _with_noise(ctrl, config.noise_scale)
    D, E, C = task.dX + task.dU, task.dX, config.buffer_points
    params = gp.GPParams(np.zeros((E, D)), np.zeros(E), np.zeros(E))
    return jax.device_put(State(np.asarray(0), np.asarray(key, np.uint32), np.asarray(0), np.asarray(0), ctrl, params,
                                np.asarray(False), np.zeros((C, D)), np.zeros((C, E)), np.asarray(0)))


def _with_noise(ctrl: LinearGaussian, scale: float) -> LinearGaussian:
    """The controllers with covariance scale x S (a tiny floor keeps it positive definite)."""
    S = np.asarray(ctrl.S) * scale + 1e-12 * np.eye(ctrl.S.shape[-1])
    return LinearGaussian(*(np.asarray(a) for a in jax.vmap(lingauss.from_covariance)(ctrl.K, ctrl.k, S)))


def policy(config: Config, state: State, task) -> LinearGaussianPolicy:
    return LinearGaussianPolicy(state.ctrl)


def transitions(X: np.ndarray, U: np.ndarray, valid: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The GP's data from one condition's samples X [N, T, dX], U [N, T, dU] (valid [N]):
    inputs [x_t; u_t] [n, dX + dU] and targets x_{t+1} - x_t [n, dX], t < T - 1."""
    X, U = X[valid], U[valid]
    Z = np.concatenate([X[:, :-1], U[:, :-1]], axis=-1).reshape(-1, X.shape[-1] + U.shape[-1])
    Y = (X[:, 1:] - X[:, :-1]).reshape(-1, X.shape[-1])
    ok = np.all(np.isfinite(Z), axis=1) & np.all(np.isfinite(Y), axis=1)
    return Z[ok], Y[ok]


def choose_points(stored: int, new: int, capacity: int, max_points: int, recent_frac: float,
                  rng: np.random.Generator) -> np.ndarray:
    """Buffer indices of the GP's training points: all of the filled buffer when it holds at
    most max_points; else up to recent_frac x max_points of the `new` newest transitions and
    the rest from the older ones, drawn without replacement."""
    filled = min(stored, capacity)
    ring = (stored - 1 - np.arange(filled)) % capacity  # newest first
    if filled <= max_points:
        return np.sort(ring)
    new = min(new, filled)
    n_new = min(new, int(round(recent_frac * max_points)))
    n_old = min(filled - new, max_points - n_new)
    n_new = max_points - n_old  # too few old ones: more new ones
    pick_new = rng.choice(ring[:new], size=n_new, replace=False)
    pick_old = rng.choice(ring[new:], size=n_old, replace=False) if n_old else np.zeros(0, int)
    return np.sort(np.concatenate([pick_new, pick_old]))


def _cubature(l, mz: jax.Array, Szz: jax.Array) -> tuple[jax.Array, jax.Array]:
    """E[l(z)] and the standard deviation of l(z) for z ~ N(mz, Szz) [D], [D, D] by the
    third-degree spherical-radial cubature rule: means over the points mz +- sqrt(D) L e_i,
    L L^T = Szz (the mean is exact for quadratic l, the variance for linear l)."""
    D = mz.shape[0]
    jitter = 1e-10 * (1.0 + jnp.trace(Szz) / D)
    L = jnp.linalg.cholesky(Szz + jitter * jnp.eye(D))
    pts = jnp.concatenate([mz + jnp.sqrt(D) * L.T, mz - jnp.sqrt(D) * L.T])  # [2D, D]
    vals = jax.vmap(l)(pts)
    mean = jnp.mean(vals)
    return mean, jnp.sqrt(jnp.maximum(jnp.mean((vals - mean) ** 2), 1e-300))


def predicted_cost(cost, goal, model: gp.GPModel, K: jax.Array, k: jax.Array, Su: jax.Array, mu0: jax.Array,
                   S0: jax.Array, risk: float = 0.0) -> tuple[jax.Array, tuple[jax.Array, jax.Array]]:
    """The expected cost per step under the GP model, by moment matching [Deisenroth &
    Rasmussen 2011, sec. 2.2-2.3]: x_0 ~ N(mu0, S0), u_t = K_t x_t + k_t + N(0, Su_t), and
    x_{t+1} = x_t + Delta_t with Delta_t the GPs' prediction at the Gaussian z_t = [x_t; u_t].
    K: [T, dU, dX], k: [T, dU], Su: [T, dU, dU], mu0: [dX], S0: [dX, dX]; cost(x, u, t[,
    goal]). Returns (the costs [T], (state means [T, dX], covariances [T, dX, dX])): each
    step's E[l] + risk x sd[l] (risk = 0: the expected cost)."""
    dX = mu0.shape[0]
    T = K.shape[0]

    def step(carry, inp):
        m, S = carry
        Kt, kt, St, t = inp
        mu = Kt @ m + kt
        SK = S @ Kt.T
        mz = jnp.concatenate([m, mu])
        Szz = jnp.block([[S, SK], [SK.T, Kt @ SK + St]])
        lz = (lambda z: cost(z[:dX], z[dX:], t)) if goal is None else (lambda z: cost(z[:dX], z[dX:], t, goal))
        mean, sd = _cubature(lz, mz, Szz)
        c = mean + risk * sd
        M, V, C = gp.moment_match(model, mz, Szz)
        Cx = C[:dX]  # cov(x_t, Delta_t)
        m_next = m + M
        S_next = S + V + Cx + Cx.T
        return (m_next, 0.5 * (S_next + S_next.T)), (c, m, S)

    _, (c, ms, Ss) = jax.lax.scan(jax.checkpoint(step), (mu0, S0), (K, k, Su, jnp.arange(T)))
    return c, (ms, Ss)


@partial(jax.jit, static_argnames=("cost", "iters"))
def optimize(cost, goal, model: gp.GPModel, K: jax.Array, k: jax.Array, Su: jax.Array, mu0: jax.Array,
             S0: jax.Array, iters: int, risk: float = 0.0):
    """`iters` L-BFGS steps on the predicted total cost (with `risk`: sum_t E[l] + risk sd[l])
    over (K, k) from the given ones. Returns (K, k, the predicted cost before, after): the
    best finite point met."""

    def J(theta):
        return jnp.sum(predicted_cost(cost, goal, model, theta[0], theta[1], Su, mu0, S0, risk)[0])

    theta0 = (K, k)
    J0 = J(theta0)
    # a backtracking line search on values alone: L-BFGS's first trial step is usually taken,
    # and a value costs a quarter of a gradient here (the zoom search evaluates both)
    (K, k), J1 = optim.minimize(J, theta0, iters, backtracking=True)
    return K, k, J0, J1


def step(config: Config, task, state: State, traj: Trajectories) -> tuple[State, dict]:
    """One iteration from rollouts of `policy(...)`. Returns (state, metrics)."""
    M, N = check_trajectories(task, traj)
    t0 = time.perf_counter()
    goals = task.condition_goals(task.train_conditions)
    out, events = {}, []
    inputs, targets = np.array(state.inputs), np.array(state.targets)
    starts, stored, new = _record(task, traj, goals, inputs, targets, int(state.stored), out)
    key, sub = jax.random.split(state.key)
    rng = np.random.default_rng(np.asarray(sub))  # the raw key's two words seed the choice of points
    params, fitted, model = _fit_gps(config, state, inputs, targets, stored, new, rng, out, events)
    tp = time.perf_counter()
    new_ctrl = _improve(config, task, jax.tree.map(np.asarray, state.ctrl), model, starts, goals, out, events)
    out["time/policy_s"] = time.perf_counter() - tp
    metrics = {k_: (nanmean(v) if isinstance(v, list) else v) for k_, v in out.items()}
    for name in ("cost", "metric", "predicted", "predicted_before"):
        metrics[name] = nanmean([out[f"cond{m}/{name}"] for m in range(M)])
    metrics["events"] = ";".join(events)
    metrics["time/update_s"] = time.perf_counter() - t0
    state = State(state.iteration + 1, key, state.samples + M * N, state.env_steps + int(np.sum(traj.lengths)),
                  jax.device_put(new_ctrl), params, np.asarray(fitted), inputs, targets, np.asarray(stored))
    return state, metrics


def _record(task, traj: Trajectories, goals, inputs: np.ndarray, targets: np.ndarray, stored: int, out: dict):
    """The samples' costs and metrics into `out`, their transitions into the ring buffer
    (inputs [C, dX + dU], targets [C, dX], in place). Returns (each condition's valid start
    states [n_m, dX], the transitions stored so far, those added now)."""
    C, new, starts = inputs.shape[0], 0, []
    for m, c in enumerate(task.train_conditions):
        goal = jnp.asarray(goals[m]) if goals.size else None
        X, U, cost, valid = sample_costs(task, np.asarray(traj.X[m]), np.asarray(traj.U[m]), traj.diverged[m], goal)
        out[f"cond{m}/cost"] = nanmean(np.where(valid, cost.sum(axis=1), np.nan))
        record_condition(out, task, m, c, X, U, valid.any())
        starts.append(X[valid, 0] if valid.any() else np.zeros((0, task.dX)))
        Z, Y = transitions(X, U, valid)
        Z, Y = Z[-C:], Y[-C:]
        slots = (stored + np.arange(len(Z))) % C
        inputs[slots], targets[slots] = Z, Y
        stored, new = stored + len(Z), new + len(Z)
    return starts, stored, new


def _fit_gps(config: Config, state: State, inputs, targets, stored: int, new: int, rng, out: dict, events: list):
    """The GPs fitted to up to max_points of the buffer (warm-started from the last fit; refitted
    from scratch once if that is not finite). Returns (hyperparameters, fitted, the conditioned
    model or None: fewer than 2 transitions, or no finite fit, which keeps the old parameters)."""
    params, fitted = state.gp_params, bool(state.gp_fitted)
    C = inputs.shape[0]
    if min(stored, C) < 2:
        return params, fitted, None
    idx = choose_points(stored, new, C, config.max_points, config.recent_frac, rng)
    Z, Y = jnp.asarray(inputs[idx]), jnp.asarray(targets[idx])
    tg = time.perf_counter()
    params, nll = gp.fit(Z, Y, params if fitted else gp.initial_params(Z, Y), iters=config.gp_iters)
    if not np.all(np.isfinite(np.asarray(nll))):
        events.append("gp:refit")
        params, nll = gp.fit(Z, Y, gp.initial_params(Z, Y), iters=config.gp_iters)
    model = None
    if np.all(np.isfinite(np.asarray(nll))):
        fitted = True
        model = gp.condition(params, Z, Y)
        out["gp/nll"] = float(np.mean(np.asarray(nll))) / len(idx)
    else:
        events.append("gp:nonfinite")
        params = state.gp_params
    out["gp/points"] = float(len(idx))
    out["time/gp_s"] = time.perf_counter() - tg
    return params, fitted, model


def _improve(config: Config, task, ctrl: LinearGaussian, model, starts: list, goals, out: dict,
             events: list) -> LinearGaussian:
    """Each condition's controller optimized on the model's predicted cost from its start states'
    mean and covariance (in threads side by side); a condition without a model, a start or a
    finite result keeps its controller (and says why in events). The predicted costs before and
    after go into `out`."""
    K, k = ctrl.K.copy(), ctrl.k.copy()
    M = K.shape[0]

    def improve(m: int):
        """Condition m's optimized (K, k, J before, J after), or None without a model or a start."""
        if model is None or len(starts[m]) == 0:
            return None
        x0 = starts[m]
        mu0 = x0.mean(axis=0)
        S0 = np.cov(x0.T, bias=True).reshape(task.dX, task.dX) if len(x0) > 1 else np.zeros((task.dX, task.dX))
        S0 = S0 + config.min_state_var * np.eye(task.dX)
        goal = jnp.asarray(goals[m]) if goals.size else None
        Km, km, J0, J1 = optimize(task.cost, goal, model, jnp.asarray(K[m]), jnp.asarray(k[m]),
                                  jnp.asarray(ctrl.S[m]), jnp.asarray(mu0), jnp.asarray(S0), config.policy_iters,
                                  config.risk)
        return np.asarray(Km), np.asarray(km), float(J0), float(J1)

    workers = min(M, config.threads or os.cpu_count() or 1)
    if workers > 1:  # the conditions are independent: each optimization in a thread of its own
        with ThreadPoolExecutor(workers) as pool:
            results = list(pool.map(improve, range(M)))
    else:
        results = [improve(m) for m in range(M)]
    for m, res in enumerate(results):
        out[f"cond{m}/predicted"] = out[f"cond{m}/predicted_before"] = float("nan")
        if res is None:
            events.append(f"cond{m}:no_model" if model is None else f"cond{m}:all_diverged")
            continue
        Km, km, J0, J1 = res
        out[f"cond{m}/predicted_before"], out[f"cond{m}/predicted"] = J0, J1
        if not (np.all(np.isfinite(Km)) and np.all(np.isfinite(km)) and np.isfinite(float(J1))):
            events.append(f"cond{m}:nonfinite")
            continue
        K[m], k[m] = Km, km
    return LinearGaussian(K, k, ctrl.S, ctrl.chol_S, ctrl.P)


def memory_bytes(config: Config, task) -> int:
    """An iteration's peak memory from the sizes: MuJoCo's data and the rollouts, the buffer,
    the GPs' n x n matrices, and one moment-matching step's pairs of outputs (the
    propagation is rematerialized, so one step's intermediates are live at a time)."""
    conds = task.train_conditions
    M, N, T, dX, dU = len(conds), config.samples, task.T, task.dX, task.dU
    n, D, E = config.max_points, dX + dU, dX
    mjdata = local_lqr.mjdata_bytes(task)
    pairs = E * (E + 1) // 2
    return int(local_lqr.BASE_BYTES + M * N * mjdata + 3 * M * N * T * 8 * (dX + dU + 2)
               + 2 * config.buffer_points * 8 * (D + E) + 4 * E * n * n * 8 + 6 * pairs * n * n * 8
               + 4 * T * 8 * (dX * dX + dX * dU + dU * dU))


PER_CONDITION = ("cost", "metric", "predicted", "predicted_before")


def columns(config: Config, task) -> list[str]:
    return condition_columns(task, ["cost", "metric", "predicted", "predicted_before", "gp/nll", "gp/points",
                                    "time/gp_s", "time/policy_s", "events"], PER_CONDITION)


def headline(config: Config, task) -> list[tuple[str, str]]:
    return [("cost", "cost"), ("metric", "metric"), ("predicted", "predicted"), ("gp nll", "gp/nll")]


def curves(config: Config, task) -> list[Curve]:
    return controller_curves(task) + [Curve("predicted", "predicted (GP)", "total cost", "dashed")]
