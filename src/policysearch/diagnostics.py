"""Checks that run tasks' controllers through the sampler (task modules must not import the sampler).

- `check_demo`: how often a stabilized demonstration falls or goes a distance from noisy
  starts (scripts/make_demo.py stores its result with the demonstration; the slow
  locomotion test asserts on it).
"""

from __future__ import annotations

import jax
import mujoco
import numpy as np

from policysearch.sampler import LinearGaussianPolicy, LockstepSampler
from policysearch.tasks.base import Condition
from policysearch.tasks.demo import tracking_controller


def check_demo(task, X: np.ndarray, U: np.ndarray, K: np.ndarray, starts: int = 50, samples: int = 2,
               state_std: float = 0.01, action_std: float = 0.05, seed: int = 0, far: float = 3.0) -> dict:
    """Rollouts of a stabilized demonstration u = U + K (x - X) + noise through the lockstep sampler.

    `starts` initial states perturb the task's first training pose by Gaussian noise of std
    state_std in every degree of freedom (through mj_integratePos: a free joint's quaternion
    stays a unit one) and in every velocity; each runs `samples` rollouts with action noise of
    std action_std. X [T, dX], U [T, dU], K [T, dU, dX]; a `CanFall` task whose x_0 is the
    forward position (walker, humanoid-run).
    Returns the fraction that fell, the fraction that went `far` m forward without falling
    (key "walked_<far>m"), and distances.
    """
    rng = np.random.default_rng(seed)
    home = task.train_conditions[0]
    model = task.model(home)
    conds = []
    for i in range(starts):
        q = np.asarray(home.qpos, float).copy()
        mujoco.mj_integratePos(model, q, state_std * rng.normal(size=model.nv), 1.0)
        v = np.asarray(home.qvel, float) + state_std * rng.normal(size=model.nv)
        conds.append(Condition(f"check{i}", tuple(q.tolist()), tuple(v.tolist())))
    ctrl = tracking_controller(X, U, K, action_std)
    policy = LinearGaussianPolicy.shared(ctrl, starts)
    traj = LockstepSampler().sample(task, policy, conds, samples, jax.random.PRNGKey(seed))
    Xs = traj.X.reshape(-1, task.T, task.dX)
    fell, dist = task.fell(Xs), Xs[:, -1, 0] - Xs[:, 0, 0]
    return {
        "rollouts": int(len(Xs)),
        "state_std": state_std,
        "action_std": action_std,
        "fell": float(fell.mean()),
        f"walked_{far:g}m": float(np.mean(~fell & (dist >= far))),
        "distance_mean_not_fallen": float(np.mean(dist[~fell])) if (~fell).any() else float("nan"),
        "distance_min": float(dist.min()),
        "nominal_distance": float(X[-1, 0] - X[0, 0]),
    }
