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

import mujoco
import numpy as np
import tyro

import policysearch  # noqa: F401  (float64)
from policysearch import ilqr, tasks
from policysearch.diagnostics import check_demo
from policysearch.tasks.locomotion import DEMO_FILE, Walker, model_digest

@dataclasses.dataclass(frozen=True)
class DemoConfig(ilqr.GaitConfig):
    """Settings of the demonstration's trajectory optimization (`ilqr.GaitConfig`: 1 s windows,
    5 steps committed, 4 iterations, squashed commands) and of its check."""

    eval_conditions: int = 50  # check: initial states drawn around the standing pose
    eval_samples: int = 2  # check: rollouts per initial state (different action noise)
    state_noise: float = 0.01  # check: std of the Gaussian qpos/qvel noise
    action_std: float = 0.05  # check: std of the controller's action noise
    seed: int = 0
    out: Path = Path("src/policysearch/tasks/assets") / DEMO_FILE


def main(cfg: DemoConfig) -> None:
    t_start = time.perf_counter()
    task = tasks.make("walker-v0")
    assert isinstance(task, Walker)
    print(f"walker-v0: T={task.T}, dt={task.dt}, dX={task.dX}, dU={task.dU}\n{task.config}\n{cfg}")
    steps = task.T + cfg.tail
    print(f"receding-horizon iLQR over {steps} steps, then the stabilizing gains (TVLQR around the nominal)")
    t0 = time.perf_counter()

    def report(w, res):
        if (w // cfg.commit) % 10 == 0:
            x = res.traj.X[0]
            print(f"  step {w:4d}  window cost {res.costs[-1]:8.3f}  x {x[0]:6.3f}  z {x[1]:5.3f}  "
                  f"pitch {x[2]:+.3f}  mu {res.schedule.mu:.1e}  {res.reason}  ({time.perf_counter() - t0:.0f} s)")

    gait, K = ilqr.plan_gait(task, task.train_conditions[0], steps, cfg, untracked=(0,), log=report)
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
