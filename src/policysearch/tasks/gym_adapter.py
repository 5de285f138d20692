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

Two ways to run it:
- the single-env API (`reset`, `step`, `get_state`, `set_state`) on `GymTask.env`;
- `policysearch.sampler.LockstepSampler.sample(task, policy, conditions, n, key)`, like
  the project's own tasks. For the sampler a GymTask is: X = the observation (dX = dO),
  T steps (Gymnasium's TimeLimit replaced by T), dU actions, and conditions that are
  seeds of the environment's reset noise (`GymCondition`; `conditions("train")`,
  `condition(seed)`). The sampler keeps one unwrapped environment per rollout (`make_env`),
  resets each with its condition's seed (`reset_env`) or restores a saved state
  (`restore`), and steps them with Gymnasium's own `step`, so rewards and terminations
  are Gymnasium's.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import NamedTuple

import mujoco
import numpy as np

from policysearch.errors import InputError

STATE_SPEC = mujoco.mjtState.mjSTATE_INTEGRATION


class GymStep(NamedTuple):
    obs: np.ndarray  # [dO]
    reward: float
    terminated: bool  # the environment's own termination (e.g. the hopper fell)
    truncated: bool  # reached T steps
    info: dict


class NotMujocoError(InputError):
    pass


@dataclasses.dataclass(frozen=True)
class GymCondition:
    """A Gymnasium initial state: the seed of `env.reset(seed=...)` (which draws the reset noise)."""

    name: str
    seed: int


TEST_SEED_OFFSET = 10_000  # test conditions' seeds start here, train conditions' at 0


class GymTask:
    """A Gymnasium MuJoCo environment with exact state save/restore."""

    metric_name = "episode return"  # the sampler's rewards summed (`sampler.episode_metric`)
    extra_metric_names: tuple[str, ...] = ()
    max_abs_state = float("inf")  # the sampler flags non-finite observations and MuJoCo instabilities only

    def metric_extras(self, X, U, condition) -> dict:
        """No secondary metrics: a Gymnasium task's measure is its return."""
        return {}

    def __init__(self, env_id: str, T: int | None = None, train: int = 4, test: int = 4):
        """env_id: a Gymnasium MuJoCo id; T: steps per episode (default: the id's time limit);
        train, test: how many reset seeds make the train and test conditions."""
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
        self.T = int(T if T is not None else env.spec.max_episode_steps or 1000)
        if self.T < 1:
            raise ValueError(f"T for gym:{env_id} must be >= 1, got {self.T}")
        self.train_conditions = tuple(self.condition(s) for s in range(train))
        self.test_conditions = tuple(self.condition(TEST_SEED_OFFSET + s) for s in range(test))
        self.model: mujoco.MjModel = self.env.model
        self.data: mujoco.MjData = self.env.data
        self.action_low = np.asarray(self.env.action_space.low, np.float64)
        self.action_high = np.asarray(self.env.action_space.high, np.float64)
        self.t = 0

    @functools.cached_property
    def kernel(self):
        """The batched step of this environment (`gym_vector.kernel_for`), None where there
        is none: the sampler then calls each environment's own `step`."""
        from policysearch.tasks.gym_vector import kernel_for

        return kernel_for(self.env)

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

    @property
    def dX(self) -> int:
        """The sampler's state is the observation."""
        return self.dO

    # ----- conditions and environments for the sampler -----
    @staticmethod
    def condition(seed: int) -> GymCondition:
        """The initial state `env.reset(seed=seed)` draws."""
        return GymCondition(f"seed{seed}", int(seed))

    def conditions(self, split: str = "train") -> tuple[GymCondition, ...]:
        if split not in ("train", "test"):
            raise ValueError(f"unknown condition split {split!r}; valid: train, test")
        return self.train_conditions if split == "train" else self.test_conditions

    def make_env(self):
        """A new unwrapped environment of this id (the sampler keeps one per rollout)."""
        import gymnasium as gym

        return gym.make(self.env_id).unwrapped

    @staticmethod
    def reset_env(env, condition: GymCondition) -> np.ndarray:
        """Resets env to the condition's initial state; returns the observation."""
        obs, _ = env.reset(seed=condition.seed)
        return np.asarray(obs, np.float64)

    @staticmethod
    def restore(env, state: np.ndarray) -> np.ndarray:
        """Puts env in a saved MuJoCo integration state [nstate] (no step counter); returns the
        observation there. The derived quantities are recomputed as after Gymnasium's own step."""
        mujoco.mj_setState(env.model, env.data, np.asarray(state, np.float64), STATE_SPEC)
        mujoco.mj_forward(env.model, env.data)
        mujoco.mj_rnePostConstraint(env.model, env.data)  # cfrc_ext etc., which some observations use
        return np.asarray(env._get_obs(), np.float64)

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
        return self.restore(self.env, state[1:])

    def describe(self) -> dict:
        return {
            "id": self.id, "dX": self.dX, "dO": self.dO, "dU": self.dU, "T": self.T, "dt": self.dt,
            "train": len(self.train_conditions), "test": len(self.test_conditions), "metric": "episode return",
        }

    def close(self) -> None:
        self.env.close()


def make(env_id: str) -> GymTask:
    return GymTask(env_id)
