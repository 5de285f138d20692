"""Demonstrations shipped with a task: a nominal gait X [T, dX], U [T, dU] and the feedback
gains K [T, dU, dX] that stabilize it, u = U_t + K_t (x - X_t) (assets/<task>_demo.npz).

A task that ships one derives from `Demonstrated` (before `Task` in its bases) and names its
file and how it was planned; scripts/make_demo.py makes it with the library's planner
(`ilqr.plan_gait`: receding-horizon iLQR on the task's own model and cost, then a
time-varying LQR around what was executed). Paper 3 initializes the walker this way
(sec. 5.2); paper 2 starts its trajectories from one demonstration per condition.
"""

from __future__ import annotations

import hashlib
import json
from importlib import resources
from typing import TYPE_CHECKING, ClassVar, NamedTuple

import numpy as np

from policysearch._lazy import lazy
from policysearch.config import GaitConfig
from policysearch.tasks.base import Condition, ModelError

if TYPE_CHECKING:
    from policysearch.lingauss import LinearGaussian

jnp = lazy("jax.numpy")


class Demo(NamedTuple):
    """A demonstration: a nominal gait and the feedback gains that stabilize it."""

    X: np.ndarray  # [T, dX] nominal states
    U: np.ndarray  # [T, dU] nominal actions
    K: np.ndarray  # [T, dU, dX] feedback gains: u = U_t + K_t (x - X_t)
    meta: dict  # T, dt, frame_skip, the model's SHA-256, the task's and the script's settings, the check's results


def read_demo(path) -> Demo:
    """A demonstration (or a recovery plan) from its .npz: arrays X, U, K and JSON meta.

    Raises:
      OSError, ValueError, KeyError: the file is unreadable or lacks one of them.
    """
    with np.load(str(path), allow_pickle=False) as f:
        return Demo(f["X"], f["U"], f["K"], json.loads(str(f["meta"])))


def model_digest(xml_name: str) -> str:
    """SHA-256 of a shipped model file (a demonstration records the model it was made for)."""
    return hashlib.sha256((resources.files("policysearch.tasks") / "assets" / xml_name).read_bytes()).hexdigest()


def tracking_controller(X: np.ndarray, U: np.ndarray, K: np.ndarray, action_std: float) -> LinearGaussian:
    """u_t = U_t + K_t (x_t - X_t) + N(0, action_std^2 I): X [T, dX], U [T, dU], K [T, dU, dX]."""
    from policysearch.lingauss import from_covariance  # imports JAX: only when a controller is built

    T, dU = U.shape
    assert X.shape[0] == T and K.shape == (T, dU, X.shape[1]), f"shapes X {X.shape}, U {U.shape}, K {K.shape}"
    k = U - np.einsum("tux,tx->tu", K, X)
    S = np.broadcast_to(action_std**2 * np.eye(dU), (T, dU, dU))
    return from_covariance(jnp.asarray(K), jnp.asarray(k), jnp.asarray(S))


class Demonstrated:
    """A task that ships a demonstration (put it before `Task` in the bases): `demo()`,
    `demo_controller()`, and the demonstration as every condition's initial controller.

    Class attributes say how scripts/make_demo.py plans it: `demo_planner` (the receding-horizon
    iLQR's and the gains' settings), `demo_untracked` (state coordinates the gains do not pull
    back to the nominal, e.g. the forward position: a gait may run ahead or behind),
    `demo_task_options` (task options it is planned under, e.g. flat ground) and `demo_steps`
    (control steps planned beyond T, so that the gains do not fade at the episode's end)."""

    demo_file: ClassVar[str]
    demo_planner: ClassVar[GaitConfig] = GaitConfig()
    demo_untracked: ClassVar[tuple[int, ...]] = (0,)
    demo_task_options: ClassVar[tuple[str, ...]] = ()
    demo_check_distance: ClassVar[float] = 3.0  # m: scripts/make_demo.py's check counts rollouts that go this far
    demo_action_std: ClassVar[float] = 0.05  # the initial controller's action noise (walker: 5% of its range)

    def demo_path(self):
        """Where the shipped demonstration is: assets/`demo_file` in the package."""
        return resources.files("policysearch.tasks") / "assets" / self.demo_file

    def demo(self) -> Demo:
        """The shipped demonstration (`demo_path()`), checked against this task.

        Raises:
          ModelError: it is missing, unreadable, or made for other dimensions or another frame_skip.
        """
        path = self.demo_path()
        if not path.is_file():
            raise ModelError(f"{self.name} demonstration not found: {path}; "
                             f"run scripts/make_demo.py --task {self.name}")
        try:
            demo = read_demo(path)
        except (OSError, ValueError, KeyError) as e:
            raise ModelError(f"{self.name} demonstration {path} is unreadable ({e})") from None
        T, dX, dU = demo.U.shape[0], self.dX, self.dU
        if demo.X.shape != (T, dX) or demo.K.shape != (T, dU, dX):
            raise ModelError(f"{self.name} demonstration {path} has shapes X {demo.X.shape}, U {demo.U.shape}, "
                             f"K {demo.K.shape}; expected [T, {dX}], [T, {dU}], [T, {dU}, {dX}]")
        if demo.meta.get("frame_skip") != self.frame_skip:
            raise ModelError(f"{self.name} demonstration was made with frame_skip {demo.meta.get('frame_skip')}, "
                             f"the task uses {self.frame_skip}")
        return demo

    def demo_controller(self, action_std: float | None = None) -> LinearGaussian:
        """u_t = U_t + K_t (x_t - X_t) + N(0, action_std^2 I) for t < T, the demo as a linear-Gaussian
        controller (action_std None: `demo_action_std`).

        The task's T may be shorter than the demonstration's (its first T steps are used).
        """
        action_std = self.demo_action_std if action_std is None else action_std
        demo = self.demo()
        if demo.U.shape[0] < self.T:
            raise ValueError(f"the {self.name} demonstration has {demo.U.shape[0]} steps, fewer than T={self.T}")
        return tracking_controller(demo.X[: self.T], demo.U[: self.T], demo.K[: self.T], action_std)

    def initial_controller(self, condition: Condition) -> LinearGaussian:
        """Every condition starts from the demonstration stabilized by its feedback."""
        return self.demo_controller()
