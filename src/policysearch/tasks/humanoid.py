"""humanoid-run: a 3D humanoid running forward at a target speed on uneven terrain (paper 2,
Levine & Abbeel's workshop abstract sec. II: a network policy for 3D humanoid running on
uneven terrain, initialized from one demonstration).

Model: Gymnasium's humanoid (21 joints, 17 motors; assets/humanoid.xml, the changes listed
there) on a height field (24 m x 20 m). Each condition draws its own terrain from a seed: smooth random
bumps of at most `terrain_height` (horizontal length scale `terrain_scale`), flat within
`flat_start` of the start so that every episode begins standing on level ground. Training
conditions use seeds 0 .. train-1, test conditions 1000 .. 1000+test-1: the test terrain is
never seen in training.

State x = [qpos; qvel] (dX = 24 + 23 = 47): the free root's position and unit quaternion
(w, x, y, z), then the hinges, then the root's linear (world frame) and angular velocity and
the hinge velocities. The policy observes x without the root's horizontal position (x, y).
Actions u [dU = 17]: motor commands within [-0.4, 0.4] (Gymnasium's range).

Cost: w_speed (vx - v(t))^2 + w_lateral vy^2 + w_height (z - z_target)^2 +
w_upright (1 - up_z) + w_action |u|^2, with up_z the torso's z axis' vertical component, 1 - 2 (q_x^2 + q_y^2),
and v(t) = v_target min(1, t dt / ramp_time). Planned from standing with the full target at
once, the receding-horizon iLQR leans forward and falls within 1.5 s; with the 1 s ramp and
heavier height and upright weights (100 and 20, were 10 and 5) it runs (docs/design.md).
Metric: the distance run forward before falling (torso below healthy_z[0], Gymnasium's
Humanoid-v5 range); `fell` as an extra.

Pushes (push recovery): as the walker's (`locomotion.push_conditions`), with a direction in
the horizontal plane per push (`*_push_angle`, degrees from +x).
"""

from __future__ import annotations

import dataclasses
from functools import cached_property

import mujoco
import numpy as np

from policysearch._lazy import lazy
from policysearch.config import GaitConfig
from policysearch.tasks.base import CanFall, Condition, Task, check_ranges, load_model
from policysearch.tasks.demo import Demonstrated
from policysearch.tasks.locomotion import push_conditions

jnp = lazy("jax.numpy")

X_RANGE = (-3.0, 21.0)  # the height field's extent along x (m), as in assets/humanoid.xml
Y_RANGE = (-10.0, 10.0)


@dataclasses.dataclass(frozen=True)
class HumanoidRunConfig:
    """Settings of humanoid-run-v0."""

    T: int = 400  # control steps per episode (6 s)
    frame_skip: int = 5  # physics steps (3 ms) per control step, Gymnasium's
    v_target: float = 2.0  # forward speed to track (m/s): 10 m in 5 s
    ramp_time: float = 1.0  # s: the speed target rises linearly from 0 to v_target over this time
    w_speed: float = 1.0  # penalty per (m/s)^2 of speed error
    w_lateral: float = 1.0  # penalty per (m/s)^2 of sideways speed (the field is 20 m wide)
    z_target: float = 1.3  # torso height to hold (m; standing: 1.4)
    w_height: float = 100.0  # penalty per m^2 of torso height error
    w_upright: float = 20.0  # penalty per unit of 1 - up_z (about tilt^2 / 2)
    w_action: float = 0.1  # action penalty per unit command squared (Gymnasium's ctrl_cost_weight)
    healthy_z: tuple[float, float] = (1.0, 2.0)  # torso height range (m), Gymnasium's Humanoid-v5
    terrain_height: float = 0.05  # largest bump (m); 0: flat ground
    terrain_scale: float = 0.5  # the bumps' horizontal length scale (m)
    flat_start: float = 1.0  # level ground within this distance of the start (m)
    init_noise: float = 0.01  # half-width of the initial qpos/qvel perturbation (Gymnasium's)
    train: int = 4  # training conditions (terrain seeds 0, 1, ...)
    test: int = 4  # test conditions (terrain seeds 1000, 1001, ...)
    train_push_force: tuple[float, ...] = ()  # N, one training condition per push (on terrain seed 0)
    train_push_onset: tuple[float, ...] = ()  # s, one per push
    train_push_angle: tuple[float, ...] = ()  # degrees from +x in the horizontal plane (default: all 0)
    test_push_force: tuple[float, ...] = ()  # N, the test conditions' pushes (on terrain seed 1000)
    test_push_onset: tuple[float, ...] = ()  # s
    test_push_angle: tuple[float, ...] = ()  # degrees
    push_duration: float = 0.105  # s every push lasts: 7 control steps (paper 2: 100 ms)

    def __post_init__(self):
        check_ranges(self, nonnegative=("ramp_time", "w_speed", "w_lateral", "w_height", "w_upright", "w_action",
                                        "terrain_height", "flat_start", "init_noise"),
                     positive=("terrain_scale", "push_duration"), intervals=("healthy_z",))


def smooth_wrap(z: np.ndarray, sigmas: tuple[float, ...], truncate: float = 4.0) -> np.ndarray:
    """z [n0, n1, ...] convolved along each axis with a Gaussian of std sigmas[axis] (in grid
    cells), truncated at `truncate` stds and normalized, the array wrapping around at its edges.

    The same numbers as SciPy's `ndimage.gaussian_filter(z, sigmas, mode="wrap")` to the last
    bit (the same kernel, and the taps summed in the same order: the outermost pair first), in
    NumPy: importing scipy.ndimage takes half a second, which every `policysearch tasks` paid
    when it built the humanoid's model.
    """
    out = np.asarray(z, np.float64)
    for axis, sigma in enumerate(sigmas):
        if sigma <= 1e-15:  # as SciPy: no smoothing along this axis
            continue
        radius = int(truncate * float(sigma) + 0.5)
        phi = np.exp(-0.5 / (sigma * sigma) * np.arange(-radius, radius + 1) ** 2)
        w = phi / phi.sum()
        n = out.shape[axis]
        line = np.moveaxis(out, axis, 0)
        padded = line[np.arange(-radius, n + radius) % n]  # padded[radius + i] = line[i mod n]
        acc = line * w[radius]
        for j in range(radius, 0, -1):  # line[i + j] + line[i - j], as views of the padded copy
            acc = acc + (padded[radius + j:radius + j + n] + padded[radius - j:radius - j + n]) * w[radius + j]
        out = np.moveaxis(acc, 0, axis)
    return out


def terrain(config: HumanoidRunConfig, seed: int, nrow: int, ncol: int) -> np.ndarray:
    """Height-field elevations [nrow, ncol] in m (rows along y, columns along x): smoothed
    Gaussian noise scaled to [0, terrain_height], ramped to 0 within flat_start of x = 0."""
    if config.terrain_height == 0:
        return np.zeros((nrow, ncol))
    rng = np.random.default_rng(seed)
    dx = (X_RANGE[1] - X_RANGE[0]) / (ncol - 1)
    dy = (Y_RANGE[1] - Y_RANGE[0]) / (nrow - 1)
    z = smooth_wrap(rng.normal(size=(nrow, ncol)), (config.terrain_scale / dy, config.terrain_scale / dx))
    z = (z - z.min()) / max(z.max() - z.min(), 1e-12)
    x = np.linspace(*X_RANGE, ncol)
    ramp = np.clip((np.abs(x) - config.flat_start) / config.terrain_scale, 0.0, 1.0)
    return config.terrain_height * z * ramp[None, :]


class HumanoidRun(Demonstrated, CanFall, Task):
    name = "humanoid-run"
    version = 0
    metric_name = "distance run before falling (m)"
    metric_lower_is_better = False
    camera = "track"
    state_is_qpos_qvel = True
    xml = "humanoid.xml"
    # the demonstration (scripts/make_demo.py --task humanoid-run): planned on flat ground with
    # 0.9 s windows, 3 steps committed, 2 iterations each, a window that falls replanned from
    # 45 steps earlier (up to 4 times); the gains leave x and y untracked
    demo_file = "humanoid_demo.npz"
    demo_planner = GaitConfig(horizon=60, commit=3, iters=2, retries=4, backtrack=45, outlier_factor=50.0)
    demo_untracked = (0, 1)
    demo_task_options = ("terrain_height=0",)
    demo_check_distance = 10.0
    demo_action_std = 0.02  # 5% of the motors' range [-0.4, 0.4], as the walker's 0.05 of [-1, 1]

    def __init__(self, config: HumanoidRunConfig = HumanoidRunConfig()):
        self.config = config
        self.T, self.frame_skip = config.T, config.frame_skip
        m = self._model
        joints = [m.joint(j).name for j in range(m.njnt)]
        root = ["x", "y", "z", "qw", "qx", "qy", "qz"]
        self.state_labels = (tuple(f"q_root_{a}" for a in root) + tuple(f"q_{j}" for j in joints[1:])
                             + tuple(f"qd_root_{a}" for a in ("vx", "vy", "vz", "wx", "wy", "wz"))
                             + tuple(f"qd_{j}" for j in joints[1:]))
        self.nq = m.nq
        self.obs_idx = np.arange(2, m.nq + m.nv)
        actuated = m.actuator_trnid[:, 0]
        self.pos_idx = m.jnt_qposadr[actuated].copy()
        self.vel_idx = m.nq + m.jnt_dofadr[actuated]
        self.x_vel = m.nq  # the root's forward (world x) velocity in x
        home_q, home_v = m.qpos0.copy(), np.zeros(m.nv)
        home_q[2] = 1.4  # Gymnasium's standing height
        self._seeds: dict[str, int] = {}

        def condition(name, seed, rng):
            q = home_q + rng.uniform(-config.init_noise, config.init_noise, m.nq)
            q[3:7] /= np.linalg.norm(q[3:7])
            v = home_v + rng.uniform(-config.init_noise, config.init_noise, m.nv)
            self._seeds[name] = seed
            return Condition(name, tuple(q.tolist()), tuple(v.tolist()))

        rng = np.random.default_rng(0)
        train = tuple(condition(f"train{i}", i, rng) for i in range(config.train))
        test = tuple(condition(f"test{i}", 1000 + i, rng) for i in range(config.test))
        home = Condition("home", tuple(home_q.tolist()), tuple(home_v.tolist()))
        self.train_conditions, self.test_conditions = train, test  # (task.dt reads the first's model)
        pushed_train, pushed_test = push_conditions(self, home, "train"), push_conditions(self, home, "test")
        for c in pushed_train or ():
            self._seeds[c.name] = 0
        for c in pushed_test or ():
            self._seeds[c.name] = 1000
        self.train_conditions = pushed_train or train
        self.test_conditions = pushed_test or test

    @cached_property
    def _model(self) -> mujoco.MjModel:
        return load_model(self.xml)

    def make_model(self, condition: Condition) -> mujoco.MjModel:
        model = load_model(self.xml)
        nrow, ncol = int(model.hfield_nrow[0]), int(model.hfield_ncol[0])
        model.hfield_data[:] = terrain(self.config, self._seeds.get(condition.name, 0), nrow, ncol).reshape(-1)
        return model

    def terrain_height_at(self, condition: Condition, x: float, y: float = 0.0) -> float:
        """The ground's elevation (m) under (x, y) on the condition's terrain (nearest cell)."""
        model = self.model(condition)
        nrow, ncol = int(model.hfield_nrow[0]), int(model.hfield_ncol[0])
        col = int(round((x - X_RANGE[0]) / (X_RANGE[1] - X_RANGE[0]) * (ncol - 1)))
        row = int(round((y - Y_RANGE[0]) / (Y_RANGE[1] - Y_RANGE[0]) * (nrow - 1)))
        data = model.hfield_data.reshape(nrow, ncol)
        return float(data[np.clip(row, 0, nrow - 1), np.clip(col, 0, ncol - 1)] * model.hfield_size[0, 2])

    def state(self, phys, condition):
        return np.concatenate([phys.qpos, phys.qvel], axis=1)

    def cost_terms(self, x, u, t):
        c = self.config
        q = x[3:7]
        up_z = 1.0 - 2.0 * (q[1] ** 2 + q[2] ** 2)
        v = c.v_target if c.ramp_time == 0 else c.v_target * jnp.minimum(1.0, t * self.dt / c.ramp_time)
        return {
            "speed": c.w_speed * (x[self.x_vel] - v) ** 2,
            "lateral": c.w_lateral * x[self.x_vel + 1] ** 2,
            "height": c.w_height * (x[2] - c.z_target) ** 2,
            "upright": c.w_upright * (1.0 - up_z),
            "action": c.w_action * jnp.sum(u**2),
        }

    def unhealthy(self, X: np.ndarray) -> np.ndarray:
        """Per-step fall indicator [N, T] of rollouts X [N, T, dX]."""
        lo, hi = self.config.healthy_z
        return ~((lo < X[..., 2]) & (X[..., 2] < hi))

    def metric(self, X, U, condition):
        bad = self.unhealthy(X)
        end = np.where(bad.any(-1), bad.argmax(-1), X.shape[1] - 1)
        return X[np.arange(X.shape[0]), end, 0] - X[:, 0, 0]

