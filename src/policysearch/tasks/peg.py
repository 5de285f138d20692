"""peg2d and peg3d: an arm holding a peg of length 0.5 must insert it into a slot.

Levine & Abbeel 2014, sec. 5 (docs/maths.md sec. 6). The peg is the arm's last
link; its two ends carry sites, the tip (the end that goes in first) and the top
(the wrist). The slot is 0.1 wide and 0.3 deep (the peg is 0.04 thick), cut into a
table whose edges around it are chamfered by 0.04; only the peg collides, and
only with the slot. peg2d: a planar 3-link arm, a flat table at the same height in
every condition, the slot somewhere along it within 0.2 of the centre of the slot
region (training slots at -0.2, -0.1, 0.1, 0.2, test slots at -0.15, -0.05, 0.05,
0.15); the peg starts upright 0.03 above the table (v1: 0.1), 0.15 left of the
leftmost slot, so that one sweep along the surface finds every slot (paper 3's
Figure 2: "the end effector follows the surface to find the slot"). peg3d: the
same chain on a yaw joint (4 joints), a square hole within 0.1 of the centre,
the peg starting above the centre. A condition is a slot position: the slot body
moves, so each condition has its own MuJoCo model (the MJCF template with the
slot's pos set). Every condition starts from the same joint state, clear of
every slot.

State (P = 2 coordinates per point in 2D, x and z; 3 in 3D):

    x = [q (nj), qd (nj), tip - s (P), top - s (P), v_tip (P), v_top (P)]

with s the centre of the slot's bottom: joint angles and velocities, then the
peg's end points relative to the slot bottom and their velocities (the reference
code's end-effector points and point velocities), read from framepos and
framelinvel sensors. peg2d: nj = 3, dX = 14; peg3d: nj = 4, dX = 20. Actions are
the joint torques (dU = nj) in units of the motors' gears, which are chosen so
that d qdd / d u (Task.accel_gain) is about the identity at the start (peg2d-v1
and v2 keep v0's gears; their folded starts give the shoulder 1.46-1.47): unit
actions, and the LQR's initial noise (init_var 1) moves the peg by centimetres.
T = 100 steps of dt = 0.05 s (5 s); the arm is gravity-compensated.

Observation: the joint angles and velocities only, o = x[:2 nj]; nothing in it
depends on the slot position, so a policy must find the slot by feel.

Cost, after the reference code's end-effector cost: a small action penalty plus
the l1/l2 penalty on the offset d of both peg points to their targets in the slot
(the tip at the slot bottom, the top straight above it, so that the peg is upright;
the top's height offset is weighted by wp_top_height, 0 by default),

    l(x, u, t) = wu |u|^2 + wp w_t (1/2 l2 |d|^2 + l1 sqrt(alpha + |d|^2)),

with the reference code's ramp w_t = ((t+1)/T)^ramp (quadratic by default; peg2d-v2:
the square root), times wp_final at the last step.

Metric: the minimum over time of the distance between the peg's tip and the slot
bottom (the peg is 0.5 long: above 0.5 it was never inserted); extra metric
`inserted`: 1 where that distance fell below 0.1, so its mean is the fraction of
rollouts that inserted the peg.
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

from policysearch._lazy import lazy
from policysearch.tasks.base import Condition, ModelError, Task, check_ranges, l1_l2, load_spec

jax = lazy("jax")  # imported on first use (listing tasks does not load JAX)
jnp = lazy("jax.numpy")

PEG_LENGTH = 0.5
INSERTED_BELOW = 0.1  # tip-to-bottom distance under which a rollout counts as inserted
LINKS = (0.5, 0.5)  # lengths of the two links before the peg (both MJCF files)


def planar_ik(wrist: np.ndarray, peg_angle: float, elbow_up: bool = True) -> np.ndarray:
    """Joint angles (shoulder, elbow, wrist) of the planar chain that put the wrist at
    `wrist` [2] (in the arm's plane, from the shoulder) with the peg pointing at
    `peg_angle` (radians from the plane's x axis; -pi/2 points straight down)."""
    a, b = LINKS
    r2 = float(wrist @ wrist)
    c2 = (r2 - a * a - b * b) / (2 * a * b)
    if not -1.0 <= c2 <= 1.0:
        raise ValueError(f"wrist position {wrist} is out of the arm's reach {a + b}")
    q2 = np.arccos(c2) * (-1.0 if elbow_up else 1.0)
    q1 = np.arctan2(wrist[1], wrist[0]) - np.arctan2(b * np.sin(q2), a + b * np.cos(q2))
    return np.array([q1, q2, peg_angle - q1 - q2])


def _disk_points(n: int, radius: float, phase: float) -> np.ndarray:
    """n points on a circle of the given radius, evenly spaced from angle `phase` [n, 2]."""
    angles = phase + 2 * np.pi * np.arange(n) / n
    return radius * np.stack([np.cos(angles), np.sin(angles)], -1)


class _PegTask(Task):
    """What peg2d and peg3d share; subclasses set the geometry and the conditions."""

    # A rollout whose state leaves |x| < 20 has diverged: the arm spins (tens of rad/s, joint
    # angles past a turn) and its feedback then commands torques of 100-1000. Working rollouts
    # stay below 3 (docs/design.md, "Rollouts that spin the arm").
    max_abs_state = 20.0
    metric_name = "min distance of peg tip to slot bottom"
    extra_metric_names = ("inserted",)
    xml: str  # MJCF template
    axes: tuple[int, ...]  # world coordinates that the state carries per point
    nj: int  # joints

    def _setup(self, config, slots_train: np.ndarray, slots_test: np.ndarray, q0: np.ndarray):
        """Sets the attributes of Task from a config and the slot bottoms [4, 3] of each split."""
        self.config = config
        self.T = config.T
        self.frame_skip = config.frame_skip
        nj, P = self.nj, len(self.axes)
        names = "xyz"
        pts = [f"{p}_d{names[a]}" for p in ("tip", "top") for a in self.axes]
        vels = [f"{p}_v{names[a]}" for p in ("tip", "top") for a in self.axes]
        self.state_labels = (
            tuple(f"q{i}" for i in range(nj)) + tuple(f"qd{i}" for i in range(nj)) + tuple(pts) + tuple(vels)
        )
        self.obs_idx = np.arange(2 * nj)
        self.pos_idx = np.arange(nj)
        self.vel_idx = np.arange(nj, 2 * nj)
        self.points_idx = np.arange(2 * nj, 2 * nj + 2 * P)  # [tip - s, top - s]
        self.tip_idx = self.points_idx[:P]
        # Targets of [tip - s, top - s]: the tip at the bottom, the top PEG_LENGTH above it.
        self.points_target = np.concatenate([np.zeros(P), np.eye(P)[-1] * PEG_LENGTH])
        # Per-coordinate weights of the offsets (the reference code's wp vector): the top's height is
        # weighted by wp_top_height, its horizontal offset fully.
        self.points_weight = np.concatenate([np.ones(P), np.ones(P - 1), [config.wp_top_height]])
        zero = (0.0,) * nj
        q0 = tuple(float(v) for v in q0)
        self.train_conditions = tuple(
            Condition(f"train{i}", q0, zero, goal=tuple(map(float, s))) for i, s in enumerate(slots_train)
        )
        self.test_conditions = tuple(
            Condition(f"test{i}", q0, zero, goal=tuple(map(float, s))) for i, s in enumerate(slots_test)
        )

    def make_model(self, condition: Condition) -> mujoco.MjModel:
        """The MJCF template with the slot body at the condition's slot bottom (condition.goal)."""
        spec = load_spec(self.xml)
        spec.body("slot").pos = condition.goal
        try:
            return spec.compile()
        except ValueError as e:  # MuJoCo's compile errors
            raise ModelError(f"model {self.xml} does not compile: {str(e).splitlines()[0]}") from None

    def state(self, phys, condition):
        # Sensors, in MJCF order: tip position, top position, tip velocity, top velocity (world frame).
        s = np.asarray(condition.goal)
        ax = list(self.axes)
        tip, top = phys.sensordata[:, 0:3] - s, phys.sensordata[:, 3:6] - s
        v_tip, v_top = phys.sensordata[:, 6:9], phys.sensordata[:, 9:12]
        return np.concatenate(
            [phys.qpos, phys.qvel, tip[:, ax], top[:, ax], v_tip[:, ax], v_top[:, ax]], axis=1
        )

    def distance_weight(self, t: jax.Array) -> jax.Array:
        """w_t: the reference code's ramp ((t+1)/T to the power `ramp`), times wp_final at the last step."""
        c = self.config
        w = ((t + 1) / self.T) ** c.ramp
        return jnp.where(t == self.T - 1, c.wp_final, 1.0) * w

    def cost_terms(self, x: jax.Array, u: jax.Array, t: jax.Array) -> dict[str, jax.Array]:
        c = self.config
        final = self.distance_weight(t)
        d = self.points_weight * (x[self.points_idx] - self.points_target)
        return {
            "action": c.wu * jnp.sum(u**2),
            "distance": c.wp * final * l1_l2(d, c.l1, c.l2, c.alpha),
        }

    def tip_distance(self, X: np.ndarray) -> np.ndarray:
        """Distance of the tip to the slot bottom at every step: X [N, T, dX] -> [N, T]."""
        return np.linalg.norm(X[..., self.tip_idx], axis=-1)

    def metric(self, X, U, condition):
        return self.tip_distance(X).min(axis=-1)

    def metric_extras(self, X, U, condition):
        return {"inserted": (self.metric(X, U, condition) < INSERTED_BELOW).astype(np.float64)}


@dataclasses.dataclass(frozen=True)
class PegConfig:
    """Settings of peg2d and peg3d (Levine & Abbeel 2014, sec. 5). The l1/l2 weights are the
    reference code's end-effector cost's (as reacher2d's); its quadratic ramp (peg3d, peg2d-v0
    and v1; peg2d-v2 takes the square root, RAMP_2D) leaves the early steps almost free, and
    the top's height is left free
    (wp_top_height = 0): pulling it down too makes a peg tilted on the table beside the
    slot a local optimum of the cost."""

    T: int = 100  # control steps per episode (5 s)
    frame_skip: int = 10  # physics steps (5 ms) per control step
    wu: float = 1e-3  # action penalty weight, per unit action squared
    wp: float = 1.0  # distance penalty weight
    wp_final: float = 10.0  # multiplier of the distance penalty at the last step
    wp_top_height: float = 0.0  # weight of the top's height offset (its horizontal offset has weight 1)
    ramp: float = 2.0  # the distance penalty grows as ((t+1)/T)**ramp (reference code: RAMP_QUADRATIC; peg2d-v2: 0.5)
    l1: float = 0.1  # weight of the sqrt (l1-like) part of the distance penalty
    l2: float = 10.0  # weight of the squared part
    alpha: float = 1e-5  # smoothing of the sqrt

    def __post_init__(self):
        check_ranges(self, nonnegative=("wu", "wp", "wp_final", "wp_top_height", "ramp", "l1", "l2"), positive=("alpha",))


SLOT_CENTER_2D = np.array([0.55, 0.0, -0.75])  # centre of the slot region (slot bottom), peg2d.xml
START_HEIGHT_2D = 0.33  # the tip starts this far above the slot bottoms (0.03 above the table; v1: 0.4)
START_OFFSET_2D = -0.35  # ... and this far along the table from the centre of the slot region
RAMP_2D = 0.5  # peg2d's distance ramp ((t+1)/T)**0.5 (v1 and peg3d: the reference code's 2)


class Peg2D(_PegTask):
    """peg2d-v2: the slots along a flat table, the tip starting 0.03 above it, left of every slot,
    and a distance penalty that ramps as the square root of time (PegConfig.ramp = 0.5). Both
    make the controllers bring the peg down onto the table early and slide it along the surface,
    so that the network's one strategy for every slot is to follow the surface into whichever
    slot it meets (docs/design.md, "peg2d-v2")."""

    name = "peg2d"
    version = 2  # 2: v1 with a lower start and a square-root ramp; 1: a flat table, slots along it (0: slots on a circle)
    camera = "side"
    xml = "peg2d_flat.xml"
    axes = (0, 2)
    nj = 3
    slot_radius = 0.2  # the slots lie within this distance of SLOT_CENTER_2D
    start_height = START_HEIGHT_2D

    def __init__(self, config: PegConfig = PegConfig(ramp=RAMP_2D)):
        def slots(*xs):  # slot bottoms along the table, xs from the centre of the slot region
            return SLOT_CENTER_2D + np.array([[x, 0.0, 0.0] for x in xs])

        tip0 = SLOT_CENTER_2D[[0, 2]] + [START_OFFSET_2D, self.start_height]
        q0 = planar_ik(tip0 + [0.0, PEG_LENGTH], -np.pi / 2)
        self._setup(config, slots(-0.2, -0.1, 0.1, 0.2), slots(-0.15, -0.05, 0.05, 0.15), q0)


class Peg2DV1(Peg2D):
    """peg2d-v1, kept so that its runs resume and evaluate, and for paper 3's Figures 1 and 2
    (their jobs ran there): v2's table and slots, the tip starting 0.1 above the table, and the
    reference code's quadratic ramp. Its networks found every slot but did not hold them: they
    flew over the first slot in some iterations and not in others (docs/design.md)."""

    version = 1
    start_height = 0.4

    def __init__(self, config: PegConfig = PegConfig()):
        super().__init__(config)


class Peg2DCircle(Peg2D):
    """peg2d-v0, kept so that its runs resume and evaluate: the table and its slot move together
    to four bottoms 0.15 from the centre of the slot region on the diagonals of the x-z plane
    (tests: on the axes), and the peg starts above the centre. Its slots lie at different
    heights, so a policy that cannot see the slot has no surface to follow."""

    version = 0
    xml = "peg2d.xml"

    def __init__(self, config: PegConfig = PegConfig()):
        def slots(phase):  # slot bottoms in the x-z plane, 0.15 from the centre, 90 degrees apart
            d = _disk_points(4, 0.15, phase)
            return SLOT_CENTER_2D + np.stack([d[:, 0], np.zeros(4), d[:, 1]], -1)

        tip0 = SLOT_CENTER_2D[[0, 2]] + [0.0, 0.65]  # 0.2 above the highest slot's top
        q0 = planar_ik(tip0 + [0.0, PEG_LENGTH], -np.pi / 2)
        self._setup(config, slots(np.pi / 4), slots(0.0), q0)  # train on the diagonals, test on the axes


SLOT_CENTER_3D = np.array([0.55, 0.0, -0.75])  # centre of the slot region (hole bottom), peg3d.xml
START_HEIGHT_3D = 0.55  # the tip starts this far above the centre's hole bottom (0.21 above the highest hole's top)


def spatial_ik(wrist: np.ndarray, peg_pitch: float, elbow_up: bool = True) -> np.ndarray:
    """Joint angles (yaw, shoulder, elbow, wrist) of peg3d's arm that put the wrist at
    `wrist` [3] with the peg at `peg_pitch` in the arm's vertical plane."""
    yaw = np.arctan2(wrist[1], wrist[0])
    planar = planar_ik(np.array([np.hypot(wrist[0], wrist[1]), wrist[2]]), peg_pitch, elbow_up)
    return np.concatenate([[yaw], planar])


class Peg3D(_PegTask):
    name = "peg3d"
    version = 0
    camera = "view"
    xml = "peg3d.xml"
    axes = (0, 1, 2)
    nj = 4
    slot_radius = 0.1  # the slots lie within this distance of SLOT_CENTER_3D

    def __init__(self, config: PegConfig = PegConfig()):
        def slots(phase):  # hole bottoms 0.08 from the centre horizontally, 0.04 above or below
            d = _disk_points(4, 0.08, phase)
            return SLOT_CENTER_3D + np.stack([d[:, 0], d[:, 1], 0.04 * np.array([1, -1, 1, -1])], -1)

        tip0 = SLOT_CENTER_3D + [0.0, 0.0, START_HEIGHT_3D]
        q0 = spatial_ik(tip0 + [0.0, 0.0, PEG_LENGTH], -np.pi / 2)
        self._setup(config, slots(np.pi / 4), slots(0.0), q0)
