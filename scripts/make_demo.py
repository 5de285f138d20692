"""Makes a task's demonstration gait and its stabilizing controller (assets/<task>_demo.npz):
walker-v0's (paper 3's walker starts from it) and humanoid-run-v0's (paper 2's humanoid).

Known-dynamics trajectory optimization on the task's own model and cost l(x, u), from its
first training pose, with the library's planner (`policysearch.ilqr`, docs/maths.md sec. 5.2),
under the task's `demo_task_options` (the humanoid: flat ground) and with its `demo_planner`
settings (`policysearch.tasks.demo.Demonstrated`):

1. Gait: receding-horizon iLQR (`ilqr.mpc`). A window of `horizon` control steps is
   optimized from the current state, its first `commit` actions are executed on one
   continuing MuJoCo simulation (the "world"), and the window is shifted, warm-started
   from the last plan, until T + tail steps are executed. The executed states and actions
   are the nominal X [T, dX], U [T, dU]: an exact open-loop MuJoCo rollout from the task's
   initial state. The motors' range holds by squashing, u = mid + half tanh(v), with a small
   penalty on v (`squash_penalty`).
2. Gains: a time-varying LQR around the nominal over all T + tail steps (one backward pass
   on the MuJoCo linearization along the nominal), for the task's cost plus tracking
   penalties track_state |x - X_t|^2 + track_action |u - U_t|^2 (the forward position, and
   the humanoid's sideways one, untracked): u_t = U_t + K_t (x_t - X_t). The tail keeps the
   gains from fading near the episode's end; K_t for t < T is stored. Without the tracking
   penalties the walker's gains are larger and about two thirds of its noisy rollouts fall.
3. Check: rollouts of the stabilized demonstration through the project's sampler from
   initial states with Gaussian qpos/qvel noise and with action noise (`check_demo`).

With --nominal FILE, step 1 is skipped: that demonstration's nominal X, U (made for the same
model and frame skip) is kept bit for bit and only the gains are re-made with the settings
given (`ilqr.regain`: the tail is planned from the nominal's end), e.g. walker-v1's from
walker-v0's: `--task walker --nominal src/policysearch/tasks/assets/walker_demo.npz
--outlier-factor 50`. FILE's metadata is kept under "nominal_from".

Run from the repository root: `python scripts/make_demo.py --task walker [--help]`.
Settings left at None take the task's `demo_planner` values.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path
from typing import Literal

import policysearch  # noqa: F401, I001  (first: float64, and MUJOCO_GL before MuJoCo is imported)

import imageio.v3 as iio
import mujoco
import numpy as np
import tyro

from policysearch import ilqr, tasks
from policysearch.diagnostics import check_demo
from policysearch.render import RenderError, filmstrip
from policysearch.tasks.demo import Demonstrated, model_digest, read_demo


@dataclasses.dataclass(frozen=True)
class DemoConfig:
    """Which task's demonstration, the planner's settings that differ from the task's
    `demo_planner` (None: the task's), and the check's settings."""

    task: Literal["walker", "humanoid-run"] = "walker"
    horizon: int | None = None  # planning window in control steps
    commit: int | None = None  # control steps executed per window
    iters: int | None = None  # iLQR iterations per window (the first window gets 3x)
    tail: int | None = None  # steps planned beyond the episode for the gains
    track_state: float | None = None  # gains: + track_state |x - X_t|^2
    track_action: float | None = None  # gains: + track_action |u - U_t|^2
    outlier_factor: float | None = None  # gains: a step whose Jacobian passes this x the median takes its neighbour's
    retries: int | None = None  # a window that falls is replanned from `backtrack` steps earlier, this many times
    backtrack: int | None = None  # control steps a retry goes back
    eval_conditions: int = 50  # check: initial states drawn around the first training pose
    eval_samples: int = 2  # check: rollouts per initial state (different action noise)
    state_noise: float = 0.01  # check: std of the Gaussian qpos/qvel noise
    action_std: float | None = None  # check: the controller's action noise (None: the task's demo_action_std)
    far: float | None = None  # check: the distance (m) a rollout must go without falling to count (None: the task's)
    seed: int = 0
    nominal: Path | None = None  # keep this demonstration's nominal X, U (an .npz); re-make only the gains K
    out: Path | None = None  # default: src/policysearch/tasks/assets/<the task's demo_file>
    filmstrip: Path | None = None  # default: docs/img/<task>-demo.png, 8 frames of the nominal


def main(cfg: DemoConfig) -> None:
    t_start = time.perf_counter()
    probe = tasks.make(cfg.task)
    assert isinstance(probe, Demonstrated), f"{cfg.task} ships no demonstration"
    task = tasks.make(cfg.task, list(probe.demo_task_options))
    overrides = {k: v for k, v in dataclasses.asdict(cfg).items()
                 if k in {f.name for f in dataclasses.fields(ilqr.GaitConfig)} and v is not None}
    gait_cfg = dataclasses.replace(task.demo_planner, **overrides)
    out = cfg.out or Path("src/policysearch/tasks/assets") / task.demo_file
    print(f"{task.id}: T={task.T}, dt={task.dt}, dX={task.dX}, dU={task.dU}\n{task.config}\n{gait_cfg}")
    steps = task.T + gait_cfg.tail
    print(f"receding-horizon iLQR over {steps} steps, then the stabilizing gains (TVLQR around the nominal)")
    t0 = time.perf_counter()

    def report(w, res):
        if (w // gait_cfg.commit) % 10 == 0:
            x = res.traj.X[0]
            print(f"  step {w:4d}  window cost {res.costs[-1]:9.3f}  x {x[0]:6.3f}  {task.state_labels[2]} {x[2]:+.3f}  "
                  f"mu {res.schedule.mu:.1e}  {res.reason}  ({time.perf_counter() - t0:.0f} s)", flush=True)

    if cfg.nominal is not None:
        try:
            shipped = read_demo(cfg.nominal)
        except (OSError, ValueError, KeyError) as e:
            raise SystemExit(f"--nominal {cfg.nominal}: not a readable demonstration ({e})") from None
        if shipped.X.shape[1:] != (task.dX,) or shipped.U.shape[1:] != (task.dU,) or shipped.U.shape[0] < task.T \
                or shipped.meta.get("frame_skip") != task.frame_skip:
            raise SystemExit(f"--nominal {cfg.nominal}: X {shipped.X.shape}, U {shipped.U.shape}, frame_skip "
                             f"{shipped.meta.get('frame_skip')}; {task.id} needs [>={task.T}, {task.dX}], "
                             f"[>={task.T}, {task.dU}], frame_skip {task.frame_skip}")
        print(f"keeping the nominal of {cfg.nominal}; re-making its gains (tail planned from its end)")
        plant = ilqr.Plant(task, task.train_conditions[0], gait_cfg.planner)
        X, U = shipped.X[: task.T], shipped.U[: task.T]
        K = ilqr.regain(plant, X, U, gait_cfg, task.demo_untracked, log=report)
        backtracks = []
    else:
        gait, K = ilqr.plan_gait(task, task.train_conditions[0], steps, gait_cfg, untracked=task.demo_untracked,
                                 log=report)
        for flagged, back in gait.backtracks:
            print(f"  backtracked: a fall at step {flagged}, replanned from step {back}")
        X, U, K = gait.X[: task.T], gait.U[: task.T], K[: task.T]
        backtracks = [list(b) for b in gait.backtracks]
    print(f"planned in {time.perf_counter() - t0:.0f} s; nominal {X[-1, 0] - X[0, 0]:.2f} m, "
          f"fell {bool(task.fell(X[None])[0])}; checking")
    action_std = task.demo_action_std if cfg.action_std is None else cfg.action_std
    result = check_demo(task, X, U, K, cfg.eval_conditions, cfg.eval_samples, cfg.state_noise, action_std,
                        cfg.seed, task.demo_check_distance if cfg.far is None else cfg.far)
    runtime = time.perf_counter() - t_start
    print(json.dumps(result, indent=1), f"\nruntime {runtime:.0f} s")
    meta = {
        "task": task.id,
        "T": task.T,
        "dt": task.dt,
        "frame_skip": task.frame_skip,
        "model_sha256": model_digest(task.xml),
        "task_options": list(task.demo_task_options),
        "task_config": dataclasses.asdict(task.config),
        "script_config": json.loads(json.dumps(dataclasses.asdict(cfg), default=str)),
        "gait_config": json.loads(json.dumps(dataclasses.asdict(gait_cfg), default=str)),
        "backtracks": backtracks,
        "check": result,
        "runtime_s": runtime,
        "mujoco": mujoco.__version__,
    }
    if cfg.nominal is not None:
        meta["nominal_from"] = {"file": cfg.nominal.name, **shipped.meta}
    out.parent.mkdir(parents=True, exist_ok=True)
    np.savez(out, X=X, U=U, K=K, meta=np.asarray(json.dumps(meta)))
    print(f"wrote {out}")
    strip = cfg.filmstrip or Path("docs/img") / f"{task.name}-demo.png"
    try:
        image = filmstrip(task, task.train_conditions[0], X, np.linspace(0, task.T - 1, 8).astype(int))
    except RenderError as e:
        print(f"no filmstrip: {e}")
        return
    strip.parent.mkdir(parents=True, exist_ok=True)
    iio.imwrite(strip, image)
    print(f"wrote {strip}")


if __name__ == "__main__":
    main(tyro.cli(DemoConfig))
