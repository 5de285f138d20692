"""reacher2d: a planar two-link arm whose fingertip must reach a target.

State x = [q1, q2, qd1, qd2, px - gx, py - gy, vx, vy] (dX = 8): joint angles and
velocities, the fingertip's offset to the goal and its velocity. Actions are the
two joint torques (dU = 2). The cost follows the reference code's end-effector
cost: a small action penalty plus the l1/l2 distance penalty on the fingertip's
offset, ten times heavier at the last step. Metric: final fingertip distance.
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

from policysearch._lazy import lazy
from policysearch.tasks.base import Condition, Task, check_ranges, l1_l2, load_model

jax = lazy("jax")  # imported on first use (listing tasks does not load JAX)
jnp = lazy("jax.numpy")


@dataclasses.dataclass(frozen=True)
class Reacher2DConfig:
    """Settings of reacher2d. Cost weights follow the reference code's reacher example."""

    T: int = 50  # control steps per episode (2.5 s)
    frame_skip: int = 5  # physics steps (10 ms) per control step
    wu: float = 1e-3  # action penalty weight, per unit torque squared
    wp: float = 1.0  # distance penalty weight
    wp_final: float = 10.0  # multiplier of the distance penalty at the last step
    l1: float = 0.1  # weight of the sqrt (l1-like) part of the distance penalty
    l2: float = 10.0  # weight of the squared part
    alpha: float = 1e-5  # smoothing of the sqrt

    def __post_init__(self):
        check_ranges(self, nonnegative=("wu", "wp", "wp_final", "l1", "l2"), positive=("alpha",))


Q0 = (-0.6, 1.4)  # initial joint angles: elbow bent, fingertip at about (0.38, 0.1)


class Reacher2D(Task):
    name = "reacher2d"
    version = 0
    metric_name = "final distance to target"
    camera = "top"

    def __init__(self, config: Reacher2DConfig = Reacher2DConfig()):
        self.config = config
        self.T = config.T
        self.frame_skip = config.frame_skip
        self.state_labels = ("q1", "q2", "qd1", "qd2", "dx", "dy", "vx", "vy")
        self.obs_idx = np.arange(8)
        self.pos_idx = np.array([0, 1])
        self.vel_idx = np.array([2, 3])
        zero = (0.0, 0.0)
        self.train_conditions = (
            Condition("train0", Q0, zero, goal=(0.15, 0.40)),
            Condition("train1", Q0, zero, goal=(-0.25, 0.30)),
        )
        self.test_conditions = (
            Condition("test0", Q0, zero, goal=(0.35, 0.25)),
            Condition("test1", Q0, zero, goal=(-0.05, 0.45)),
        )

    def make_model(self, condition: Condition) -> mujoco.MjModel:
        return load_model("reacher2d.xml")  # the goal is a mocap body: one model serves all

    def apply_goal(self, model, data, condition):
        data.mocap_pos[0, :2] = condition.goal

    def state(self, phys, condition):
        goal = np.asarray(condition.goal)
        tip, tip_vel = phys.sensordata[:, 0:2], phys.sensordata[:, 3:5]
        return np.concatenate([phys.qpos, phys.qvel, tip - goal, tip_vel], axis=1)

    def cost_terms(self, x: jax.Array, u: jax.Array, t: jax.Array) -> dict[str, jax.Array]:
        c = self.config
        final = jnp.where(t == self.T - 1, c.wp_final, 1.0)
        return {
            "action": c.wu * jnp.sum(u**2),
            "distance": c.wp * final * l1_l2(x[4:6], c.l1, c.l2, c.alpha),
        }

    def metric(self, X, U, condition):
        return np.linalg.norm(X[:, -1, 4:6], axis=-1)
