"""Rollouts of policies in MuJoCo, behind an interface other backends are meant to implement.

A `Sampler` turns (task, policy, conditions, n, key) into `Trajectories`: n
rollouts from each of M conditions' initial states, or, for branch ("vine")
rollouts, from saved MuJoCo states (`start`, as recorded with record=True) at a
time index `start_t` for `horizon` steps.

Tasks: the project's MuJoCo tasks (`tasks.base.Task`: X is the task's state, a
rollout of T states takes T - 1 steps, the last action is recorded for the cost
l(x, u, t) but not applied; they have no rewards) and Gymnasium MuJoCo ids
(`tasks.gym_adapter.GymTask`: X is the observation, conditions are reset seeds,
a rollout of T steps applies all T actions exactly as a Gymnasium episode does,
with Gymnasium's rewards and terminations; the observation after the last step
is not kept).

Policies: any callable u [M, N, dU] = policy(t, x [M, N, dX], noise [M, N, dU]),
called once per time step for the whole batch; t is the absolute time index
(start_t + k at the k-th step of a branch rollout), noise is unit Gaussian. The
sampler makes no other assumption about the policy: linear-Gaussian controllers
(one per condition, `LinearGaussianPolicy`), neural networks, open-loop plans and
policies with per-sample parameters (which index them by the [M, N] layout: row m
is conditions[m], column j its j-th rollout, e.g. an action sequence A [M, N, T, dU]
played as A[:, :, t]) all sample through the same code. Rows of stopped rollouts
(diverged or terminated) are still passed to the policy; their actions are replaced by 0.
A policy with `rowwise = True` (the same function of every row, as trpo's NumPy network)
is instead called on the running rows only, x [K, dX] and noise [K, dU].

Randomness: the action noise is `noise` when the caller supplies it ([M, N, horizon,
dU], e.g. one draw shared by K branches from one state: common random numbers), and
otherwise is drawn up front from `key` (`unit_noise(key, (M, N, horizon, dU))`: NumPy's
PCG64 seeded with the key's words, which needs no XLA compilation on a cold start), so the
same key gives the same rollouts. Nothing else is random: Gymnasium's reset
noise is fixed by the condition's seed.

`LockstepSampler` advances all M*N rollouts together, one control step at a
time: one batched policy call per step, then MuJoCo (or Gymnasium's `step`)
advances each rollout (optionally on a thread pool; MuJoCo releases the GIL while
stepping). Ray (rollouts spread over processes or machines) and MJX (rollouts
batched on an accelerator) backends are planned, not implemented:
`SamplerConfig.backend` accepts only "lockstep" today. The interface is designed
for them: a sample is a pure function of (task, policy, conditions, n, noise or key,
start states), the policy sees only batched arrays, and everything comes back as
arrays in `Trajectories`.
"""

from __future__ import annotations

import logging
import operator
from concurrent.futures import ThreadPoolExecutor
from typing import NamedTuple, Protocol, Sequence

import jax
import mujoco
import numpy as np

from policysearch.config import SamplerConfig
from policysearch.lingauss import LinearGaussian
from policysearch.tasks.base import Condition, Physics, Task
from policysearch.tasks.gym_adapter import GymCondition, GymTask


LOG = logging.getLogger("policysearch.mujoco")


def _mujoco_warning(message: str) -> None:
    LOG.debug("%s", message.strip())


# MuJoCo prints each warning (e.g. "Nan, Inf or huge value in QACC") to the terminal, on top
# of the progress bar. The sampler reads the same warnings from MjData.warning and reports
# them as diverged rollouts in the metrics' events, so the text goes to Python logging.
mujoco.set_mju_user_warning(_mujoco_warning)

_NUMBER = operator.attrgetter("number")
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
    """Sampled rollouts, M conditions by N samples, over H time steps (H = T, or a branch's horizon).

    Step k of a rollout is time start_t + k. A rollout stops when it diverges (`diverged`)
    or when the task terminates it (`done`: Gymnasium's `terminated`, e.g. the hopper fell);
    from then on its state is held (a terminated rollout holds the terminal observation),
    its actions and rewards are 0. `valid` says which steps are real: valid[..., k] is True
    while the rollout was running at step k (X[..., k] a state it reached, U[..., k] the
    action it took, rewards[..., k] that action's reward), so `lengths` = valid.sum(-1) are
    the episode lengths. A rollout that neither diverged nor was terminated ran all H steps
    (truncated by the time limit). Diverged rollouts' values at and after the divergence are
    not meaningful; algorithms drop them.
    """

    X: np.ndarray  # [M, N, H, dX] states (Gymnasium tasks: observations)
    U: np.ndarray  # [M, N, H, dU] commanded actions
    diverged: np.ndarray  # [M, N] bool: non-finite or exploding state, or MuJoCo instability
    physics: np.ndarray | None = None  # [M, N, H, nstate] MuJoCo states, RECORD_SPEC (record=True only)
    rewards: np.ndarray | None = None  # [M, N, H] Gymnasium's reward of U[..., k] in X[..., k]; None: a cost task
    done: np.ndarray | None = None  # [M, N] bool: terminated by the task (never for the project's tasks)
    valid: np.ndarray | None = None  # [M, N, H] bool: the rollout was running at step k (see above)
    # [M, N, dX] Gymnasium tasks: the observation after each rollout's last action, the state a
    # rollout cut by the horizon or the step budget is bootstrapped from (None: the project's tasks)
    final: np.ndarray | None = None

    @property
    def num_rollouts(self) -> int:
        return int(self.diverged.size)

    @property
    def lengths(self) -> np.ndarray:
        """[M, N] steps each rollout ran (all H where `valid` is not given)."""
        if self.valid is None:
            return np.full(self.diverged.shape, self.X.shape[2])
        return self.valid.sum(-1)


def episode_metric(task, traj: Trajectories, m: int, condition) -> np.ndarray:
    """The headline metric [N] of row m of traj: the episode return for tasks with rewards
    (Gymnasium's), else the task's own `metric` of the states and actions."""
    if traj.rewards is not None:
        valid = traj.valid[m] if traj.valid is not None else np.ones(traj.rewards[m].shape, bool)
        return np.sum(np.where(valid, traj.rewards[m], 0.0), axis=-1)
    return np.asarray(task.metric(traj.X[m], traj.U[m], condition))


class Policy(Protocol):
    def __call__(self, t: int, x: np.ndarray, noise: np.ndarray) -> np.ndarray:
        """u [M, N, dU] from the time step, states x [M, N, dX] and unit noise [M, N, dU]."""


class Sampler(Protocol):
    def sample(
        self, task: Task | GymTask, policy: Policy, conditions: Sequence[Condition | GymCondition], n: int,
        key: jax.Array | None, record: bool = False, *, start: np.ndarray | None = None, start_t: int = 0,
        horizon: int | None = None, noise: np.ndarray | None = None, budget: int | None = None,
    ) -> Trajectories:
        """n rollouts per condition; record=True also keeps MuJoCo's full physics state per step.

        start [M, n, nstate]: RECORD_SPEC states to start from instead of the conditions' initial
        states (the conditions still give goals and, for the project's tasks, the state function);
        start_t: the time index of the first step; horizon: steps to run (default T - start_t);
        noise [M, n, horizon, dU]: the unit action noise (default: drawn from key);
        budget: the most valid steps of all rollouts together: at the step where it runs out,
        the rollouts past it stop (a cut, like the horizon's: not `done`).
        """


def _check_counts(task, conditions, n, start_t) -> None:
    """The sampler's arguments that are counts, checked before any work (ValueError naming them)."""
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise ValueError(f"n (rollouts per condition) must be a positive integer, got {n!r}")
    if isinstance(start_t, bool) or not isinstance(start_t, (int, np.integer)):
        raise ValueError(f"start_t must be an integer time step, got {start_t!r}")
    try:
        M = len(conditions)
    except TypeError:
        raise ValueError(f"conditions must be a sequence of {task.id}'s conditions, got {type(conditions).__name__}") \
            from None
    if M == 0:
        raise ValueError(f"conditions is empty; pass one or more of {task.id}'s conditions")


class LinearGaussianPolicy:
    """One linear-Gaussian controller per condition, as a sampler policy."""

    kind = "controllers"  # what `eval` reports it measured

    def __init__(self, ctrl: LinearGaussian):
        # ctrl arrays are stacked over conditions: K [M, T, dU, dX] ...
        self.K = np.asarray(ctrl.K)
        self.k = np.asarray(ctrl.k)
        self.L = np.asarray(ctrl.chol_S)

    def parameters(self) -> dict[str, np.ndarray]:
        """The arrays that define the controllers, by name (`eval` checks them for NaN)."""
        return {"K": self.K, "k": self.k, "chol_S": self.L}

    @classmethod
    def shared(cls, ctrl: LinearGaussian, M: int) -> LinearGaussianPolicy:
        """One controller (K [T, dU, dX] ...) acting on each of M conditions (e.g. a
        demonstration's tracking controller sampled from several starts)."""
        if np.ndim(ctrl.K) != 3:
            raise ValueError(f"shared takes one controller, K [T, dU, dX]; got K of shape {np.shape(ctrl.K)}")
        return cls(LinearGaussian(*(np.broadcast_to(np.asarray(a), (M,) + np.shape(a)) for a in ctrl)))

    def check(self, M: int, T: int, dX: int, dU: int) -> None:
        """Raises ValueError unless the controllers fit M conditions of a task with T steps,
        dX states and dU actions."""
        want = (M, T, dU, dX)
        if self.K.ndim != 4 or self.K.shape[0] != M or self.K.shape[1] < T or self.K.shape[2:] != (dU, dX):
            raise ValueError(f"the controllers have gains K of shape {self.K.shape} (M, T, dU, dX), but the sample "
                             f"needs {want}: {M} conditions, T={T}, dU={dU}, dX={dX}")

    def __call__(self, t, x, noise):
        return (
            np.einsum("mux,mnx->mnu", self.K[:, t], x)
            + self.k[:, t, None, :]
            + np.einsum("muv,mnv->mnu", self.L[:, t], noise)
        )


class LockstepSampler:
    """All rollouts advance one control step at a time, actions batched."""

    def __init__(self, config: SamplerConfig = SamplerConfig()):
        self.config = config
        self._pool = ThreadPoolExecutor(config.threads) if config.threads > 1 else None
        self._datas: dict[tuple[int, int], list[mujoco.MjData]] = {}
        self._envs: dict[str, list] = {}

    def _data(self, model: mujoco.MjModel, slot: int, count: int) -> list[mujoco.MjData]:
        """count MjData of `model` reserved for condition slot `slot` (conditions may share a model)."""
        pool = self._datas.setdefault((id(model), slot), [])
        while len(pool) < count:
            pool.append(mujoco.MjData(model))
        return pool[:count]

    def _map(self, fn, work) -> list:
        """fn over the rollouts' work items, on the thread pool when there is one."""
        return list(map(fn, work) if self._pool is None else self._pool.map(fn, work))

    def _advance(self, model: mujoco.MjModel, datas: list, u: np.ndarray, nstep: int) -> None:
        """Sets each data's control to its row of u [B, dU] and steps it nstep times: in
        `threads` chunks on the pool when there is one (mj_step releases the GIL)."""
        def run(chunk):
            for d, a in chunk:
                d.ctrl[:] = a
                mujoco.mj_step(model, d, nstep=nstep)
        work = list(zip(datas, u))
        if self._pool is None or len(work) < 2:
            return run(work)
        size = -(-len(work) // self.config.threads)
        list(self._pool.map(run, [work[i:i + size] for i in range(0, len(work), size)]))

    def _gym_envs(self, task: GymTask, count: int) -> list:
        """count unwrapped Gymnasium environments of the task's id, one per rollout."""
        pool = self._envs.setdefault(task.id, [])  # GymTask(id) takes no env options: the id names the env
        while len(pool) < count:
            pool.append(task.make_env())
        return pool[:count]

    def sample(self, task, policy, conditions, n, key, record=False, *, start=None, start_t=0, horizon=None,
               noise=None, budget=None) -> Trajectories:
        H, noise = _check_sample(task, policy, conditions, n, key, start_t, horizon, noise, budget)
        M, dX, dU = len(conditions), task.dX, task.dU
        gym = isinstance(task, GymTask)
        batch = self._batch(task, conditions, n)
        obs = self._start(task, conditions, n, batch, start)  # Gymnasium tasks: each rollout's latest observation

        X = np.zeros((M, n, H, dX))
        U = np.zeros((M, n, H, dU))
        alive = np.ones((M, n), bool)  # running: neither diverged nor terminated
        diverged = np.zeros((M, n), bool)
        done = np.zeros((M, n), bool)
        ended = np.zeros((M, n), bool)  # terminated by the last step: its observation is still recorded
        valid = np.zeros((M, n, H), bool)
        rewards = np.zeros((M, n, H)) if gym else None
        physics = np.zeros((M, n, H, mujoco.mj_stateSize(batch.models[0], RECORD_SPEC))) if record else None
        warnings = _Warnings(batch.jobs)

        def read_state() -> np.ndarray:
            if gym:
                return obs
            x = np.empty((M, n, dX))
            for i, c in enumerate(conditions):
                x[i] = task.state(Physics.of(batch.datas[i]), c)
            return x

        x = read_state()
        taken = 0  # steps taken by all rollouts together (for the budget)
        for k in range(H):
            ok = np.all(np.isfinite(x), -1) & np.all(np.abs(x) < task.max_abs_state, -1)
            diverged |= (alive | ended) & ~ok
            alive &= ok
            X[:, :, k] = np.where((alive | (ended & ok))[..., None], x, X[:, :, max(k - 1, 0)])
            ended[:] = False
            if budget is not None and taken + alive.sum() > budget:  # the budget ends at this step:
                cut = np.flatnonzero(alive)[budget - taken:]  # the rollouts past it stop here, holding
                alive.flat[cut] = False  # the state their last action reached
            valid[:, :, k] = alive
            taken += int(alive.sum())
            if record:
                for idx, (model, d) in enumerate(batch.jobs):
                    mujoco.mj_getState(model, d, physics[idx // n, idx % n, k], RECORD_SPEC)
            if not alive.any():  # every rollout has stopped: hold the states, no more policy calls
                X[:, :, k + 1:] = X[:, :, k:k + 1]
                if record:
                    physics[:, :, k + 1:] = physics[:, :, k:k + 1]
                break
            if getattr(policy, "rowwise", False) and not alive.all():  # only the running rows
                u = np.zeros((M, n, dU))
                u[alive] = policy(start_t + k, X[:, :, k][alive], noise[:, :, k][alive])
            else:
                u = policy(start_t + k, X[:, :, k], noise[:, :, k])
            if k == 0 and np.shape(u) != (M, n, dU):
                raise ValueError(f"the policy returned actions of shape {np.shape(u)}; {task.id} with {M} conditions "
                                 f"x {n} rollouts needs (M, n, dU) = {(M, n, dU)}")
            U[:, :, k] = np.where(alive[..., None], u, 0.0)
            if k == H - 1 and not gym:
                break  # the project's tasks: the last action is for the cost, not applied
            live = alive.reshape(-1).copy()
            if gym:
                self._gym_step(task, batch, U[:, :, k].reshape(M * n, dU), live,
                               obs.reshape(M * n, dX), rewards.reshape(M * n, H)[:, k], done.reshape(-1))
            else:
                self._task_step(task, conditions, n, batch, U[:, :, k].reshape(M * n, dU), live, start_t + k)
            for idx in warnings.unstable(live):
                alive.flat[idx] = False
                diverged.flat[idx] = True
            if gym:
                ended = alive & done
                alive &= ~done
            if k < H - 1:
                x = read_state()
        done &= ~diverged  # an instability that also trips the task's termination is a divergence
        return Trajectories(X, U, diverged, physics, rewards, done, valid, obs.copy() if gym else None)

    def _batch(self, task, conditions, n: int) -> _Batch:
        """The simulation objects of n rollouts per condition."""
        M = len(conditions)
        if isinstance(task, GymTask):
            envs = self._gym_envs(task, M * n)
            return _Batch([envs[0].model] * M, [(e.model, e.data) for e in envs], envs, None, None)
        models = [task.model(c) for c in conditions]
        datas = [self._data(m, i, n) for i, m in enumerate(models)]
        return _Batch(models, [(models[i], datas[i][j]) for i in range(M) for j in range(n)], None, datas,
                      [getattr(c, "push", None) is not None for c in conditions])

    @staticmethod
    def _start(task, conditions, n: int, batch: _Batch, start) -> np.ndarray:
        """Resets every rollout to its condition, then to its row of `start` [M, n, nstate] where
        given; returns the observations [M, n, dX] (Gymnasium tasks; otherwise not filled in)."""
        M = len(conditions)
        if start is not None:
            start = np.asarray(start, np.float64)
            sizes = {mujoco.mj_stateSize(m, RECORD_SPEC) for m in batch.models}
            if len(sizes) != 1 or start.shape != (M, n, *sizes):
                raise ValueError(f"start must have shape {(M, n, *sizes)} (M, n, nstate of RECORD_SPEC), "
                                 f"got {start.shape}")
        obs = np.empty((M, n, task.dX))
        for idx, (model, d) in enumerate(batch.jobs):
            i, j = divmod(idx, n)
            if batch.envs is not None:
                obs[i, j] = task.reset_env(batch.envs[idx], conditions[i])
                if start is not None:
                    obs[i, j] = task.restore(batch.envs[idx], start[i, j])
            else:
                task.reset(model, d, conditions[i])  # also clears MuJoCo's warning counters
                if start is not None:
                    mujoco.mj_setState(model, d, start[i, j], RECORD_SPEC)
                    mujoco.mj_forward(model, d)
        return obs

    def _task_step(self, task: Task, conditions, n: int, batch: _Batch, u: np.ndarray, live: np.ndarray,
                   t: int) -> None:
        """One control step at time t of the project's task: each live rollout (live [M*n]) gets
        its row of u [M*n, dU], its condition's push where it has one, and frame_skip MuJoCo steps."""
        def step(work):
            idx, (model, d), a, running = work
            if running:
                if batch.pushed[idx // n]:
                    task.apply_push(model, d, conditions[idx // n], t)
                d.ctrl[:] = a
                mujoco.mj_step(model, d, nstep=task.frame_skip)
                mujoco.mj_forward(model, d)  # sensors and sites at the new state
        self._map(step, zip(range(len(live)), batch.jobs, u, live))

    def _gym_step(self, task: GymTask, batch: _Batch, u: np.ndarray, live: np.ndarray, obs: np.ndarray,
                  rewards: np.ndarray, done: np.ndarray) -> None:
        """One Gymnasium step of each live rollout (live [M*n]) with its row of u [M*n, dU]; writes
        the new observations obs [M*n, dX], rewards [M*n] and terminations done [M*n] in place."""
        kernel = task.kernel
        if kernel is not None:  # the batched step: one call for the running rollouts
            run = np.flatnonzero(live)
            ds, u_run = [batch.jobs[i][1] for i in run], u[run]
            before = kernel.before(ds)
            self._advance(batch.models[0], ds, u_run, int(batch.envs[0].frame_skip))
            obs[run], rewards[run], done[run] = kernel.after(ds, before, u_run)
            return

        def step(work):
            env, a, running = work
            if running:
                o, r, terminated, _, _ = env.step(a)
                return o, r, terminated
            return None
        for idx, res in enumerate(self._map(step, zip(batch.envs, u, live))):
            if res is not None:
                obs[idx], rewards[idx], done[idx] = res


class _Batch(NamedTuple):
    """The simulation objects of a sample's M*n rollouts, in row order: rollout idx is
    condition idx // n's (idx % n)-th."""

    models: list  # [M] each condition's MjModel
    jobs: list  # [M*n] (MjModel, MjData) of each rollout
    envs: list | None  # [M*n] Gymnasium environments (Gymnasium tasks only)
    datas: list | None  # [M][n] MjData per condition (the project's tasks only)
    pushed: list | None  # [M] bool: the condition pushes the body (the project's tasks only)


class _Warnings:
    """The rollouts' counters of the MuJoCo warnings that mark a divergence (UNSTABLE_WARNINGS),
    as live views of MjData.warning."""

    def __init__(self, jobs: list):
        self.rows = [[d.warning[int(w)] for w in UNSTABLE_WARNINGS] for _, d in jobs]
        self.every = [w for row in self.rows for w in row]
        self.seen = 0  # their sum when last looked at (0: a counter left from before is looked at once)

    def unstable(self, live: np.ndarray) -> list[int]:
        """The live rollouts (live [M*n] bool) with an unstable warning, each time one is new."""
        total = sum(map(_NUMBER, self.every))  # counters only grow: a change means a new warning
        if total == self.seen:
            return []
        self.seen = total
        return [idx for idx in np.flatnonzero(live) if any(w.number for w in self.rows[idx])]


def _check_sample(task, policy, conditions, n, key, start_t, horizon, noise, budget) -> tuple[int, np.ndarray]:
    """The sample's arguments checked before any work (ValueError naming the wrong one); returns
    the horizon H and the unit action noise [M, n, H, dU] (drawn from key when not given)."""
    _check_counts(task, conditions, n, start_t)
    if budget is not None and (isinstance(budget, bool) or not isinstance(budget, (int, np.integer)) or budget < 1):
        raise ValueError(f"budget must be a positive number of steps or None, got {budget!r}")
    M, T, dX, dU = len(conditions), task.T, task.dX, task.dU
    if hasattr(policy, "check"):
        policy.check(M, T, dX, dU)
    if not 0 <= start_t < T:
        raise ValueError(f"start_t must be in [0, {T}) for {task.id}, got {start_t}")
    H = T - start_t if horizon is None else int(horizon)
    if not 1 <= H <= T - start_t:
        raise ValueError(f"horizon must be in [1, {T - start_t}] from start_t={start_t} (T={T}), got {horizon}")
    if noise is None:
        if key is None:
            raise ValueError("sample needs a key or the action noise")
        return H, unit_noise(key, (M, n, H, dU))
    noise = np.asarray(noise, np.float64)
    if noise.shape != (M, n, H, dU):
        raise ValueError(f"noise must have shape {(M, n, H, dU)} (M, n, horizon, dU), got {noise.shape}")
    return H, noise


def unit_noise(key, shape: tuple[int, ...]) -> np.ndarray:
    """Standard normal noise of `shape`, a pure function of the PRNG key (raw uint32 words or
    a typed key): NumPy's PCG64 seeded with the key's words."""
    if jax.dtypes.issubdtype(getattr(key, "dtype", None), jax.dtypes.prng_key):
        key = jax.random.key_data(key)
    words = np.asarray(key, dtype=np.uint32).reshape(-1)
    return np.random.Generator(np.random.PCG64(words.tolist())).standard_normal(shape)


def make_sampler(config: SamplerConfig) -> Sampler:
    """The sampler for a config (only the lockstep backend exists so far)."""
    return LockstepSampler(config)  # SamplerConfig allows only "lockstep" so far
