"""Gymnasium MuJoCo steps for a whole batch of environments at once.

Gymnasium's `step` is Python per environment: after the physics it builds the observation,
checks health twice and sums the reward, which on Hopper-v5 costs about as much as the
`mj_step` itself (docs/benchmarks.md, "trpo sampling"). A `Kernel` reproduces one
environment class's step for a batch: the sampler sets each rollout's control and calls
`mj_step(model, data, nstep=frame_skip)` as Gymnasium does, then the kernel computes every
rollout's observation, reward and termination in one NumPy expression on the stacked
`qpos` / `qvel` (and whatever else the observation reads).

Each kernel reads its parameters from the environment instance (`_ctrl_cost_weight`,
`_healthy_z_range`, ...), so an environment made with other keyword arguments is stepped
with them. The result equals Gymnasium's own step bit for bit (tests/test_gym_vector.py
steps both side by side through terminations). Environments without a kernel (Ant,
Humanoid, user environments) are stepped by their own `step`: `kernel_for` returns None.

Gymnasium's `do_simulation` also calls `mj_rnePostConstraint` (cacc, cfrc_int, cfrc_ext);
the supported environments' observations and rewards do not read those fields and the next
`mj_step` does not use them, so the kernels skip it.
"""

from __future__ import annotations

from typing import Protocol, Sequence

import mujoco
import numpy as np


def stack(datas: Sequence[mujoco.MjData], field: str) -> np.ndarray:
    """[B, n] one MjData field of every rollout (copies)."""
    return np.array([getattr(d, field) for d in datas])


class Kernel(Protocol):
    def before(self, datas: Sequence[mujoco.MjData]) -> np.ndarray | None:
        """What the reward needs from before the step (e.g. the x positions [B])."""

    def after(self, datas: Sequence[mujoco.MjData], before, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(observations [B, dO], rewards [B], terminated [B] bool) after the step; u [B, dU]
        the actions as passed to `step` (the control cost uses them unclipped, as Gymnasium)."""


class Forward:
    """Planar locomotion rewarded by forward velocity: HalfCheetah, Hopper, Walker2d, Swimmer (v5).

    reward = w_fwd * (x' - x) / dt + healthy * r_healthy - w_ctrl * |u|^2,
    terminated = not healthy (when the environment terminates when unhealthy),
    obs = (qpos without the root's first `skip` coordinates, qvel clipped to +-clip).
    """

    def __init__(self, env, skip: int, clip: float | None, health: str | None):
        self.dt = float(env.dt)
        self.w_fwd = env._forward_reward_weight
        self.w_ctrl = env._ctrl_cost_weight
        self.skip = skip if env._exclude_current_positions_from_observation else 0
        self.clip = clip
        self.health = health
        if health is not None:
            self.r_healthy = env._healthy_reward
            self.terminate = bool(env._terminate_when_unhealthy)
            self.z_range = env._healthy_z_range
            self.angle_range = env._healthy_angle_range
            self.state_range = getattr(env, "_healthy_state_range", None)

    def before(self, datas):
        return np.array([d.qpos[0] for d in datas])  # the root's x, not the whole qpos

    def healthy(self, qpos: np.ndarray, qvel: np.ndarray) -> np.ndarray:
        """[B] bool: z and the torso angle in range (Hopper: also every other coordinate)."""
        (z_lo, z_hi), (a_lo, a_hi) = self.z_range, self.angle_range
        z, angle = qpos[:, 1], qpos[:, 2]
        ok = (z_lo < z) & (z < z_hi) & (a_lo < angle) & (angle < a_hi)
        if self.health == "hopper":
            s_lo, s_hi = self.state_range
            state = np.concatenate([qpos, qvel], axis=1)[:, 2:]
            ok &= np.all((s_lo < state) & (state < s_hi), axis=1)
        return ok

    def after(self, datas, before, u):
        qpos, qvel = stack(datas, "qpos"), stack(datas, "qvel")
        x_velocity = (qpos[:, 0] - before) / self.dt
        ctrl_cost = self.w_ctrl * np.sum(np.square(u), axis=1)
        velocity = qvel if self.clip is None else np.clip(qvel, -self.clip, self.clip)
        obs = np.concatenate([qpos[:, self.skip:], velocity], axis=1)
        if self.health is None:
            return obs, self.w_fwd * x_velocity - ctrl_cost, np.zeros(len(datas), bool)
        healthy = self.healthy(qpos, qvel)
        reward = (self.w_fwd * x_velocity + healthy * self.r_healthy) - ctrl_cost
        return obs, reward, ~healthy & self.terminate


class InvertedPendulum:
    """InvertedPendulum-v5: reward 1 while |pole angle| <= 0.2 and the observation is finite."""

    def __init__(self, env):
        pass

    def before(self, datas):
        return None

    def after(self, datas, before, u):
        obs = np.concatenate([stack(datas, "qpos"), stack(datas, "qvel")], axis=1)
        terminated = ~np.all(np.isfinite(obs), axis=1) | (np.abs(obs[:, 1]) > 0.2)
        return obs, (~terminated).astype(np.float64), terminated


class InvertedDoublePendulum:
    """InvertedDoublePendulum-v5: alive bonus minus the tip's distance and the links' speeds."""

    def __init__(self, env):
        self.r_healthy = env._healthy_reward

    def before(self, datas):
        return None

    def after(self, datas, before, u):
        qpos, qvel = stack(datas, "qpos"), stack(datas, "qvel")
        tip = np.array([d.site_xpos[0] for d in datas])
        x, y = tip[:, 0], tip[:, 2]
        obs = np.concatenate([qpos[:, :1], np.sin(qpos[:, 1:]), np.cos(qpos[:, 1:]), np.clip(qvel, -10, 10),
                              np.clip(stack(datas, "qfrc_constraint"), -10, 10)[:, :1]], axis=1)
        terminated = y <= 1
        # per row on NumPy scalars, as Gymnasium: a scalar's ** 2 goes through pow(), which can
        # differ from the array square x * x in the last bit
        reward = np.array([self.r_healthy * int(not end) - (0.01 * xi**2 + (yi - 2) ** 2) - (1e-3 * v1**2 + 5e-3 * v2**2)
                           for xi, yi, v1, v2, end in zip(x, y, qvel[:, 1], qvel[:, 2], terminated)])
        return obs, reward, terminated


_KERNELS = {
    # the Gymnasium class (module.name) -> the kernel of an instance
    "gymnasium.envs.mujoco.half_cheetah_v5.HalfCheetahEnv": lambda env: Forward(env, skip=1, clip=None, health=None),
    "gymnasium.envs.mujoco.hopper_v5.HopperEnv": lambda env: Forward(env, skip=1, clip=10.0, health="hopper"),
    "gymnasium.envs.mujoco.walker2d_v5.Walker2dEnv": lambda env: Forward(env, skip=1, clip=10.0, health="walker"),
    "gymnasium.envs.mujoco.swimmer_v5.SwimmerEnv": lambda env: Forward(env, skip=2, clip=None, health=None),
    "gymnasium.envs.mujoco.inverted_pendulum_v5.InvertedPendulumEnv": InvertedPendulum,
    "gymnasium.envs.mujoco.inverted_double_pendulum_v5.InvertedDoublePendulumEnv": InvertedDoublePendulum,
}


def kernel_for(env) -> Kernel | None:
    """The batched step of an unwrapped Gymnasium environment, or None where its class has no
    kernel (the sampler then calls the environment's own `step`). Only the exact classes
    match: a subclass may change the step."""
    make = _KERNELS.get(f"{type(env).__module__}.{type(env).__name__}")
    return None if make is None else make(env)
