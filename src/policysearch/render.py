"""Offscreen rendering of rollouts to MP4 or GIF.

Rollouts are sampled with `record=True`, which keeps MuJoCo's full physics state
at every control step; each frame restores that state, applies the condition's
goal (e.g. the target marker) and renders the task's camera. Conditions are
tiled side by side in one video, played in real time (1 / task.dt frames per
second).

Rendering needs an OpenGL context without a screen: MUJOCO_GL=egl (the default
set on import of policysearch) or MUJOCO_GL=osmesa. MuJoCo reads the variable
when it is first imported, so import policysearch before mujoco (or set it).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Sequence

import mujoco
import numpy as np

from policysearch.errors import InputError, RunError
from policysearch.sampler import RECORD_SPEC, Trajectories
from policysearch.tasks.base import Condition, Task
from policysearch.tasks.gym_adapter import GymTask

FORMATS = (".mp4", ".gif")


class RenderError(RunError):
    pass


def check_gl() -> None:
    """Raises InputError when the user's MUJOCO_GL is a value MuJoCo refuses."""
    import policysearch

    if policysearch.GL_INVALID is not None:
        raise InputError(f"MUJOCO_GL={policysearch.GL_INVALID!r} is not valid; allowed: "
                         f"{', '.join(policysearch.GL_VALUES)} (egl or osmesa render without a screen)")


def _renderer(model: mujoco.MjModel, height: int, width: int) -> mujoco.Renderer:
    """A renderer of height x width; the model's offscreen framebuffer (its `<visual><global
    offwidth offheight>`, 640 x 480 unless the model says otherwise) is enlarged to fit."""
    check_gl()
    model.vis.global_.offwidth = max(int(model.vis.global_.offwidth), width)
    model.vis.global_.offheight = max(int(model.vis.global_.offheight), height)
    try:
        return mujoco.Renderer(model, height, width)
    except Exception as e:  # context creation failures come as various types
        gl = os.environ.get("MUJOCO_GL", "(unset)")
        hint = {"osmesa": "install OSMesa (Debian: libosmesa6) or use MUJOCO_GL=egl (libegl1 libgl1-mesa-dri)",
                "egl": "install EGL (Debian: libegl1 libgl1-mesa-dri) or use MUJOCO_GL=osmesa (libosmesa6)"}
        raise RenderError(
            f"offscreen rendering failed with MUJOCO_GL={gl}: {(str(e).splitlines() or [type(e).__name__])[0]}; "
            + hint.get(gl, "install EGL (Debian: libegl1 libgl1-mesa-dri) and set MUJOCO_GL=egl, or OSMesa "
                           "(libosmesa6) and MUJOCO_GL=osmesa")
        ) from None


def snapshot(model: mujoco.MjModel, data: mujoco.MjData, camera: str | int = -1, width: int = 320,
             height: int = 240) -> np.ndarray:
    """One frame [height, width, 3] (uint8) of data's current state from `camera`."""
    renderer = _renderer(model, height, width)
    try:
        renderer.update_scene(data, camera=camera)
        return renderer.render().copy()
    finally:
        renderer.close()


def filmstrip(task: Task, condition: Condition, X: np.ndarray, steps: Sequence[int], width: int = 240,
              height: int = 320) -> np.ndarray:
    """One image [height, width * len(steps), 3] (uint8): the states X [T, dX] of a task whose
    state is MuJoCo's (qpos, qvel) at the given steps, side by side, from the task's camera
    (e.g. a demonstration's nominal gait)."""
    if not getattr(task, "state_is_qpos_qvel", False):
        raise ValueError(f"filmstrip: the state of {task.name} is not MuJoCo's (qpos, qvel)")
    model = task.model(condition)
    data = mujoco.MjData(model)
    task.reset(model, data, condition)
    renderer = _renderer(model, height, width)
    tiles = []
    try:
        for t in steps:
            data.qpos[:], data.qvel[:] = X[t, :model.nq], X[t, model.nq:model.nq + model.nv]
            mujoco.mj_forward(model, data)
            renderer.update_scene(data, camera=task.camera)
            tiles.append(renderer.render().copy())
    finally:
        renderer.close()
    return np.concatenate(tiles, axis=1)


def frames(
    task: Task,
    traj: Trajectories,
    conditions: Sequence[Condition],
    sample: int = 0,
    width: int = 320,
    height: int = 240,
    steps: int | None = None,
) -> np.ndarray:
    """Frames [T, height, width * M, 3] (uint8) of rollout `sample` of each condition (only the
    first `steps` time steps when given)."""
    if traj.physics is None:
        raise ValueError("trajectories carry no physics states; sample them with record=True")
    spec = RECORD_SPEC
    gym = isinstance(task, GymTask)  # a Gymnasium task: one model, no goals, a camera that follows the body
    tiles = []
    for m, cond in enumerate(conditions):
        model = task.model if gym else task.model(cond)
        data = mujoco.MjData(model)
        if not gym:
            task.reset(model, data, cond)
        renderer = _renderer(model, height, width)
        camera = _tracking_camera(model) if gym else task.camera
        seq = []
        for t in range(min(traj.physics.shape[2], steps or traj.physics.shape[2])):
            mujoco.mj_setState(model, data, traj.physics[m, sample, t], spec)
            if not gym:
                task.apply_goal(model, data, cond)
            mujoco.mj_forward(model, data)
            renderer.update_scene(data, camera=camera)
            seq.append(renderer.render().copy())
        renderer.close()
        tiles.append(np.stack(seq))
    return np.concatenate(tiles, axis=2)


def _tracking_camera(model: mujoco.MjModel) -> mujoco.MjvCamera:
    """A camera that follows the model's first body from the side, at a distance from its size."""
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_TRACKING
    cam.trackbodyid = 1 if model.nbody > 1 else 0
    cam.distance = 2.0 * _body_extent(model)
    cam.elevation = -15.0
    cam.azimuth = 90.0
    return cam


def _body_extent(model: mujoco.MjModel) -> float:
    """The size of the model's bodies at qpos0, floors and other planes left out (MuJoCo's
    stat.extent includes them, which puts a tracking camera far from a small robot)."""
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    solid = model.geom_type != mujoco.mjtGeom.mjGEOM_PLANE
    if not solid.any():
        return float(model.stat.extent)
    pos, r = data.geom_xpos[solid], model.geom_rbound[solid]
    span = (pos + r[:, None]).max(0) - (pos - r[:, None]).min(0)
    return float(max(np.max(span), 0.1))


def write_video(path: str | Path, video: np.ndarray, fps: float) -> Path:
    """Writes frames [T, H, W, 3] to .mp4 (H.264 via imageio-ffmpeg) or .gif."""
    import warnings

    import imageio.v2 as imageio

    from policysearch import rundir

    path = Path(path)
    if path.suffix not in FORMATS:
        raise InputError(f"unsupported video format {path.suffix or '(none)'!r}; valid: {', '.join(FORMATS)}")
    rundir.check_regular(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise rundir.RunDirError(f"cannot create the video's directory {rundir.describe(e)}") from None
    # Written next to the target and renamed over it: a failed or killed render leaves no half video.
    tmp = path.with_name(f".{path.stem}.{os.getpid()}.tmp{path.suffix}")
    try:
        tmp.open("wb").close()  # a place that cannot be written fails here, before imageio and ffmpeg print errors
        if path.suffix == ".gif":
            imageio.mimsave(tmp, list(video), duration=1000.0 / fps, loop=0)
        else:
            # H.264 wants even sizes.
            H, W = video.shape[1] // 2 * 2, video.shape[2] // 2 * 2
            with warnings.catch_warnings():  # ffmpeg runs as a subprocess: JAX's fork warning does not apply
                warnings.filterwarnings("ignore", message="os.fork", category=RuntimeWarning)
                imageio.mimsave(tmp, list(video[:, :H, :W]), fps=fps, macro_block_size=1)
        os.replace(tmp, path)
    except OSError as e:  # imageio-ffmpeg's own message runs over several lines: its first is the reason
        reason = e.strerror or (str(e).strip().splitlines() or [type(e).__name__])[0]
        raise rundir.RunDirError(f"cannot write the video {path}: {reason}") from None
    finally:
        tmp.unlink(missing_ok=True)
    return path
