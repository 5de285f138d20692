"""`gps-known`: guided policy search with the simulator as a known model (Levine & Koltun 2013,
"Guided policy search", and 2014, "Learning complex neural network policies with trajectory
optimization"; docs/maths.md sec. 3.6).

Paper 2's recipe is to optimize trajectories from a demonstration with the known dynamics,
train the network on samples around them, and reoptimize the trajectories so that they agree
with the network. Here that is `gps` (the constrained variant, as in Levine & Koltun 2014 and
Levine & Abbeel 2014's Algorithm 1) with two changes:

1. before the first samples, each condition's initial controller (the task's own, e.g. the
   walker's stabilized demonstration; else `lqr`'s) is rolled out in the model and improved
   by `plan_iterations` of iLQR (`policysearch.ilqr`); the plan with the backward pass's
   feedback around it, u = U + K (x - X), becomes the controller, with the initial
   controller's covariance. With plan_iterations 0 (the default) the initial controller is
   kept as it is: the backward pass's feedback of the raw task cost is not the
   demonstration's stabilizing feedback (on the walker its noisy rollouts fell in 35% of 40
   against 5% for the demonstration's own);
2. every iteration the C-step's dynamics are MuJoCo's derivatives, not a fit to the
   samples: along each controller's noise-free rollout (`linearize="mean"`), or at the
   samples' own states, averaged, with their residuals' covariance as the dynamics' noise
   (`linearize="samples"`; `ilqr.known_dynamics`).

The samples (the network's training data and the cost expansion's points) are rollouts of
the controllers, counted in `samples` and `env_steps` as for `gps`; the model's own rollouts
(the initial plans, the mean rollouts linearized each iteration) are counted in
`model_steps`. The network alone is measured by `evaluate`, as for `gps`.
"""

from __future__ import annotations

import time
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from policysearch import ilqr, lingauss
from policysearch.algos import gps
from policysearch.config import GPSKnownConfig as Config
from policysearch.dynamics import LinearDynamics
from policysearch.lingauss import LinearGaussian

NEEDS = ("cost", "model")
Error = gps.Error
EVAL_SPLITS = gps.EVAL_SPLITS
policy, eval_policy, evaluate, memory_bytes = gps.policy, gps.eval_policy, gps.evaluate, gps.memory_bytes


class State(NamedTuple):
    """`gps`'s state and the model's step count (a pytree; the checkpoint)."""

    iteration: jax.Array
    key: jax.Array
    samples: jax.Array
    env_steps: jax.Array
    traj: object  # local_lqr.TrajState
    policy: object  # policy.PolicyParams
    opt_state: tuple
    lam: jax.Array  # [M, T]
    buffer: object  # guided.SampleBuffer
    model_steps: jax.Array  # [] int, control steps simulated in the model (not samples)


def _gps_state(state: State) -> gps.State:
    return gps.State(*state[:-1])


def _plants(config: Config, task) -> list[ilqr.Plant]:
    # built once per process per setting (the state is only arrays)
    cache = task.__dict__.setdefault("_gps_known_plants", {})
    key = (config.planner,)
    if key not in cache:
        cache[key] = [ilqr.Plant(task, c, config.planner) for c in task.train_conditions]
    return cache[key]


def _mean_rollout(plant: ilqr.Plant, ctrl: LinearGaussian) -> ilqr.Trajectory:
    T, dU = ctrl.k.shape
    return plant.rollout(np.zeros((T, dU)), policy=lambda t, x: ctrl.K[t] @ x + ctrl.k[t])


def _as_controller(plant: ilqr.Plant, traj: ilqr.Trajectory, K_s: np.ndarray, G: np.ndarray,
                   S: np.ndarray) -> LinearGaussian:
    """u = U + J K_s G^+ (x - X) (`ilqr.controller_gains`) with covariance S [T, dU, dU]."""
    K, k = ilqr.controller_gains(plant, traj, K_s, G)
    return jax.tree.map(np.asarray, lingauss.from_covariance(K, k, S))


def init(config: Config, task, key: jax.Array) -> State:
    base = gps.init(config, task, key)
    if config.plan_iterations == 0:  # the task's initial controllers as they are (docs/design.md)
        return State(*base, model_steps=jnp.asarray(0))
    ctrls, steps = [], 0
    for m, plant in enumerate(_plants(config, task)):
        c0 = jax.tree.map(lambda a: np.asarray(a[m]), base.traj.ctrl)
        S0 = np.einsum("tij,tkj->tik", c0.chol_S, c0.chol_S)
        start = _mean_rollout(plant, c0)
        res = ilqr.optimize(plant, start.V, config.plan_iterations)
        steps += task.T + res.model_steps
        if res.reason == "diverged":  # the initial controller's mean rollout leaves the model's range: kept
            ctrls.append(c0)
            continue
        gains, G = ilqr.feedback(plant, res.traj)  # from mu_init: a plan stopped past mu_max has ~no feedback there
        if gains.ok:
            ctrls.append(_as_controller(plant, res.traj, gains.K, G, S0))
        else:  # no positive-definite feedback at any mu: the initial gains around the plan
            k = res.traj.U - np.einsum("tux,tx->tu", c0.K, res.traj.X)
            ctrls.append(jax.tree.map(np.asarray, lingauss.from_covariance(c0.K, k, S0)))
    ctrl = jax.device_put(LinearGaussian(*(np.stack(p) for p in zip(*ctrls))))
    traj = base.traj._replace(ctrl=ctrl, prev_ctrl=ctrl)
    return State(*base._replace(traj=traj), model_steps=jnp.asarray(steps))


def collect(config: Config, task, state: State, sampler, key: jax.Array):
    """config.samples rollouts of each controller; with linearize="samples" their MuJoCo
    states too (the linearization's points)."""
    return sampler.sample(task, policy(config, state, task), task.train_conditions, config.samples, key,
                          record=config.linearize == "samples")


def _sample_trajectories(batch, m: int) -> list[ilqr.Trajectory]:
    """Condition m's samples that did not diverge, as the planner's trajectories."""
    if batch.physics is None:
        raise Error("gps-known with linearize='samples' needs the samples' MuJoCo states; this sampler did not "
                    "record them (record=True)")
    T = batch.X.shape[2]
    return [ilqr.Trajectory(batch.X[m, n], batch.U[m, n], batch.U[m, n], batch.physics[m, n], np.zeros(T), False)
            for n in range(batch.X.shape[1]) if not batch.diverged[m, n]]


def known_dynamics(config: Config, task, state: State, batch=None) -> tuple[LinearDynamics, int]:
    """MuJoCo's linearization, stacked [M, ...], and the model steps it took: along every
    controller's mean (linearize="mean"), or at the samples' states (linearize="samples";
    the batch's recorded physics; no model rollout, so no model steps)."""
    dyns, steps = [], 0
    for m, plant in enumerate(_plants(config, task)):
        ctrl = jax.tree.map(lambda a: np.asarray(a[m]), state.traj.ctrl)
        at = _sample_trajectories(batch, m) if config.linearize == "samples" and batch is not None else []
        if not at:  # the mean (also where every sample diverged)
            at, steps = [_mean_rollout(plant, ctrl)], steps + task.T
        dyns.append(ilqr.known_dynamics(plant, at, config.dyn_noise))
    return LinearDynamics(*(np.stack(p) for p in zip(*dyns))), steps


def step(config: Config, task, state: State, batch) -> tuple[State, dict]:
    t0 = time.perf_counter()
    known, steps = known_dynamics(config, task, state, batch)
    t_dyn = time.perf_counter() - t0
    new, metrics = gps.step(config, task, _gps_state(state), batch, known=jax.device_put(known))
    model_steps = int(state.model_steps) + steps
    metrics["model_steps"] = model_steps
    metrics["time/derivatives_s"] = t_dyn
    return State(*new, model_steps=jnp.asarray(model_steps)), metrics


def columns(config: Config, task) -> list[str]:
    return gps.columns(config, task) + ["model_steps", "time/derivatives_s"]


def headline(config: Config, task) -> list[tuple[str, str]]:
    return gps.headline(config, task)


def curves(config: Config, task):
    return gps.curves(config, task)
