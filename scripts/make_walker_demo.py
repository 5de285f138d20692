"""Makes the walker's demonstration gait and its stabilizing controller (assets/walker_demo.npz).

Known-dynamics trajectory optimization on walker-v0's own model and cost
l(x, u) (policysearch.tasks.locomotion), from the standing pose, with the library's
planner (`policysearch.ilqr`, docs/maths.md sec. 5.2):

1. Gait: receding-horizon iLQR (`ilqr.mpc`). A window of `horizon` control steps is
   optimized from the current state, its first `commit` actions are executed on one
   continuing MuJoCo simulation (the "world"), and the window is shifted, warm-started
   from the last plan, until T + tail steps are executed. The executed states and actions
   are the nominal X [T, dX], U [T, dU]: an exact open-loop MuJoCo rollout from the task's
   initial state. The motors' range [-1, 1] holds by squashing, u = tanh(v), with a small
   penalty on v (`squash_penalty`).
2. Gains: a time-varying LQR around the nominal over all T + tail steps (one backward pass
   on the MuJoCo linearization along the nominal), for the task's cost plus tracking
   penalties track_state |x - X_t|^2 + track_action |u - U_t|^2: u_t = U_t + K_t (x_t - X_t).
   The tail keeps the gains from fading near the episode's end; K_t for t < T is stored.
   Without the tracking penalties the gains are larger and about two thirds of the noisy
   rollouts fall.
3. Check: rollouts of the stabilized demonstration through the project's sampler from
   initial states with Gaussian qpos/qvel noise and with action noise.

Run from the repository root: `python scripts/make_walker_demo.py [--help]`.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

import jax.numpy as jnp
import mujoco
import numpy as np
import tyro

import policysearch  # noqa: F401  (float64)
from policysearch import costs, ilqr, lqr, tasks
from policysearch.config import ILQRConfig
from policysearch.diagnostics import check_demo
from policysearch.dynamics import LinearDynamics
from policysearch.tasks.locomotion import DEMO_FILE, Walker, model_digest

# mu_max 1e3: a window's optimization gives up once mu passes 1e3 and the gait goes on with its
# best plan. With the library's default 1e10 the windows kept regularizing harder instead, and
# 43 of the check's 100 noisy rollouts of the stabilized gait fell; with 1e3, 1 did.
PLANNER = ILQRConfig(mu_init=1e-3, mu_max=1e3, fd_eps=1e-6, centred=False, limits="squash", squash_penalty=1e-3)


@dataclasses.dataclass(frozen=True)
class DemoConfig:
    """Settings of the demonstration's trajectory optimization and of its check."""

    horizon: int = 100  # planning window in control steps (1 s)
    commit: int = 5  # control steps executed per window
    iters: int = 4  # iLQR iterations per window (the first window gets 3x)
    tail: int = 100  # steps planned beyond the task's T for the gains
    planner: ILQRConfig = PLANNER  # the iLQR's settings (forward differences, squashed actions)
    track_state: float = 0.1  # gains: + track_state |x - X_t|^2 (all of x but the root's x position)
    track_action: float = 5.0  # gains: + track_action |u - U_t|^2 (smaller, smoother gains)
    eval_conditions: int = 50  # check: initial states drawn around the standing pose
    eval_samples: int = 2  # check: rollouts per initial state (different action noise)
    state_noise: float = 0.01  # check: std of the Gaussian qpos/qvel noise
    action_std: float = 0.05  # check: std of the controller's action noise
    seed: int = 0
    out: Path = Path("src/policysearch/tasks/assets") / DEMO_FILE


def make_gait(plant: ilqr.Plant, cfg: DemoConfig, steps: int, log=print) -> ilqr.MPCResult:
    """Receding-horizon iLQR from the task's standing pose: the executed X [steps, dX],
    U [steps, dU] and MuJoCo states."""
    t0 = time.perf_counter()

    def report(w, res):
        if (w // cfg.commit) % 10 == 0:
            x = res.traj.X[0]
            log(f"  step {w:4d}  window cost {res.costs[-1]:8.3f}  x {x[0]:6.3f}  z {x[1]:5.3f}  "
                f"pitch {x[2]:+.3f}  mu {res.schedule.mu:.1e}  {res.reason}  ({time.perf_counter() - t0:.0f} s)")

    return ilqr.mpc(plant, steps, cfg.horizon, cfg.commit, cfg.iters, 3 * cfg.iters, log=report)


def stabilizing_gains(task: Walker, plant: ilqr.Plant, gait: ilqr.MPCResult, cfg: DemoConfig) -> np.ndarray:
    """TVLQR gains K [H, dU, dX] around the nominal X [H, dX], U [H, dU] for the task's cost plus tracking."""
    X, U = gait.X, gait.U
    nominal = ilqr.Trajectory(X, U, U, gait.states, np.zeros(len(U)), False)
    A, B, G = plant.linearize(nominal)  # B in u: the gains act on the motors' commands
    if not np.allclose(G, np.eye(task.dX)):
        raise RuntimeError("the walker's state is expected to be MuJoCo's (qpos, qvel)")
    F = np.concatenate([A, B], axis=2)
    F[-1] = 0.0  # the last step has no successor
    Z = np.concatenate([X, U], axis=1)
    f = np.zeros_like(X)
    f[:-1] = X[1:] - np.einsum("txz,tz->tx", F[:-1], Z[:-1])
    dX = task.dX
    dyn = LinearDynamics(jnp.asarray(F), jnp.asarray(f), jnp.zeros((len(U), dX, dX)), jnp.zeros(dX), jnp.eye(dX))
    Q = costs.expand(task.cost, jnp.asarray(X[None]), jnp.asarray(U[None]))
    W = np.full(dX, 2.0 * cfg.track_state)  # Hessians of the tracking terms, in absolute coordinates
    W[0] = 0.0  # the root's x position: the gait may run ahead or behind
    R = 2.0 * cfg.track_action
    C = Q.C.at[:, :dX, :dX].add(jnp.diag(W)).at[:, dX:, dX:].add(R * jnp.eye(plant.model.nu))
    c = Q.c.at[:, :dX].add(-W * X).at[:, dX:].add(-R * U)
    bw = lqr.backward(C, c, dyn)
    if int(bw.fail_t) >= 0:
        raise RuntimeError(f"the TVLQR backward pass failed at step {int(bw.fail_t)}")
    return np.asarray(bw.K)


def main(cfg: DemoConfig) -> None:
    t_start = time.perf_counter()
    task = tasks.make("walker-v0")
    assert isinstance(task, Walker)
    print(f"walker-v0: T={task.T}, dt={task.dt}, dX={task.dX}, dU={task.dU}\n{task.config}\n{cfg}")
    plant = ilqr.Plant(task, task.train_conditions[0], cfg.planner)
    steps = task.T + cfg.tail
    print(f"receding-horizon iLQR over {steps} steps")
    gait = make_gait(plant, cfg, steps)
    print("stabilizing gains (TVLQR around the nominal)")
    K = stabilizing_gains(task, plant, gait, cfg)
    X, U, K = gait.X[: task.T], gait.U[: task.T], K[: task.T]
    result = check_demo(task, X, U, K, cfg.eval_conditions, cfg.eval_samples, cfg.state_noise, cfg.action_std,
                        cfg.seed)
    runtime = time.perf_counter() - t_start
    print(json.dumps(result, indent=1), f"\nruntime {runtime:.0f} s")
    meta = {
        "task": task.id,
        "T": task.T,
        "dt": task.dt,
        "frame_skip": task.frame_skip,
        "model_sha256": model_digest(task.xml),
        "task_config": dataclasses.asdict(task.config),
        "script_config": json.loads(json.dumps(dataclasses.asdict(cfg), default=str)),
        "check": result,
        "runtime_s": runtime,
        "mujoco": mujoco.__version__,
    }
    cfg.out.parent.mkdir(parents=True, exist_ok=True)
    np.savez(cfg.out, X=X, U=U, K=K, meta=np.asarray(json.dumps(meta)))
    print(f"wrote {cfg.out}")


if __name__ == "__main__":
    main(tyro.cli(DemoConfig))
