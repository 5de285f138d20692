"""Rollouts of policies in MuJoCo, behind an interface other backends implement.

A `Sampler` turns (task, policy, conditions, n, key) into `Trajectories`: n
rollouts from each condition's initial state. The policy is any callable
u [M, N, dU] = policy(t, x [M, N, dX], noise [M, N, dU]), so linear-Gaussian
controllers (one per condition), neural-network policies and open-loop plans
all sample through the same code. All randomness comes from `key`: the action
noise is drawn up front, so the same key gives the same rollouts.

`LockstepSampler` advances all M*N rollouts together, one control step at a
time: actions for the whole batch are one batched matrix product, and MuJoCo
steps each rollout `frame_skip` times (optionally on a thread pool; MuJoCo
releases the GIL while stepping). A Ray or MJX backend implements the same
`sample` method.
"""

from __future__ import annotations

import dataclasses
import logging
from concurrent.futures import ThreadPoolExecutor
from typing import Literal, NamedTuple, Protocol, Sequence

import jax
import mujoco
import numpy as np

from policysearch.lingauss import LinearGaussian
from policysearch.tasks.base import Condition, Physics, Task


LOG = logging.getLogger("policysearch.mujoco")


def _mujoco_warning(message: str) -> None:
    LOG.debug("%s", message.strip())


# MuJoCo prints each warning (e.g. "Nan, Inf or huge value in QACC") to the terminal, on top
# of the progress bar. The sampler reads the same warnings from MjData.warning and reports
# them as diverged rollouts in the metrics' events, so the text goes to Python logging.
mujoco.set_mju_user_warning(_mujoco_warning)

UNSTABLE_WARNINGS = (
    mujoco.mjtWarning.mjWARN_BADQACC,  # MuJoCo reset the simulation
    mujoco.mjtWarning.mjWARN_BADQVEL,
    mujoco.mjtWarning.mjWARN_BADQPOS,
    mujoco.mjtWarning.mjWARN_BADCTRL,  # a command over 1e10 (or NaN): MuJoCo zeroed it
)
"""MuJoCo warnings that mark a rollout as diverged."""

RECORD_SPEC = mujoco.mjtState.mjSTATE_INTEGRATION
"""What record=True saves each step: everything mj_step reads, warm start included, so a
restored state continues exactly as the original rollout (needed for branch rollouts)."""


class Trajectories(NamedTuple):
    """Sampled rollouts, M conditions by N samples."""

    X: np.ndarray  # [M, N, T, dX] states
    U: np.ndarray  # [M, N, T, dU] commanded actions
    diverged: np.ndarray  # [M, N] bool: non-finite or exploding state, or MuJoCo instability
    physics: np.ndarray | None = None  # [M, N, T, nstate] MuJoCo states, RECORD_SPEC (record=True only)

    @property
    def num_rollouts(self) -> int:
        return int(self.diverged.size)


class Policy(Protocol):
    def __call__(self, t: int, x: np.ndarray, noise: np.ndarray) -> np.ndarray:
        """u [M, N, dU] from the time step, states x [M, N, dX] and unit noise [M, N, dU]."""


class Sampler(Protocol):
    def sample(
        self, task: Task, policy: Policy, conditions: Sequence[Condition], n: int, key: jax.Array,
        record: bool = False,
    ) -> Trajectories:
        """n rollouts per condition; record=True also keeps MuJoCo's full physics state per step."""


class LinearGaussianPolicy:
    """One linear-Gaussian controller per condition, as a sampler policy."""

    def __init__(self, ctrl: LinearGaussian):
        # ctrl arrays are stacked over conditions: K [M, T, dU, dX] ...
        self.K = np.asarray(ctrl.K)
        self.k = np.asarray(ctrl.k)
        self.L = np.asarray(ctrl.chol_S)

    def __call__(self, t, x, noise):
        return (
            np.einsum("mux,mnx->mnu", self.K[:, t], x)
            + self.k[:, t, None, :]
            + np.einsum("muv,mnv->mnu", self.L[:, t], noise)
        )


@dataclasses.dataclass(frozen=True)
class SamplerConfig:
    """How rollouts are run."""

    backend: Literal["lockstep"] = "lockstep"  # room for "ray" and "mjx" backends
    threads: int = 1  # MuJoCo stepping threads for the lockstep backend (1: no pool)


class LockstepSampler:
    """All rollouts advance one control step at a time, actions batched."""

    def __init__(self, config: SamplerConfig = SamplerConfig()):
        if config.threads < 1:
            raise ValueError(f"sampler threads must be >= 1, got {config.threads}")
        self.config = config
        self._pool = ThreadPoolExecutor(config.threads) if config.threads > 1 else None
        self._datas: dict[tuple[int, int], list[mujoco.MjData]] = {}

    def _data(self, model: mujoco.MjModel, slot: int, count: int) -> list[mujoco.MjData]:
        """count MjData of `model` reserved for condition slot `slot` (conditions may share a model)."""
        pool = self._datas.setdefault((id(model), slot), [])
        while len(pool) < count:
            pool.append(mujoco.MjData(model))
        return pool[:count]

    def sample(self, task, policy, conditions, n, key, record=False) -> Trajectories:
        M, T, dX, dU = len(conditions), task.T, task.dX, task.dU
        spec = RECORD_SPEC
        noise = np.asarray(jax.random.normal(key, (M, n, T, dU)))
        models = [task.model(c) for c in conditions]
        datas = [self._data(m, i, n) for i, m in enumerate(models)]
        jobs = [(models[i], datas[i][j]) for i in range(M) for j in range(n)]
        for i, c in enumerate(conditions):
            for d in datas[i]:
                task.reset(models[i], d, c)

        X = np.zeros((M, n, T, dX))
        U = np.zeros((M, n, T, dU))
        alive = np.ones((M, n), bool)
        physics = None
        if record:
            physics = np.zeros((M, n, T, mujoco.mj_stateSize(models[0], spec)))

        def read_physics(t):
            for idx, (model, d) in enumerate(jobs):
                mujoco.mj_getState(model, d, physics[idx // n, idx % n, t], spec)
        bad = [int(w) for w in UNSTABLE_WARNINGS]

        def read_state() -> np.ndarray:
            x = np.empty((M, n, dX))
            for i, c in enumerate(conditions):
                x[i] = task.state(Physics.of(datas[i]), c)
            return x

        def step(job_u):
            (model, d), u, live = job_u
            if live:
                d.ctrl[:] = u
                mujoco.mj_step(model, d, nstep=task.frame_skip)
                mujoco.mj_forward(model, d)  # sensors and sites at the new state

        x = read_state()
        for t in range(T):
            ok = np.all(np.isfinite(x), -1) & np.all(np.abs(x) < task.max_abs_state, -1)
            alive &= ok
            X[:, :, t] = np.where(alive[..., None], x, X[:, :, max(t - 1, 0)])
            if record:
                read_physics(t)
            if t == T - 1:
                break
            u = policy(t, X[:, :, t], noise[:, :, t])
            U[:, :, t] = np.where(alive[..., None], u, 0.0)
            work = list(zip(jobs, U[:, :, t].reshape(M * n, dU), alive.reshape(-1)))
            if self._pool is None:
                for w in work:
                    step(w)
            else:
                list(self._pool.map(step, work))
            for idx, (_, d) in enumerate(jobs):
                if any(d.warning[w].number > 0 for w in bad):
                    alive.flat[idx] = False
            x = read_state()
        u = policy(T - 1, X[:, :, T - 1], noise[:, :, T - 1])
        U[:, :, T - 1] = np.where(alive[..., None], u, 0.0)
        return Trajectories(X, U, ~alive, physics)


def make_sampler(config: SamplerConfig) -> Sampler:
    """The sampler for a config (only the lockstep backend exists so far)."""
    if config.backend != "lockstep":
        raise ValueError(f"unknown sampler backend {config.backend!r}; valid: lockstep")
    return LockstepSampler(config)
