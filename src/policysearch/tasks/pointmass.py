"""pointmass: a ball on a plane pushed to the origin from different starts.

State x = [px, py, vx, vy] (dX = 4), the policy sees all of it; actions are forces along x
and y (dU = 2). Cost: quadratic in position (ten times heavier at the last step), velocity
and force. Conditions differ only in the start, so a single stationary controller can
solve them all: the smallest check that guided policy search generalizes to test starts.
Metric: final distance to the origin.
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

from policysearch._lazy import lazy
from policysearch.tasks.base import Condition, Task, check_ranges, load_model

jax = lazy("jax")  # imported on first use (listing tasks does not load JAX)
jnp = lazy("jax.numpy")


@dataclasses.dataclass(frozen=True)
class PointMassConfig:
    """Settings of pointmass."""

    T: int = 50  # control steps per episode (2.5 s)
    frame_skip: int = 5  # physics steps (10 ms) per control step
    wp: float = 1.0  # position penalty per m^2
    wp_final: float = 10.0  # multiplier of the position penalty at the last step
    wv: float = 0.1  # velocity penalty per (m/s)^2
    wu: float = 1e-3  # force penalty per N^2

    def __post_init__(self):
        check_ranges(self, nonnegative=("wp", "wp_final", "wv", "wu"))


TRAIN_STARTS = ((0.5, 0.3), (-0.4, 0.5), (-0.3, -0.5), (0.4, -0.4))
TEST_STARTS = ((0.3, -0.45), (-0.5, -0.2), (0.45, 0.45), (-0.1, 0.55))


class PointMass(Task):
    name = "pointmass"
    version = 0
    metric_name = "final distance to the origin"
    camera = "top"
    state_is_qpos_qvel = True

    def __init__(self, config: PointMassConfig = PointMassConfig()):
        self.config = config
        self.T = config.T
        self.frame_skip = config.frame_skip
        self.state_labels = ("px", "py", "vx", "vy")
        self.obs_idx = np.arange(4)
        self.pos_idx = np.array([0, 1])
        self.vel_idx = np.array([2, 3])
        zero = (0.0, 0.0)
        self.train_conditions = tuple(Condition(f"train{i}", q, zero) for i, q in enumerate(TRAIN_STARTS))
        self.test_conditions = tuple(Condition(f"test{i}", q, zero) for i, q in enumerate(TEST_STARTS))

    def make_model(self, condition: Condition) -> mujoco.MjModel:
        return load_model("pointmass.xml")

    def state(self, phys, condition):
        return np.concatenate([phys.qpos, phys.qvel], axis=1)

    def cost_terms(self, x: jax.Array, u: jax.Array, t: jax.Array) -> dict[str, jax.Array]:
        c = self.config
        final = jnp.where(t == self.T - 1, c.wp_final, 1.0)
        return {
            "position": c.wp * final * jnp.sum(x[:2] ** 2),
            "velocity": c.wv * jnp.sum(x[2:] ** 2),
            "action": c.wu * jnp.sum(u**2),
        }

    def metric(self, X, U, condition):
        return np.linalg.norm(X[:, -1, :2], axis=-1)
