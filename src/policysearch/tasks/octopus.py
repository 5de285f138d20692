"""octopus: a planar, muscle-driven, underactuated soft arm reaching a target in a viscous fluid.

After the octopus arm of Levine & Abbeel 2014 (sec. 5; Engel et al. 2005): a
high-dimensional, underactuated arm whose every actuator is controlled directly.

Physics. The arm, 1 m long and tapering from 4 cm to 1.5 cm radius, lies in the
horizontal plane and is made of `compartments` (8) compartments of
`links_per_compartment` (2) rigid links joined by elastic, damped hinges about
the vertical axis (16 links, 16 hinges), immersed in a fluid as dense and
viscous as glycerol (MuJoCo's inertia-box drag). Each compartment has two
antagonistic longitudinal muscles, one on each side, that pull fixed tendons
spanning all hinges of the compartment (moment arm: the compartment's radius).
A muscle can only pull (its force is limited to tensions in [0, 3 F_c]). Its
activation a follows the command u with first-order dynamics (MuJoCo's
`dyntype="filter"`, so activations are part of the state), and, like a
Hill-type muscle, its tension grows when it is stretched or lengthening, in
proportion to its activation, so that co-contraction stiffens a compartment:

    tension = F_c (1/2 + a/4) (1 + kappa s + beta s'),   tau a' = u - a,

with s the muscle's stretch in radians of compartment bend and u in [-2, 2]
(u = 0: resting tone at half the maximum force F_c; u = 2: full force; u = -2:
relaxed; MuJoCo clamps commands outside the range, the sampler records the
commanded u). Muscles bend a compartment as a whole; how the bend distributes
over its hinges is passive (elasticity, inertia, drag), so the 16 hinges are
driven through 8 independent bending directions: the arm is underactuated.

State x [dX = 3 H + 4 = 52] for H = 16 hinges and 16 muscles: hinge angles q
[H], velocities qd [H], muscle activations a [16], the tip's offset to the
target (px - gx, py - gy) and its velocity (vx, vy). The policy observes the
whole state. Actions u [dU = 16]: muscle commands, the left (counterclockwise-
bending) and right muscle of compartment 0, then of compartment 1, ...
Conditions differ in the target: eight training targets (four and their mirror
images across the arm's axis; v0 has the four only) and four test targets among
them, on both sides of the axis. The arm starts straight along +x, at rest.

Cost: the reference code's end-effector cost, a small action penalty plus the
l1/l2 distance penalty on the tip's offset, ten times heavier at the last step.
Metric: final distance of the tip to the target.

Initial controller. `init_lqr`/`init_pd` servo each action on one state
coordinate (pos_idx, vel_idx [dU]) under a guessed gain d qdd / d u [dU, dU].
A muscle pair drives its compartment's bend, not a hinge each, and the true
d qdd / d u restricted to any dU hinges is singular (a pair's two columns are
opposite), which admits no stabilizing LQR; its diagonal even has the wrong
sign on hinges where the reaction on a light proximal link dominates. So the
left muscle of compartment c is servoed on the compartment's first hinge and
the right one on its second, and `accel_gain` is diagonal, with each muscle's
entry the response of its compartment's bend (the sum of its hinge angles),
d bend'' / d a: positive for a left muscle, negative for a right one. The LQR
then gives the antagonistic servo one would write by hand: when a compartment
bends left, its left muscle relaxes and its right one contracts. The gains
come out small (0.01 - 0.04 per rad and per rad/s: the muscles are strong in
the guessed model, which ignores drag and elasticity), so the initial
controller is essentially the resting tone plus exploration noise, which suits
an arm that is passively stable at rest.
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np

from policysearch._lazy import lazy
from policysearch.tasks.base import Condition, Task, check_ranges, l1_l2, load_model

jax = lazy("jax")  # imported on first use (listing tasks does not load JAX)
jnp = lazy("jax.numpy")


@dataclasses.dataclass(frozen=True)
class OctopusConfig:
    """Settings of octopus (after Levine & Abbeel 2014, sec. 5). Cost weights follow reacher2d's."""

    T: int = 50  # control steps per episode (2.5 s)
    frame_skip: int = 5  # physics steps (10 ms) per control step
    compartments: int = 8  # muscle compartments along the arm (2 muscles each)
    links_per_compartment: int = 2  # rigid links (and hinges) per compartment
    length: float = 1.0  # arm length (m)
    radius_base: float = 0.04  # link radius at the base (m)
    radius_tip: float = 0.015  # ... at the tip
    max_force: float = 300.0  # muscle's maximum tension at the base compartment (N); scales with cross-section
    muscle_stiffness: float = 0.5  # kappa: relative tension increase per radian of muscle stretch
    muscle_damping: float = 0.2  # beta: relative tension increase per radian/s of lengthening
    activation_tau: float = 0.1  # activation time constant (s)
    hinge_stiffness: float = 15.0  # elasticity of a base hinge (N m / rad); scales with radius^3
    hinge_damping: float = 0.05  # internal damping of a base hinge (N m s / rad); scales with radius^3
    fluid_density: float = 1260.0  # the medium's density (kg/m^3, glycerol)
    fluid_viscosity: float = 1.4  # ... and viscosity (Pa s, glycerol)
    wu: float = 1e-3  # action penalty weight, per unit command squared
    wp: float = 1.0  # distance penalty weight
    wp_final: float = 10.0  # multiplier of the distance penalty at the last step
    l1: float = 0.1  # weight of the sqrt (l1-like) part of the distance penalty
    l2: float = 10.0  # weight of the squared part
    alpha: float = 1e-5  # smoothing of the sqrt

    def __post_init__(self):
        check_ranges(
            self,
            nonnegative=("wu", "wp", "wp_final", "l1", "l2", "muscle_stiffness", "muscle_damping", "hinge_stiffness",
                         "hinge_damping", "fluid_density", "fluid_viscosity"),
            positive=("alpha", "length", "radius_base", "radius_tip", "max_force", "activation_tau", "compartments",
                      "links_per_compartment"),
        )


# Targets (x, y) in metres; the arm's base is at the origin and it starts straight along +x.
# Initial tip distances about 0.5 - 1.0. v0 trains on four; v1 on those four and their mirror
# images across the arm's axis (the arm and its start are symmetric about it), so that training
# targets surround the test targets on both sides of the axis (three of the four lie inside the
# training targets' hull, test1 0.06 below it; docs/design.md, "Octopus: the test targets").
TRAIN_TARGETS_V0 = ((0.70, 0.45), (0.55, -0.55), (0.30, 0.65), (0.80, -0.45))
TRAIN_TARGETS = TRAIN_TARGETS_V0 + tuple((x, -y) for x, y in TRAIN_TARGETS_V0)
TEST_TARGETS = ((0.65, 0.50), (0.45, -0.65), (0.45, 0.55), (0.75, -0.40))


def octopus_xml(c: OctopusConfig) -> str:
    """The arm's MJCF: nested links, hinge elasticity, muscle tendons and actuators, tip sensors."""
    n = c.compartments * c.links_per_compartment
    seg = c.length / n
    radii = np.linspace(c.radius_base, c.radius_tip, n)
    scale3 = (radii / c.radius_base) ** 3
    body, close = [], []
    for i in range(n):
        indent = "  " * (i + 2)
        pos = "0 0 0" if i == 0 else f"{seg:.6g} 0 0"
        body.append(
            f'{indent}<body name="link{i}" pos="{pos}">\n'
            f'{indent}  <joint name="hinge{i}" stiffness="{c.hinge_stiffness * scale3[i]:.6g}" '
            f'damping="{c.hinge_damping * scale3[i]:.6g}"/>\n'
            f'{indent}  <geom name="link{i}" fromto="0 0 0 {seg:.6g} 0 0" size="{radii[i]:.6g}"/>'
        )
        close.append(f"{indent}</body>")
    tip_indent = "  " * (n + 2)
    body.append(f'{tip_indent}<site name="tip" pos="{seg:.6g} 0 0" size="0.02" rgba="0.9 0.2 0.2 1"/>')
    tree = "\n".join(body) + "\n" + "\n".join(reversed(close))

    tendons, actuators = [], []
    for k in range(c.compartments):
        hinges = range(k * c.links_per_compartment, (k + 1) * c.links_per_compartment)
        r = float(np.mean(radii[list(hinges)]))  # moment arm: the compartment's radius
        F = c.max_force * (r / c.radius_base) ** 2
        for side, sign in (("left", -1.0), ("right", 1.0)):  # the left muscle shortens as the arm bends left
            name = f"{side}{k}"
            joints = "".join(f'<joint joint="hinge{j}" coef="{sign * r:.6g}"/>' for j in hinges)
            tendons.append(f'    <fixed name="{name}">{joints}</fixed>')
            # Force along the tendon (negative: pulling) = gain * a + bias, with the tendon's
            # length and velocity, l = r s and l' = r s' (s: stretch), entering both affinely.
            kl, kv = c.muscle_stiffness / r, c.muscle_damping / r
            gain = " ".join(f"{v:.6g}" for v in (-0.25 * F, -0.25 * F * kl, -0.25 * F * kv))
            bias = " ".join(f"{v:.6g}" for v in (-0.5 * F, -0.5 * F * kl, -0.5 * F * kv))
            actuators.append(
                f'    <general name="{name}" tendon="{name}" dyntype="filter" dynprm="{c.activation_tau}" '
                f'gaintype="affine" gainprm="{gain}" biastype="affine" biasprm="{bias}" '
                f'forcelimited="true" forcerange="{-3 * F:.6g} 0"/>'
            )
    return f"""<mujoco model="octopus">
  <compiler angle="radian"/>
  <option timestep="0.01" integrator="implicitfast" gravity="0 0 0"
          density="{c.fluid_density}" viscosity="{c.fluid_viscosity}"/>
  <visual>
    <global offwidth="640" offheight="480"/>
  </visual>
  <default>
    <joint type="hinge" axis="0 0 1" armature="0.0005"/>
    <geom type="capsule" density="1100" contype="0" conaffinity="0" rgba="0.85 0.45 0.35 1"/>
    <general ctrllimited="true" ctrlrange="-2 2"/>
  </default>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.15 0.3 0.4" rgb2="0.1 0.22 0.32" width="256" height="256"/>
    <material name="grid" texture="grid" texrepeat="8 8" reflectance="0.1"/>
  </asset>
  <worldbody>
    <light pos="0.4 0 3" dir="0 0 -1" diffuse="0.9 0.9 0.9"/>
    <camera name="top" pos="0.4 0 1.9" xyaxes="1 0 0 0 1 0"/>
    <geom name="floor" type="plane" size="1.6 1.6 0.1" pos="0.45 0 -0.1" material="grid"/>
    <geom name="base" type="cylinder" size="0.06 0.03" rgba="0.3 0.3 0.3 1"/>
{tree}
    <body name="target" mocap="true" pos="0.5 0.5 0">
      <geom name="target" type="sphere" size="0.03" rgba="0.2 0.9 0.2 0.6"/>
    </body>
  </worldbody>
  <tendon>
{chr(10).join(tendons)}
  </tendon>
  <actuator>
{chr(10).join(actuators)}
  </actuator>
  <sensor>
    <framepos name="tip_pos" objtype="site" objname="tip"/>
    <framelinvel name="tip_vel" objtype="site" objname="tip"/>
  </sensor>
</mujoco>
"""


class Octopus(Task):
    name = "octopus"
    version = 1  # 1: eight training targets (0: four, `OctopusV0`)
    train_targets: tuple[tuple[float, float], ...] = TRAIN_TARGETS
    metric_name = "final distance to target"
    camera = "top"

    def __init__(self, config: OctopusConfig = OctopusConfig()):
        if config.compartments < 1 or config.links_per_compartment < 2:
            raise ValueError(
                f"octopus needs compartments >= 1 and links_per_compartment >= 2 (each muscle of a "
                f"compartment servos on a hinge of its own), got {config.compartments} and "
                f"{config.links_per_compartment}"
            )
        self.config = config
        self.T = config.T
        self.frame_skip = config.frame_skip
        H = config.compartments * config.links_per_compartment  # hinges
        nu = 2 * config.compartments  # muscles
        self.state_labels = (
            tuple(f"q{i}" for i in range(H)) + tuple(f"qd{i}" for i in range(H))
            + tuple(f"a_{s}{k}" for k in range(config.compartments) for s in ("left", "right"))
            + ("dx", "dy", "vx", "vy")
        )
        self.tip_idx = np.array([2 * H + nu, 2 * H + nu + 1])  # tip offset (dx, dy) in x
        self.obs_idx = np.arange(len(self.state_labels))
        # Each muscle's servo coordinate for the initial controller (see the module docstring):
        # the left muscle of a compartment on its first hinge, the right one on its last.
        first = np.arange(config.compartments) * config.links_per_compartment
        last = first + config.links_per_compartment - 1
        self.servo_hinge = np.stack([first, last], axis=1).reshape(-1)  # [dU]
        self.pos_idx = self.servo_hinge
        self.vel_idx = H + self.servo_hinge
        q0 = (0.0,) * H
        self.train_conditions = tuple(Condition(f"train{i}", q0, q0, goal=g) for i, g in enumerate(self.train_targets))
        self.test_conditions = tuple(Condition(f"test{i}", q0, q0, goal=g) for i, g in enumerate(TEST_TARGETS))

    def make_model(self, condition: Condition) -> mujoco.MjModel:
        # The target is a mocap body: one model serves all conditions. load_model raises
        # ModelError (one line) when the generated MJCF does not compile.
        return load_model(octopus_xml(self.config))

    def apply_goal(self, model, data, condition):
        data.mocap_pos[0, :2] = condition.goal

    def accel_gain(self, condition: Condition) -> np.ndarray:
        """Diagonal [dU, dU]: d bend'' / d a of each muscle's compartment bend at the initial state.

        A compartment's bend is the sum of its hinge angles. The muscles act on tendons (the
        base class assumes joint transmissions), the restriction of d qdd / d a to the servo
        hinges is singular, and its diagonal has the wrong sign where the reaction on a
        light proximal link dominates (see the module docstring); the bend's response has
        the muscle's own sign. Force is affine in the activation, so a unit finite
        difference is exact.
        """
        c = self.config
        model = self.model(condition)
        data = mujoco.MjData(model)
        self.reset(model, data, condition)
        qacc0 = data.qacc.copy()
        gain = np.zeros(model.nu)
        for j in range(model.nu):
            data.act[:] = 0.0
            data.act[j] = 1.0
            mujoco.mj_forward(model, data)
            k = j // 2  # the muscle's compartment
            hinges = slice(k * c.links_per_compartment, (k + 1) * c.links_per_compartment)
            gain[j] = np.sum((data.qacc - qacc0)[hinges])
        return np.diag(gain)

    def state(self, phys, condition):
        goal = np.asarray(condition.goal)
        tip, tip_vel = phys.sensordata[:, 0:2], phys.sensordata[:, 3:5]
        return np.concatenate([phys.qpos, phys.qvel, phys.act, tip - goal, tip_vel], axis=1)

    def cost_terms(self, x: jax.Array, u: jax.Array, t: jax.Array) -> dict[str, jax.Array]:
        c = self.config
        final = jnp.where(t == self.T - 1, c.wp_final, 1.0)
        return {
            "action": c.wu * jnp.sum(u**2),
            "distance": c.wp * final * l1_l2(x[self.tip_idx], c.l1, c.l2, c.alpha),
        }

    def metric(self, X, U, condition):
        return np.linalg.norm(X[:, -1, self.tip_idx], axis=-1)


class OctopusV0(Octopus):
    """octopus-v0, kept so that its runs resume and evaluate: four training targets (v1's first
    four), the same four test targets. Its networks (`mdgps`) met the training target but not
    the test one: it replayed the nearest training target's path (its worst test target, 0.07
    from a training one, ended about where that one's path ends; docs/design.md)."""

    version = 0
    train_targets = TRAIN_TARGETS_V0
