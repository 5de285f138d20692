"""Planar locomotion: swimmer, hopper and walker (Levine & Abbeel 2014 sec. 5; Schulman et al. 2015).

Models are Gymnasium's MuJoCo swimmer, hopper and walker2d (v5), copied into
assets/ with the Euler integrator (see the header of each file). A joint named
`root*` or `slider*` is one of the planar root's degrees of freedom.

State x = [qpos; qvel] (dX = 2 nq): the root's x (and, for the swimmer, y)
position, its height and pitch where it has them, the joint angles, and all
velocities. The policy observes x without the root's horizontal position
(Gymnasium's `exclude_current_positions_from_observation`), so o does not
grow as the robot travels. Actions are the joint motors' commands in [-1, 1]
(MuJoCo clamps them; the gear turns them into torques).

Costs, per control step (terms reported separately by `cost_terms`):
- swimmer: -w_forward vx + w_action |u|^2 (vx: the x-velocity of the front link's frame,
  qvel of the root's x slider, which is Gymnasium's forward velocity);
- hopper:  -w_forward vx + w_height (z - z_target)^2 + w_upright pitch^2 + w_action |u|^2;
- walker:  w_speed (vx - v_target)^2 + the hopper's height, upright and action terms,
  the cost of Levine & Koltun's walker (track a forward speed, keep the torso upright at a height).

Metrics (higher is better), from the root's x position x_t:
- swimmer: distance x_{T-1} - x_0;
- hopper:  distance up to the first unhealthy step (the episode's end otherwise), and
  `fell` = 1 when any step is unhealthy by Gymnasium's Hopper-v5 checks;
- walker:  distance x_{T-1} - x_0 of rollouts that did not fall, NaN for those that
  did (aggregate with nanmean: the paper's "average distance travelled on rollouts
  that did not fall"), and `fell` by Gymnasium's Walker2d-v5 checks.

Conditions: the standing pose (train0: Gymnasium's initial pose for the swimmer
and hopper; the walker's bends the knees off their joint limits), and poses
whose qpos and qvel are perturbed uniformly by +-init_noise (Gymnasium's reset
noise); train and test perturbations come from different seeds.

The swimmer starts at rest (the algorithm builds its initial controllers) unless
`start="wave"`: then every condition starts from an open-loop travelling wave,
u = (sin w t, sin(w t + lag)) with action noise (`Swimmer.initial_controller`).

The walker ships a demonstration gait made by scripts/make_demo.py
(iterative LQR with MuJoCo's finite-difference derivatives from the standing
pose) and the time-varying feedback gains that stabilize it: `Walker.demo()`
and `Walker.demo_controller()` (`policysearch.tasks.demo`).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import math
import os
import time
from functools import cached_property
from typing import TYPE_CHECKING, ClassVar

import mujoco
import numpy as np

import policysearch
from policysearch._lazy import lazy
from policysearch.config import GaitConfig
from policysearch.tasks.base import CanFall, Condition, Push, Task, TaskOptionError, check_ranges, load_model
from policysearch.tasks.demo import Demo, Demonstrated, model_digest, read_demo, tracking_controller  # noqa: F401

if TYPE_CHECKING:
    from policysearch.lingauss import LinearGaussian

jax = lazy("jax")  # imported on first use (listing tasks does not load JAX)
jnp = lazy("jax.numpy")


# ----------------------------------------------------------------------------- configs


@dataclasses.dataclass(frozen=True)
class SwimmerConfig:
    """Settings of swimmer-v0, the 3-link swimmer in a viscous fluid (paper 3 sec. 5)."""

    T: int = 100  # control steps per episode (5 s)
    frame_skip: int = 5  # physics steps (10 ms) per control step
    w_forward: float = 1.0  # reward per m/s of forward velocity
    w_action: float = 1e-2  # action penalty per unit command squared
    init_noise: float = 0.1  # half-width of the initial qpos/qvel perturbation (Gymnasium's)
    train: int = 2  # training conditions (the first is the unperturbed pose)
    test: int = 2  # test conditions
    # The initial controllers: "rest", the algorithm's own (LQR holding the start pose); or
    # "wave", an open-loop travelling wave u = (sin w t, sin(w t + lag)) at full command with
    # Gaussian noise of std wave_std (docs/design.md, "The swimmer's distance").
    start: str = "rest"  # rest (the algorithm's initial controllers) or wave (an open-loop travelling wave)
    wave_freq: float = 6.0  # rad/s (with wave_lag about the fastest wave of a sweep over 10 s)
    wave_lag: float = -1.26  # rad, the second joint's phase: sin(w t + lag); negative swims forward
    wave_std: float = 0.1  # std of the wave controller's action noise (commands are in [-1, 1])

    def __post_init__(self):
        check_ranges(self, nonnegative=("w_action", "init_noise"), positive=("wave_std",),
                     within={"wave_freq": (-1e3, 1e3), "wave_lag": (-100.0, 100.0), "wave_std": (0.0, 10.0)},
                     choices={"start": SWIMMER_STARTS})


@dataclasses.dataclass(frozen=True)
class HopperConfig:
    """Settings of hopper-v0, the planar one-legged hopper (paper 1). Healthy ranges are Gymnasium's Hopper-v5."""

    T: int = 300  # control steps per episode (3 s)
    frame_skip: int = 5  # physics steps (2 ms) per control step
    w_forward: float = 1.0  # reward per m/s of forward velocity
    w_height: float = 10.0  # penalty per m^2 of torso height error
    z_target: float = 1.25  # torso height of the standing pose (m)
    w_upright: float = 1.0  # penalty per rad^2 of torso pitch
    w_action: float = 0.05  # action penalty per unit command squared
    healthy_z: tuple[float, float] = (0.7, float("inf"))  # torso height range (m)
    healthy_angle: tuple[float, float] = (-0.2, 0.2)  # torso pitch range (rad)
    healthy_state: tuple[float, float] = (-100.0, 100.0)  # range of qpos[2:] and qvel
    init_noise: float = 5e-3  # half-width of the initial qpos/qvel perturbation (Gymnasium's)
    train: int = 2  # training conditions (the first is the unperturbed pose)
    test: int = 2  # test conditions

    def __post_init__(self):
        check_ranges(self, nonnegative=("w_height", "w_upright", "w_action", "init_noise"),
                     intervals=("healthy_z", "healthy_angle", "healthy_state"))


PUSH_INITS = ("demo", "plan")
SWIMMER_STARTS = ("rest", "wave")


@dataclasses.dataclass(frozen=True)
class WalkerConfig:
    """Settings of walker-v0, the planar biped (paper 3 sec. 5). Healthy ranges are Gymnasium's Walker2d-v5.

    The shipped demonstration (assets/walker_demo.npz) was optimized by
    scripts/make_demo.py for these settings: changing the cost, frame_skip
    or the standing pose calls for a new one; a shorter T uses its first T steps.
    """

    T: int = 500  # control steps per episode (5 s)
    frame_skip: int = 5  # physics steps (2 ms) per control step
    v_target: float = 1.0  # forward speed to track (m/s)
    w_speed: float = 1.0  # penalty per (m/s)^2 of speed error
    w_height: float = 10.0  # penalty per m^2 of torso height error
    z_target: float = 1.2  # torso height to hold (m), as MuJoCo MPC's walker; straight legs give 1.21
    w_upright: float = 1.0  # penalty per rad^2 of torso pitch
    w_action: float = 0.05  # action penalty per unit command squared (MuJoCo MPC walker: 0.1 r^2 / 2)
    healthy_z: tuple[float, float] = (0.8, 2.0)  # torso height range (m)
    healthy_angle: tuple[float, float] = (-1.0, 1.0)  # torso pitch range (rad)
    healthy_state: tuple[float, float] = (-np.inf, np.inf)  # Walker2d-v5 does not bound qpos[2:] and qvel
    # Standing pose (x, z, pitch, then hip, knee, ankle of the right and left legs): knees slightly
    # bent, off the joint limits at 0 where Gymnasium's pose sits, feet flat and 3.6 cm above the
    # floor (they touch it at z = 1.2038) so that initial noise does not push them into it.
    home_qpos: tuple[float, ...] = (0.0, 1.24, 0.0, -0.05, -0.1, 0.15, -0.05, -0.1, 0.15)
    init_noise: float = 5e-3  # half-width of the initial qpos/qvel perturbation (Gymnasium's)
    train: int = 2  # training conditions (the first is the unperturbed pose)
    test: int = 2  # test conditions
    # Push recovery (paper 2): with pushes given, each push is one condition from the standing
    # pose (and `train`/`test` are not used for that split): a horizontal force on the torso.
    train_push_force: tuple[float, ...] = ()  # N, + forward, - backward; one training condition each
    train_push_onset: tuple[float, ...] = ()  # s from the start, one per train_push_force
    test_push_force: tuple[float, ...] = ()  # N, the test conditions' pushes
    test_push_onset: tuple[float, ...] = ()  # s, one per test_push_force
    push_duration: float = 0.1  # s every push lasts (paper 2: 100 ms); a multiple of the control step
    # The push conditions' initial controllers: "demo", the demonstration's stabilized gait; or
    # "plan", per push a receding-horizon iLQR gait through it (the demonstration's planner, with
    # the push in the model) and the gains that stabilize it, cached on disk (`Walker.push_plan`).
    push_init: str = "demo"

    def __post_init__(self):
        check_ranges(self, nonnegative=("w_speed", "w_height", "w_upright", "w_action", "init_noise"),
                     positive=("push_duration",), intervals=("healthy_z", "healthy_angle", "healthy_state"),
                     choices={"push_init": PUSH_INITS})
        for split in ("train", "test"):
            force, onset = getattr(self, f"{split}_push_force"), getattr(self, f"{split}_push_onset")
            if len(force) != len(onset):
                raise TaskOptionError(f"task options {split}_push_force and {split}_push_onset need one value "
                                      f"per push; got {len(force)} and {len(onset)}")


# ----------------------------------------------------------------------------- shared parts


def push_conditions(task, home: Condition, split: str) -> tuple[Condition, ...] | None:
    """The split's push conditions from the standing pose (None when the config has none).

    Raises:
      TaskOptionError: a push that does not fit the horizon or the control step.
    """
    c = task.config
    forces, onsets = getattr(c, f"{split}_push_force"), getattr(c, f"{split}_push_onset")
    angles = getattr(c, f"{split}_push_angle", ()) or (0.0,) * len(forces)  # degrees from +x, horizontal
    if not forces:
        return None
    if len(angles) != len(forces):
        raise TaskOptionError(f"task option {split}_push_angle needs one value per push ({len(forces)}); "
                              f"got {len(angles)}")
    dt, horizon = task.dt, task.T * task.dt
    steps = c.push_duration / dt
    if abs(steps - round(steps)) > 1e-6:
        raise TaskOptionError(f"task option push_duration={c.push_duration!r} is not a multiple of the control step "
                              f"({dt:g} s)")
    out = []
    for i, (force, onset, angle) in enumerate(zip(forces, onsets, angles)):
        if not math.isfinite(force) or not math.isfinite(onset):
            raise TaskOptionError(f"task option {split}_push_force/onset push {i} ({force!r} N at {onset!r} s) is not "
                                  "finite")
        start = onset / dt
        if onset < 0 or abs(start - round(start)) > 1e-6:
            raise TaskOptionError(f"task option {split}_push_onset={onset!r} must be >= 0 and a multiple of the "
                                  f"control step ({dt:g} s)")
        if onset + c.push_duration > horizon + 1e-9:
            raise TaskOptionError(f"task option {split}_push_onset={onset!r} with push_duration={c.push_duration!r} "
                                  f"ends past the horizon ({horizon:g} s = T {task.T} x {dt:g} s)")
        a = math.radians(angle)
        push = Push("torso", (float(force) * math.cos(a), float(force) * math.sin(a), 0.0), int(round(start)),
                    int(round(steps)))
        out.append(Condition(f"{split}{i}", home.qpos, home.qvel, home.goal, push))
    return tuple(out)


def perturbed(condition: Condition, rng: np.random.Generator, scale: float, name: str) -> Condition:
    """The condition with qpos and qvel moved uniformly by up to +-scale."""
    qpos = np.asarray(condition.qpos) + rng.uniform(-scale, scale, len(condition.qpos))
    qvel = np.asarray(condition.qvel) + rng.uniform(-scale, scale, len(condition.qvel))
    return Condition(name, tuple(qpos.tolist()), tuple(qvel.tolist()), condition.goal)


class PlanarLocomotion(Task):
    """A planar robot whose state is [qpos; qvel] and whose root moves along x.

    Subclasses name the model file, how many root position coordinates the policy
    does not observe, and the cost; `distance` is their shared metric.
    """

    xml: ClassVar[str]  # model file in assets/
    hidden_root: ClassVar[int] = 1  # leading qpos entries left out of the observation
    metric_lower_is_better = False
    camera = "track"
    state_is_qpos_qvel = True

    def __init__(self, config):
        self.config = config
        self.T = config.T
        self.frame_skip = config.frame_skip
        model = self._model
        nq, nv = model.nq, model.nv
        joints = [model.joint(j).name for j in range(model.njnt)]
        assert nq == nv == len(joints), "planar tasks have one scalar qpos per joint"
        self.state_labels = tuple(f"q_{j}" for j in joints) + tuple(f"qd_{j}" for j in joints)
        self.obs_idx = np.concatenate([np.arange(self.hidden_root, nq), nq + np.arange(nv)])
        actuated = model.actuator_trnid[:, 0]
        self.pos_idx = model.jnt_qposadr[actuated].copy()
        self.vel_idx = nq + model.jnt_dofadr[actuated]
        self.x_vel = nq  # index of the root's forward velocity in x
        home = Condition("train0", self.home_qpos(model), (0.0,) * nv)
        rng = np.random.default_rng(0)
        self.train_conditions = (home,) + tuple(
            perturbed(home, rng, config.init_noise, f"train{i}") for i in range(1, config.train)
        )
        rng = np.random.default_rng(1)
        self.test_conditions = tuple(perturbed(home, rng, config.init_noise, f"test{i}") for i in range(config.test))

    @cached_property
    def _model(self) -> mujoco.MjModel:
        return load_model(self.xml)

    def home_qpos(self, model: mujoco.MjModel) -> tuple[float, ...]:
        """The standing pose: the model's reference configuration."""
        return tuple(model.qpos0.tolist())

    def make_model(self, condition: Condition) -> mujoco.MjModel:
        # Conditions differ only in the initial state, but each gets its own MjModel: the
        # lockstep sampler pools its MjData per model object, so conditions sharing one
        # model would be simulated on the same MjData.
        return load_model(self.xml)

    def state(self, phys, condition):
        return np.concatenate([phys.qpos, phys.qvel], axis=1)

    def distance(self, X: np.ndarray, until: np.ndarray | None = None) -> np.ndarray:
        """Forward travel x_end - x_0 of each rollout X [N, T, dX]; x_end is X[:, until] if given ([N] int)."""
        end = np.full(X.shape[0], X.shape[1] - 1) if until is None else until
        return X[np.arange(X.shape[0]), end, 0] - X[:, 0, 0]

    def metric(self, X, U, condition):
        return self.distance(X)


class LeggedLocomotion(CanFall, PlanarLocomotion):
    """Hopper and walker: a planar root (x, z, pitch) over legs, which can fall.

    `unhealthy` applies Gymnasium's checks (torso height and pitch ranges, and
    for the hopper a bound on the other coordinates); the cost shares the
    height, upright and action terms.
    """

    def unhealthy(self, X: np.ndarray) -> np.ndarray:
        """Per-step fall indicator [N, T] of rollouts X [N, T, dX]."""
        c = self.config
        z, pitch = X[..., 1], X[..., 2]
        bad = ~((c.healthy_z[0] < z) & (z < c.healthy_z[1]))
        bad |= ~((c.healthy_angle[0] < pitch) & (pitch < c.healthy_angle[1]))
        rest = X[..., 2:]  # Gymnasium's state_vector()[2:]: qpos[2:] and qvel
        bad |= ~np.all((c.healthy_state[0] < rest) & (rest < c.healthy_state[1]), axis=-1)
        return bad

    def posture_terms(self, x: jax.Array, u: jax.Array) -> dict[str, jax.Array]:
        c = self.config
        return {
            "height": c.w_height * (x[1] - c.z_target) ** 2,
            "upright": c.w_upright * x[2] ** 2,
            "action": c.w_action * jnp.sum(u**2),
        }


# ----------------------------------------------------------------------------- tasks


class Swimmer(PlanarLocomotion):
    name = "swimmer"
    version = 0
    metric_name = "distance travelled forward (m)"
    xml = "swimmer.xml"
    hidden_root = 2  # x and y

    def __init__(self, config: SwimmerConfig = SwimmerConfig()):
        super().__init__(config)

    def cost_terms(self, x, u, t):
        c = self.config
        return {"forward": -c.w_forward * x[self.x_vel], "action": c.w_action * jnp.sum(u**2)}

    def initial_controller(self, condition: Condition) -> LinearGaussian | None:
        """start="wave": the open-loop travelling wave, K [T, dU, dX] = 0, k [T, dU] with
        k_tj = sin(wave_freq t dt + j wave_lag), covariance wave_std^2 I [T, dU, dU]; used by
        every algorithm that starts from linear-Gaussian controllers (all but trpo).
        "rest": None, the algorithm's default."""
        c = self.config
        if c.start != "wave":
            return None
        t = np.arange(self.T) * self.dt
        U = np.stack([np.sin(c.wave_freq * t + j * c.wave_lag) for j in range(self.dU)], axis=-1)
        return tracking_controller(np.zeros((self.T, self.dX)), U, np.zeros((self.T, self.dU, self.dX)), c.wave_std)


class Hopper(LeggedLocomotion):
    name = "hopper"
    version = 0
    metric_name = "distance travelled before falling (m)"
    xml = "hopper.xml"

    def __init__(self, config: HopperConfig = HopperConfig()):
        super().__init__(config)

    def cost_terms(self, x, u, t):
        return {"forward": -self.config.w_forward * x[self.x_vel], **self.posture_terms(x, u)}

    def metric(self, X, U, condition):
        bad = self.unhealthy(X)
        first_bad = np.where(bad.any(-1), bad.argmax(-1), X.shape[1] - 1)
        return self.distance(X, until=first_bad)


DEMO_FILE = "walker_demo.npz"


class Walker(Demonstrated, LeggedLocomotion):
    name = "walker"
    version = 0
    metric_name = "distance travelled by rollouts that did not fall (m)"
    xml = "walker.xml"
    demo_file = DEMO_FILE

    def __init__(self, config: WalkerConfig = WalkerConfig()):
        super().__init__(config)
        home = Condition("train0", self.config.home_qpos, (0.0,) * self._model.nv)
        self.train_conditions = push_conditions(self, home, "train") or self.train_conditions
        self.test_conditions = push_conditions(self, home, "test") or self.test_conditions

    def home_qpos(self, model):
        return self.config.home_qpos

    def cost_terms(self, x, u, t):
        c = self.config
        return {"speed": c.w_speed * (x[self.x_vel] - c.v_target) ** 2, **self.posture_terms(x, u)}

    def metric(self, X, U, condition):
        return np.where(self.fell(X), np.nan, self.distance(X))

    # ----- demonstration (Demonstrated: demo(), demo_controller()) -----
    # push_init="plan": the demonstration's planner, and gains that ignore a step's outlying
    # derivatives (docs/design.md, "Push recovery on the walker")
    push_planner: ClassVar[GaitConfig] = GaitConfig(outlier_factor=50.0)

    def initial_controller(self, condition: Condition) -> LinearGaussian:
        """Paper 3 initializes the walker from a demonstration stabilized by linear feedback;
        with push_init="plan" a push condition starts from its own recovery plan instead."""
        if condition.push is not None and self.config.push_init == "plan":
            plan = self.push_plan(condition)
            return tracking_controller(plan.X, plan.U, plan.K, 0.05)
        return self.demo_controller()

    def push_plan(self, condition: Condition, gait: GaitConfig | None = None, log=None) -> Demo:
        """A push condition's recovery gait: receding-horizon iLQR through the push with the
        demonstration's planner (`ilqr.plan_gait` with `gait`, default `push_planner`: the
        demonstration's settings with `outlier_factor` 50; the push in the model) and the
        tracking gains around it, X [T, dX], U [T, dU], K [T, dU, dX].

        Planning takes minutes (1.5-2.5 on 2 cores for T = 500), so a plan is kept in
        $POLICYSEARCH_PLAN_CACHE (default $XDG_CACHE_HOME/policysearch/plans; "off": not
        kept) as an .npz named by the SHA-256 of everything it depends on: the model file, the
        task's settings, the condition, the planner's settings and MuJoCo's version. log(text)
        reports progress (default: the `policysearch` logger)."""
        from policysearch import ilqr  # imports JAX and the planner: only when a plan is needed

        gait_cfg = self.push_planner if gait is None else gait
        settings = {k: v for k, v in dataclasses.asdict(self.config).items()
                    if not k.startswith(("train", "test")) and k != "push_init"}
        # "plan": the planner's own version (2: iLQR's exact predicted change and convergence rule)
        key = {"plan": 2, "model_sha256": model_digest(self.xml), "task": settings,
               "condition": dataclasses.asdict(condition) | {"name": None}, "gait": dataclasses.asdict(gait_cfg),
               "mujoco": mujoco.__version__}
        blob = json.dumps(key, sort_keys=True, default=str)
        cache = policysearch.cache_dir("POLICYSEARCH_PLAN_CACHE", "plans")
        path = None if cache is None else cache / f"walker-push-{hashlib.sha256(blob.encode()).hexdigest()[:24]}.npz"
        if path is not None and path.is_file():
            try:
                plan = read_demo(path)
                if plan.X.shape == (self.T, self.dX) and plan.K.shape == (self.T, self.dU, self.dX):
                    return plan
            except (OSError, ValueError, KeyError):
                pass  # unreadable or foreign: plan again and overwrite it
        say = log or logging.getLogger("policysearch").info
        push = condition.push
        say(f"walker: planning the recovery from {push.force[0]:+g} N at step {push.onset} "
            f"(receding-horizon iLQR over {self.T + gait_cfg.tail} steps; minutes, cached afterwards)")
        t0 = time.perf_counter()

        def report(w, res):
            if (w // gait_cfg.commit) % 50 == 0:
                say(f"  step {w:4d} of {self.T + gait_cfg.tail}, torso z {res.traj.X[0, 1]:.2f}, "
                    f"{time.perf_counter() - t0:.0f} s")

        gait, K = ilqr.plan_gait(self, condition, self.T + gait_cfg.tail, gait_cfg, untracked=(0,), log=report)
        plan = Demo(gait.X[: self.T], gait.U[: self.T], K[: self.T],
                    key | {"fell": bool(self.fell(gait.X[None, : self.T])[0]), "runtime_s": time.perf_counter() - t0})
        if plan.meta["fell"]:
            say(f"walker: the recovery plan for {push.force[0]:+g} N at step {push.onset} falls (kept as the start)")
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_suffix(f".{os.getpid()}.tmp.npz")  # processes planning alike do not collide
            np.savez(tmp, X=plan.X, U=plan.U, K=plan.K, meta=np.asarray(json.dumps(plan.meta, default=str)))
            os.replace(tmp, path)
        return plan

    def phase_policy(self, velocity_weight: float = 0.05, action_std: float = 0.0) -> "PhasePolicy":
        """The demonstration as a stationary policy of the observation (`PhasePolicy`)."""
        demo = self.demo()
        return PhasePolicy(demo.X, demo.U, demo.K, self.obs_idx, self._model.nq - self.hidden_root,
                           velocity_weight, action_std)


class WalkerV1(Walker):
    """walker-v1: walker-v0 with its demonstration's gains re-made without derivative outliers.
    The nominal gait is walker-v0's, bit for bit; its tracking gains had spikes where a finite
    difference crossed a contact's activation (|K| 2361 at step 310, 693 at 153, 519 at 454,
    against a median of 8), which the controllers trained from it inherit. Here those steps
    take their neighbours' linearization (`outlier_factor` 50, as the push plans do): the
    largest |K| is 18 (`scripts/make_demo.py --task walker --nominal
    src/policysearch/tasks/assets/walker_demo.npz`; docs/design.md, "walker-v1")."""

    version = 1
    demo_file = "walker_demo_v1.npz"
    demo_planner: ClassVar[GaitConfig] = Walker.push_planner  # the push plans' settings, outlier_factor 50


class PhasePolicy:
    """A time-indexed tracking controller u_t = U_t + K_t (x - X_t) made stationary: at every
    state the phase is the nearest nominal state in the observation,

        tau(x) = argmin_t sum_i w_i ((o_i(x) - o_i(X_t)) / s_i)^2,

    with s_i the nominal's spread of coordinate i and w_i = 1 for positions, `velocity_weight`
    for velocities; then u = U_tau + K_tau (x - X_tau) with the unobserved root position's
    difference set to 0 (the gait may run ahead or behind), clipped to [-1, 1]. A sampler
    policy (`policy(t, x, noise)`, t unused) that a network can imitate, since it depends on the
    observation alone (docs/design.md, "Walker"). Shapes: X [T, dX], U [T, dU],
    K [T, dU, dX]; obs_idx [dO], the first n_pos of them positions."""

    def __init__(self, X, U, K, obs_idx, n_pos: int, velocity_weight: float = 0.05, action_std: float = 0.0):
        self.X, self.U, self.K, self.obs_idx = np.asarray(X), np.asarray(U), np.asarray(K), np.asarray(obs_idx)
        self.action_std = action_std
        self._scale = self.X[:, self.obs_idx].std(0) + 1e-3
        self._w = np.ones(len(self.obs_idx))
        self._w[n_pos:] = velocity_weight
        self._hidden = np.setdiff1d(np.arange(self.X.shape[1]), self.obs_idx)

    def phase(self, x: np.ndarray) -> np.ndarray:
        """tau [n] of states x [n, dX]."""
        d = (self.X[None, :, self.obs_idx] - x[:, None, self.obs_idx]) / self._scale
        return np.argmin(np.einsum("ntd,d->nt", d**2, self._w), axis=1)

    def mean(self, x: np.ndarray) -> np.ndarray:
        """u [..., dU] of states x [..., dX]."""
        flat = x.reshape(-1, x.shape[-1])
        tau = self.phase(flat)
        dx = flat - self.X[tau]
        dx[:, self._hidden] = 0.0
        u = self.U[tau] + np.einsum("nux,nx->nu", self.K[tau], dx)
        return np.clip(u, -1.0, 1.0).reshape(x.shape[:-1] + (self.U.shape[1],))

    def __call__(self, t, x, noise):
        return self.mean(x) + self.action_std * noise
