"""Any Gymnasium MuJoCo environment as a reward-only task: `make("gym:Hopper-v5")`.

Trust-region and other black-box methods need only observations, actions,
rewards and terminations, plus (for vine rollouts) the ability to save the
simulator at a state and branch from it. `GymTask` wraps the *unwrapped*
Gymnasium `MujocoEnv` and saves/restores MuJoCo's integration state
(`mjSTATE_INTEGRATION`: time, qpos, qvel, activations, warm start, controls,
mocap, user data, plugin state), so a branch restored from a saved state
continues bit-for-bit as the original rollout would. The episode step counter
is part of the saved state; Gymnasium's TimeLimit is replaced by `T`.

It has no differentiable cost: algorithms that need l(x, u, t) (lqr, GPS)
reject it with a clear error.
"""

from __future__ import annotations

from typing import NamedTuple

import mujoco
import numpy as np

STATE_SPEC = mujoco.mjtState.mjSTATE_INTEGRATION


class GymStep(NamedTuple):
    obs: np.ndarray  # [dO]
    reward: float
    terminated: bool  # the environment's own termination (e.g. the hopper fell)
    truncated: bool  # reached T steps
    info: dict


class NotMujocoError(ValueError):
    pass


class GymTask:
    """A Gymnasium MuJoCo environment with exact state save/restore."""

    def __init__(self, env_id: str):
        import gymnasium as gym
        from gymnasium.envs.mujoco import MujocoEnv

        try:
            env = gym.make(env_id)
        except gym.error.Error as e:
            raise NotMujocoError(f"unknown Gymnasium id gym:{env_id} ({e}); valid: Gymnasium MuJoCo ids such as "
                                 "Hopper-v5, Walker2d-v5, Swimmer-v5, HalfCheetah-v5") from None
        if not isinstance(env.unwrapped, MujocoEnv):
            env.close()
            raise NotMujocoError(
                f"gym:{env_id} is not a MuJoCo environment; valid: Gymnasium MuJoCo ids such as "
                "Hopper-v5, Walker2d-v5, Swimmer-v5, HalfCheetah-v5"
            )
        self.env_id = env_id
        self.env = env.unwrapped
        self.T = int(env.spec.max_episode_steps or 1000)
        self.model: mujoco.MjModel = self.env.model
        self.data: mujoco.MjData = self.env.data
        self.action_low = np.asarray(self.env.action_space.low, np.float64)
        self.action_high = np.asarray(self.env.action_space.high, np.float64)
        self.t = 0

    @property
    def id(self) -> str:
        return f"gym:{self.env_id}"

    @property
    def dt(self) -> float:
        return float(self.env.dt)

    @property
    def dU(self) -> int:
        return int(self.env.action_space.shape[0])

    @property
    def dO(self) -> int:
        return int(self.env.observation_space.shape[0])

    def reset(self, seed: int | None = None) -> np.ndarray:
        obs, _ = self.env.reset(seed=seed)
        self.t = 0
        return np.asarray(obs, np.float64)

    def step(self, action: np.ndarray) -> GymStep:
        obs, reward, terminated, _, info = self.env.step(np.asarray(action, np.float64))
        self.t += 1
        return GymStep(np.asarray(obs, np.float64), float(reward), bool(terminated), self.t >= self.T, info)

    def get_state(self) -> np.ndarray:
        """[1 + nstate] the step counter, then MuJoCo's integration state."""
        s = np.empty(mujoco.mj_stateSize(self.model, STATE_SPEC))
        mujoco.mj_getState(self.model, self.data, s, STATE_SPEC)
        return np.concatenate([[self.t], s])

    def set_state(self, state: np.ndarray) -> np.ndarray:
        """Restores a state from get_state(); returns the observation there."""
        state = np.asarray(state, np.float64)
        expected = 1 + mujoco.mj_stateSize(self.model, STATE_SPEC)
        if state.shape != (expected,):
            raise ValueError(f"state for {self.id} must have shape ({expected},), got {state.shape}")
        self.t = int(state[0])
        mujoco.mj_setState(self.model, self.data, state[1:], STATE_SPEC)
        mujoco.mj_forward(self.model, self.data)
        return np.asarray(self.env._get_obs(), np.float64)

    def describe(self) -> dict:
        return {
            "id": self.id, "dX": "-", "dO": self.dO, "dU": self.dU, "T": self.T, "dt": self.dt,
            "train": "-", "test": "-", "metric": "episode return",
        }

    def close(self) -> None:
        self.env.close()


def make(env_id: str) -> GymTask:
    return GymTask(env_id)
