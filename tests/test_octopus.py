"""The octopus task: model, dimensions, muscles, cost against MuJoCo, metric, save/restore, rendering."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from policysearch import tasks
from policysearch.render import snapshot
from policysearch import local_lqr
from policysearch.algos import lqr_flm
from policysearch.sampler import RECORD_SPEC, LockstepSampler
from policysearch.tasks.base import Physics
from policysearch.tasks.octopus import Octopus, OctopusConfig


@pytest.fixture(scope="module")
def task():
    return tasks.make("octopus")


def random_state(task, model, data, cond, rng):
    """Puts data in a random bent, moving, activated state (forward-computed)."""
    task.reset(model, data, cond)
    data.qpos[:] = rng.uniform(-0.3, 0.3, model.nq)
    data.qvel[:] = rng.normal(scale=0.5, size=model.nv)
    data.act[:] = rng.uniform(-2, 2, model.na)
    mujoco.mj_forward(model, data)


def test_dimensions_and_underactuation(task):
    d = task.describe()
    assert tasks.resolve("octopus") == "octopus-v1" == d["id"]
    assert (d["dX"], d["dO"], d["dU"], d["T"], d["train"], d["test"]) == (52, 52, 16, 50, 8, 4)
    assert d["dt"] == pytest.approx(0.05)
    assert d["dX"] >= 30 and d["dU"] >= 16 and len(task.state_labels) == task.dX
    model = task.model(task.train_conditions[0])
    hinges = [j for j in range(model.njnt) if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE]
    assert len(hinges) == model.nv == 16 and model.nbody - 2 >= 8  # links (minus world and target)
    assert model.na == model.nu == task.dU  # every muscle has an activation state
    # Underactuated: the 16 muscles drive only 8 independent directions of the 16 hinges.
    data = mujoco.MjData(model)
    task.reset(model, data, task.train_conditions[0])
    moment = np.zeros((model.nu, model.nv))
    mujoco.mju_sparse2dense(moment, data.actuator_moment, data.moment_rownnz, data.moment_rowadr, data.moment_colind)
    assert np.linalg.matrix_rank(moment) == 8 < model.nv


def test_v1_trains_on_v0_s_targets_and_their_mirror_images(task):
    """octopus-v1's eight training targets are v0's four and those mirrored across the arm's axis;
    both versions test on the same four targets, each within the x-range of the training targets
    on its side of the arm's axis."""
    v0 = tasks.make("octopus-v0")
    goals, old = [c.goal for c in task.train_conditions], [c.goal for c in v0.train_conditions]
    assert len(old) == 4 and goals[:4] == old and goals[4:] == [(x, -y) for x, y in old]
    assert [c.goal for c in task.test_conditions] == [c.goal for c in v0.test_conditions]
    for gx, gy in (c.goal for c in task.test_conditions):
        same_side = [(x, y) for x, y in goals if np.sign(y) == np.sign(gy)]
        assert min(x for x, _ in same_side) < gx < max(x for x, _ in same_side)


def test_loads_steps_and_renders(task):
    cond = task.train_conditions[0]
    model = task.model(cond)
    data = mujoco.MjData(model)
    task.reset(model, data, cond)
    straight = snapshot(model, data, task.camera, width=160, height=120)
    data.ctrl[0::2], data.ctrl[1::2] = 1.0, -1.0  # all left muscles contract, right ones relax
    mujoco.mj_step(model, data, nstep=100)
    mujoco.mj_forward(model, data)
    bent = snapshot(model, data, task.camera, width=160, height=120)
    assert straight.shape == (120, 160, 3) and straight.std() > 5
    assert np.abs(straight.astype(float) - bent).mean() > 0.5  # the arm moved on screen
    assert np.all(np.isfinite(data.qpos)) and data.site("tip").xpos[1] > 0.1  # bent to the left


def test_muscles_only_pull_and_are_mirror_symmetric(task):
    cond = task.train_conditions[0]
    model = task.model(cond)
    rng = np.random.default_rng(0)
    u = rng.uniform(-2.5, 2.5, (80, model.nu))  # beyond ctrlrange too: MuJoCo clamps it
    tips = []
    for sign in (1, -1):
        data = mujoco.MjData(model)
        task.reset(model, data, cond)
        for t in range(len(u)):
            # mirroring swaps each compartment's left and right muscle
            data.ctrl[:] = u[t] if sign == 1 else u[t].reshape(-1, 2)[:, ::-1].reshape(-1)
            mujoco.mj_step(model, data, nstep=task.frame_skip)
            assert np.all(data.actuator_force <= 0)  # tendon force never pushes
        tips.append(data.site("tip").xpos[:2].copy())
    np.testing.assert_allclose(tips[0] * [1, -1], tips[1], atol=1e-8)
    assert abs(tips[0][1]) > 1e-3  # not trivially symmetric


def test_cost_terms_sum_to_total_and_match_mujoco(task):
    rng = np.random.default_rng(1)
    c = task.config
    for k, t in enumerate((0, 23, task.T - 1)):
        cond = task.train_conditions[k % len(task.train_conditions)]
        model = task.model(cond)
        data = mujoco.MjData(model)
        random_state(task, model, data, cond, rng)
        x = task.state(Physics.of([data]), cond)[0]
        u = rng.normal(size=task.dU)
        xj, uj, tj = jnp.asarray(x), jnp.asarray(u), jnp.asarray(t)
        terms = task.cost_terms(xj, uj, tj)
        assert set(terms) == {"action", "distance"}
        np.testing.assert_allclose(sum(terms.values()), task.cost(xj, uj, tj), rtol=1e-12)
        # NumPy recomputation from MuJoCo's own tip site.
        d = data.site("tip").xpos[:2] - np.asarray(cond.goal)
        w = c.wp_final if t == task.T - 1 else 1.0
        dist = c.wp * w * (0.5 * c.l2 * d @ d + c.l1 * np.sqrt(c.alpha + d @ d))
        np.testing.assert_allclose(terms["distance"], dist, rtol=1e-10)
        np.testing.assert_allclose(terms["action"], c.wu * u @ u, rtol=1e-12)
        # The state's other parts, from MuJoCo's data.
        vel = np.zeros(6)
        mujoco.mj_objectVelocity(model, data, mujoco.mjtObj.mjOBJ_SITE, model.site("tip").id, vel, 0)
        np.testing.assert_allclose(x[task.tip_idx + 2], vel[3:5], rtol=1e-9, atol=1e-12)
        np.testing.assert_array_equal(x[:16], data.qpos)
        np.testing.assert_array_equal(x[32:48], data.act)


def test_metric_is_final_distance(task):
    cond = task.train_conditions[0]
    X = np.zeros((2, task.T, task.dX))
    X[0, -1, task.tip_idx] = [0.03, 0.04]
    X[1, 10, task.tip_idx] = [1.0, 1.0]  # only the final step counts
    np.testing.assert_allclose(task.metric(X, np.zeros((2, task.T, task.dU)), cond), [0.05, 0.0])
    # A rollout that stays at rest ends where the straight arm's tip is, at (1, 0).
    x0 = task.initial_state(cond)
    still = np.broadcast_to(x0, (1, task.T, task.dX))
    np.testing.assert_allclose(task.metric(still, np.zeros((1, task.T, task.dU)), cond),
                               np.hypot(1.0 - cond.goal[0], cond.goal[1]), rtol=1e-9)


def test_conditions_differ(task):
    train = [c.goal for c in task.train_conditions]
    test = [c.goal for c in task.test_conditions]
    assert len(set(train)) == len(train) >= 2 and len(set(test)) == len(test) >= 2
    assert set(train).isdisjoint(test)
    for c in task.train_conditions + task.test_conditions:  # all within reach, none at the start
        assert 0.4 < np.hypot(1.0 - c.goal[0], c.goal[1]) and np.hypot(*c.goal) < 0.95 * task.config.length


def test_save_restore_reproduces_a_rollout(task):
    """mj_getState/mj_setState with the full physics spec (activations included) replays exactly."""
    conds = task.train_conditions[:2]
    state = lqr_flm.init(lqr_flm.Config(), task, jax.random.PRNGKey(0))
    state = state._replace(traj=state.traj._replace(ctrl=jax.tree.map(lambda a: a[:2], state.traj.ctrl)))
    traj = LockstepSampler().sample(task, lqr_flm.policy(None, state, task), conds, 2, jax.random.PRNGKey(5), record=True)
    assert not traj.diverged.any()
    spec = RECORD_SPEC  # what the sampler records
    cond, t0 = conds[1], 20
    model = task.model(cond)

    def replay(restore_spec):
        """States [T - t0, dX] from restoring step t0's state (the parts in restore_spec) and
        re-applying the recorded actions."""
        data = mujoco.MjData(model)
        task.reset(model, data, cond)
        full = mujoco.MjData(model)
        mujoco.mj_setState(model, full, traj.physics[1, 0, t0], spec)
        saved = np.zeros(mujoco.mj_stateSize(model, restore_spec))
        mujoco.mj_getState(model, full, saved, restore_spec)
        mujoco.mj_setState(model, data, saved, restore_spec)
        mujoco.mj_forward(model, data)
        X = [task.state(Physics.of([data]), cond)[0]]
        for t in range(t0, task.T - 1):
            data.ctrl[:] = traj.U[1, 0, t]
            mujoco.mj_step(model, data, nstep=task.frame_skip)
            mujoco.mj_forward(model, data)
            X.append(task.state(Physics.of([data]), cond)[0])
        return np.stack(X)

    assert np.abs(traj.X[1, 0, t0, 32:48]).max() > 0.1  # the muscles are active mid-rollout
    np.testing.assert_allclose(replay(spec), traj.X[1, 0, t0:], rtol=1e-10, atol=1e-12)
    # Without the activations the replay goes elsewhere: they are part of the state.
    no_act = mujoco.mjtState.mjSTATE_TIME | mujoco.mjtState.mjSTATE_QPOS | mujoco.mjtState.mjSTATE_QVEL
    assert np.abs(replay(no_act)[1:, :16] - traj.X[1, 0, t0 + 1:, :16]).max() > 1e-3


def test_initial_controller_is_an_antagonistic_bend_servo(task):
    cond = task.train_conditions[0]
    G = np.diag(task.accel_gain(cond))
    assert np.all(G[0::2] > 0) and np.all(G[1::2] < 0)  # left muscles bend left, right ones right
    ctrl = local_lqr.initial_controller(lqr_flm.Config(), task, cond)
    x0 = task.initial_state(cond)
    K = np.asarray(ctrl.K[0])
    np.testing.assert_allclose(K @ x0 + np.asarray(ctrl.k[0]), 0.0, atol=1e-12)  # at rest: resting tone
    for k in range(task.config.compartments):
        dx = np.zeros(task.dX)
        dx[2 * k: 2 * k + 2] = 0.1  # compartment k bent to the left
        du = K @ dx
        assert du[2 * k] < 0 < du[2 * k + 1]  # the left muscle relaxes, the right one contracts
        np.testing.assert_allclose(np.delete(du, [2 * k, 2 * k + 1]), 0.0, atol=1e-12)


def test_bad_config_is_a_clear_error():
    with pytest.raises(ValueError, match="links_per_compartment >= 2"):
        Octopus(OctopusConfig(links_per_compartment=1))
    with pytest.raises(ValueError, match="compartments=0 is out of range; allowed: > 0"):
        Octopus(OctopusConfig(compartments=0))


@pytest.mark.slow
def test_lqr_with_gmm_prior_reaches_every_training_target(task, tmp_path):
    """Acceptance (issue 3): final distance below 10% of the initial one on every training target
    (LQR with the GMM prior, 5 samples per condition; measured on v0's four: reached by iteration
    5 - 6; octopus-v1's eight pass too)."""
    from policysearch.run import TrainConfig, read_metrics, train

    out = tmp_path / "octopus"
    train(TrainConfig(task="octopus", iterations=12, seed=0, out=out))
    last = read_metrics(out / "metrics.csv")[-1]
    for m, cond in enumerate(task.train_conditions):
        initial = float(np.linalg.norm(task.initial_state(cond)[task.tip_idx]))
        assert float(last[f"cond{m}/metric"]) < 0.1 * initial, (m, initial, last)
