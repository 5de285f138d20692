"""The locomotion tasks (swimmer, hopper, walker) and the walker's shipped demonstration."""

import dataclasses
import json
import re

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from conftest import assert_demo_fits
from policysearch import tasks
from policysearch.config import GAIT_PLANNER, GaitConfig
from policysearch.diagnostics import check_demo
from policysearch.render import snapshot
from policysearch.sampler import RECORD_SPEC, LinearGaussianPolicy, LockstepSampler
from policysearch.tasks.base import ModelError, Physics
from policysearch.tasks.locomotion import Hopper, Swimmer, Walker

CLASSES = {"swimmer-v0": "Swimmer", "hopper-v0": "Hopper", "walker-v0": "Walker", "walker-v1": "WalkerV1"}
NEWEST = {"swimmer": "swimmer-v0", "hopper": "hopper-v0", "walker": "walker-v1"}

# dX, dO, dU, T, dt
DIMS = {"swimmer-v0": (10, 8, 2, 100, 0.05), "hopper-v0": (12, 11, 3, 300, 0.01), "walker-v0": (18, 17, 6, 500, 0.01),
        "walker-v1": (18, 17, 6, 500, 0.01)}
TERMS = {
    "swimmer-v0": {"forward", "action"},
    "hopper-v0": {"forward", "height", "upright", "action"},
    "walker-v0": {"speed", "height", "upright", "action"},
    "walker-v1": {"speed", "height", "upright", "action"},
}
INTEGRATION = mujoco.mjtState.mjSTATE_INTEGRATION


@pytest.fixture(scope="module", params=sorted(CLASSES))
def task(request):
    return tasks.make(request.param)


@pytest.fixture(scope="module")
def walker():
    return tasks.make("walker")


def step(task, model, data, u):
    """One control step, as the sampler takes it."""
    data.ctrl[:] = u
    mujoco.mj_step(model, data, nstep=task.frame_skip)
    mujoco.mj_forward(model, data)


def state(task, data, cond):
    return task.state(Physics.of([data]), cond)[0]


def test_task_loads_steps_and_renders(task):
    d = task.describe()
    assert (d["dX"], d["dO"], d["dU"], d["T"]) == DIMS[task.id][:4] and d["dt"] == pytest.approx(DIMS[task.id][4])
    assert tasks.resolve(task.name) == NEWEST[task.name] and not task.metric_lower_is_better
    assert len(task.state_labels) == task.dX and task.state_labels[0] in ("q_rootx", "q_slider1")
    assert 0 not in task.obs_idx  # the root's x position is not observed
    # Rollouts of small random torques through the sampler.
    policy = lambda t, x, noise: 0.2 * noise  # noqa: E731
    traj = LockstepSampler().sample(task, policy, task.train_conditions, 2, jax.random.PRNGKey(0))
    assert traj.X.shape == (len(task.train_conditions), 2, task.T, task.dX)
    assert not traj.diverged.any() and np.all(np.isfinite(traj.X))
    assert np.abs(traj.X[:, :, -1] - traj.X[:, :, 0]).max() > 0.01  # it moved
    # One offscreen frame from the task's camera.
    cond = task.train_conditions[0]
    model = task.model(cond)
    data = mujoco.MjData(model)
    task.reset(model, data, cond)
    frame = snapshot(model, data, task.camera, width=64, height=48)
    assert frame.shape == (48, 64, 3) and frame.std() > 5


def forward_velocity_height_pitch(model, data):
    """The torso's forward velocity, height and pitch from MuJoCo's kinematics (not from x)."""
    torso = model.body("torso").id
    vel = np.zeros(6)
    mujoco.mj_objectVelocity(model, data, mujoco.mjtObj.mjOBJ_XBODY, torso, vel, 0)  # [rot; lin] at the frame, world axes
    R = data.xmat[torso].reshape(3, 3)
    return vel[3], data.xpos[torso, 2], np.arctan2(R[0, 2], R[0, 0])  # rotation about y


def numpy_cost(task, model, data, u):
    c = task.config
    vx, z, pitch = forward_velocity_height_pitch(model, data)
    terms = {"action": c.w_action * u @ u}
    if isinstance(task, Swimmer):
        return {"forward": -c.w_forward * vx, **terms}
    terms |= {"height": c.w_height * (z - c.z_target) ** 2, "upright": c.w_upright * pitch**2}
    if isinstance(task, Walker):
        return {"speed": c.w_speed * (vx - c.v_target) ** 2, **terms}
    return {"forward": -c.w_forward * vx, **terms}


def test_cost_terms_sum_to_total_and_match_mujoco(task):
    rng = np.random.default_rng(0)
    cond = task.train_conditions[0]
    model = task.model(cond)
    data = mujoco.MjData(model)
    cost = jax.jit(task.cost)
    for t in (0, 7, task.T - 1):
        task.reset(model, data, cond)
        data.qpos[:] += rng.uniform(-0.4, 0.4, model.nq)
        data.qvel[:] = rng.normal(size=model.nv)
        mujoco.mj_forward(model, data)
        x, u = state(task, data, cond), rng.uniform(-1, 1, task.dU)
        terms = task.cost_terms(jnp.asarray(x), jnp.asarray(u), jnp.asarray(t))
        assert set(terms) == TERMS[task.id]
        np.testing.assert_allclose(sum(terms.values()), cost(jnp.asarray(x), jnp.asarray(u), jnp.asarray(t)), rtol=1e-12)
        expected = numpy_cost(task, model, data, u)
        for name in terms:
            np.testing.assert_allclose(terms[name], expected[name], rtol=1e-9, atol=1e-12, err_msg=name)


def rollouts(task, x_end, n=1):
    """Rollouts X [n, T, dX] moving the root from x = 0 to x_end, upright at the standing height."""
    X = np.tile(task.initial_state(task.train_conditions[0]), (n, task.T, 1))
    X[:, :, 0] = np.linspace(0.0, x_end, task.T)
    return X


def test_swimmer_metric_is_forward_distance():
    task = tasks.make("swimmer")
    X = np.concatenate([rollouts(task, 2.0), rollouts(task, -0.5)])
    X[0, 40, 0] = 9.0  # only the episode's ends count
    np.testing.assert_allclose(task.metric(X, np.zeros((2, task.T, task.dU)), task.train_conditions[0]), [2.0, -0.5])


def test_hopper_metric_stops_at_the_fall():
    task = tasks.make("hopper")
    X = rollouts(task, 2.0, n=4)
    X[1, 100:, 1] = 0.5  # torso below 0.7 m from step 100: fell, distance up to step 100
    X[2, 250, 2] = 0.3  # torso pitched beyond 0.2 rad at one step
    X[3, 10, task.dX - 1] = 150.0  # a velocity beyond Gymnasium's state range
    U = np.zeros((4, task.T, task.dU))
    cond = task.train_conditions[0]
    np.testing.assert_allclose(task.metric(X, U, cond), [2.0, X[1, 100, 0], X[2, 250, 0], X[3, 10, 0]])
    np.testing.assert_array_equal(task.metric_extras(X, U, cond)["fell"], [0.0, 1.0, 1.0, 1.0])
    assert task.extra_metric_names == ("fell",)


def test_walker_metric_excludes_fallen_rollouts(walker):
    X = rollouts(walker, 3.0, n=4)
    X[1, 300:, 2] = 1.2  # pitched over
    X[2, 50, 1] = 0.7  # torso too low
    X[3, :, 0] *= 2.0 / 3.0  # walked 2 m
    U = np.zeros((4, walker.T, walker.dU))
    m = walker.metric(X, U, walker.train_conditions[0])
    np.testing.assert_allclose(m, [3.0, np.nan, np.nan, 2.0])
    np.testing.assert_allclose(np.nanmean(m), 2.5)
    np.testing.assert_array_equal(walker.metric_extras(X, U, walker.train_conditions[0])["fell"], [0, 1, 1, 0])


def test_train_and_test_conditions_differ(task):
    again = type(task)()
    assert again.train_conditions == task.train_conditions and again.test_conditions == task.test_conditions
    train = {c.qpos + c.qvel for c in task.train_conditions}
    test = {c.qpos + c.qvel for c in task.test_conditions}
    assert len(train) == len(task.train_conditions) >= 2 and len(test) == len(task.test_conditions) >= 2
    assert train.isdisjoint(test)
    home = np.asarray(task.train_conditions[0].qpos)
    assert not any(task.train_conditions[0].qvel)
    for c in task.train_conditions[1:] + task.test_conditions:
        dq = np.abs(np.asarray(c.qpos) - home)
        assert 0 < dq.max() <= task.config.init_noise and np.abs(c.qvel).max() <= task.config.init_noise


def test_walker_standing_pose_is_inside_the_joint_limits_above_the_floor(walker):
    cond = walker.train_conditions[0]
    model = walker.model(cond)
    data = mujoco.MjData(model)
    walker.reset(model, data, cond)
    assert data.ncon == 0 and data.nefc == 0  # no contact, no joint at its limit
    feet = [model.geom(g).id for g in ("foot_geom", "foot_left_geom")]
    data.qpos[1] -= 0.037  # 1 mm more than the documented gap: the feet touch the floor
    mujoco.mj_forward(model, data)
    assert {data.contact[i].geom2 for i in range(data.ncon)} | {data.contact[i].geom1 for i in range(data.ncon)} >= set(feet)


def test_state_save_restore_reproduces_a_rollout(task):
    cond = task.train_conditions[1]
    model = task.model(cond)
    data = mujoco.MjData(model)
    task.reset(model, data, cond)
    U = np.random.default_rng(1).uniform(-0.5, 0.5, (60, task.dU))
    saved = np.empty(mujoco.mj_stateSize(model, INTEGRATION))
    for t in range(60):
        if t == 20:
            mujoco.mj_getState(model, data, saved, INTEGRATION)
        step(task, model, data, U[t])
    end = state(task, data, cond)
    fresh = mujoco.MjData(model)
    mujoco.mj_setState(model, fresh, saved, INTEGRATION)
    for t in range(20, 60):
        step(task, model, fresh, U[t])
    np.testing.assert_array_equal(state(task, fresh, cond), end)
    # The sampler's recorded physics states replay its rollouts too.
    plan = np.random.default_rng(2).uniform(-0.5, 0.5, (task.T, task.dU))
    open_loop = lambda t, x, noise: np.broadcast_to(plan[t], x.shape[:2] + (task.dU,))  # noqa: E731
    traj = LockstepSampler().sample(task, open_loop, [cond], 1, jax.random.PRNGKey(0), record=True)
    mujoco.mj_setState(model, fresh, traj.physics[0, 0, 30], RECORD_SPEC)
    mujoco.mj_forward(model, fresh)
    for t in range(30, 60):
        np.testing.assert_allclose(state(task, fresh, cond), traj.X[0, 0, t], rtol=1e-9, atol=1e-9)
        step(task, model, fresh, plan[t])


# ----------------------------------------------------------------------------- the walker's demonstration


def test_demo_loads_with_the_documented_contents(walker):
    demo = walker.demo()
    T, dX, dU = walker.T, walker.dX, walker.dU
    assert_demo_fits(walker, demo, 1.0)  # shapes, the motors' range, made for the shipped model
    meta = demo.meta
    assert meta["T"] == T and meta["dt"] == pytest.approx(walker.dt)
    config = json.loads(json.dumps(dataclasses.asdict(walker.config)))
    assert {k: config[k] for k in meta["task_config"]} == meta["task_config"]  # ... and cost
    assert all("push" in k for k in set(config) - set(meta["task_config"]))  # settings added since: pushes only
    assert {"horizon", "commit", "iters", "track_state", "track_action"} <= set(meta["script_config"])
    np.testing.assert_array_equal(demo.X[0], walker.initial_state(walker.train_conditions[0]))
    assert not walker.fell(demo.X[None])[0] and demo.X[-1, 0] - demo.X[0, 0] > 3.0
    # The controller u = U + K (x - X).
    ctrl = walker.demo_controller(action_std=0.05)
    assert ctrl.K.shape == (T, dU, dX) and ctrl.k.shape == (T, dU)
    np.testing.assert_allclose(np.einsum("tux,tx->tu", ctrl.K, demo.X) + ctrl.k, demo.U, atol=1e-12)
    np.testing.assert_allclose(ctrl.S, np.broadcast_to(0.05**2 * np.eye(dU), (T, dU, dU)))


def test_demo_is_a_mujoco_rollout(walker):
    """Replaying the nominal actions open loop through the sampler reproduces the nominal states."""
    demo = walker.demo()
    open_loop = lambda t, x, noise: np.broadcast_to(demo.U[t], x.shape[:2] + (walker.dU,))  # noqa: E731
    traj = LockstepSampler().sample(walker, open_loop, walker.train_conditions[:1], 1, jax.random.PRNGKey(0))
    np.testing.assert_allclose(traj.X[0, 0, :100], demo.X[:100], atol=1e-6)  # the open loop is unstable later


def test_stabilized_demo_does_not_fall_early(walker):
    short = Walker(dataclasses.replace(walker.config, T=150))  # the first 1.5 s
    ctrl = short.demo_controller(action_std=0.05)
    conds = short.train_conditions
    policy = LinearGaussianPolicy.shared(ctrl, len(conds))
    traj = LockstepSampler().sample(short, policy, conds, 3, jax.random.PRNGKey(0))
    X = traj.X.reshape(-1, short.T, short.dX)
    assert not short.fell(X).any()
    assert np.all(short.distance(X) > 0.8)


def test_a_demo_asset_that_does_not_fit_is_one_clear_error(walker, tmp_path, monkeypatch):
    demo = walker.demo()
    bad = tmp_path / "bad.npz"
    np.savez(bad, X=demo.X, U=demo.U, K=demo.K[:, :, :-1], meta=np.asarray(json.dumps(demo.meta)))
    monkeypatch.setattr(Walker, "demo_path", lambda self: bad)
    with pytest.raises(ModelError, match=r"has shapes X \(500, 18\), U \(500, 6\), K \(500, 6, 17\); "
                                         r"expected \[T, 18\], \[T, 6\], \[T, 6, 18\]"):
        walker.demo()
    bad.write_bytes(b"not an npz")
    with pytest.raises(ModelError, match="walker demonstration .* is unreadable"):
        walker.demo()
    monkeypatch.setattr(Walker, "demo_path", lambda self: tmp_path / "missing.npz")
    with pytest.raises(ModelError, match="run scripts/make_demo.py --task walker"):
        walker.demo()


@pytest.mark.slow
def test_stabilized_demo_walks_3m_in_90_percent_of_noisy_rollouts(walker):
    demo = walker.demo()
    result = check_demo(walker, demo.X, demo.U, demo.K, starts=50, samples=2, state_std=0.01,
                        action_std=0.05, seed=1)
    assert result["walked_3m"] >= 0.9, result


# ----------------------------------------------------------------------------- push recovery

PUSHES = ["train_push_force=300,-300", "train_push_onset=0.5,0.6", "test_push_force=250", "test_push_onset=0.7",
          "T=120"]


def test_push_conditions_come_from_the_options():
    w = tasks.make("walker", PUSHES)
    assert [c.name for c in w.train_conditions] == ["train0", "train1"] and len(w.test_conditions) == 1
    p = w.train_conditions[1].push
    assert p.force == (-300.0, 0.0, 0.0) and p.onset == 60 and p.steps == 10 and p.body == "torso"
    assert all(c.qpos == w.config.home_qpos for c in w.train_conditions + w.test_conditions)


@pytest.mark.parametrize("options, message", [
    (["train_push_force=300", "train_push_onset=1.15", "T=120"], "ends past the horizon"),
    (["train_push_force=300", "train_push_onset=-0.1"], "must be >= 0"),
    (["train_push_force=300,200", "train_push_onset=1"], "one value per push"),
    (["push_duration=-0.1"], "allowed: > 0"),
    (["train_push_force=300", "train_push_onset=1", "push_duration=0.015"], "not a multiple of the control step"),
])
def test_bad_push_settings_are_refused_in_one_line(options, message):
    with pytest.raises(tasks.TaskOptionError, match=message) as e:
        tasks.make("walker", options)
    assert "\n" not in str(e.value)


def _open_loop(task, conditions, U):
    policy = lambda t, x, noise: np.broadcast_to(U[t], x.shape[:2] + (task.dU,))  # noqa: E731
    return LockstepSampler().sample(task, policy, conditions, 1, jax.random.PRNGKey(0), record=True)


def test_a_push_acts_only_while_it_lasts_and_in_its_direction(walker):
    w = tasks.make("walker", PUSHES)
    demo = walker.demo()
    still = dataclasses.replace(w.train_conditions[0], push=None)
    traj = _open_loop(w, [still, w.train_conditions[0], w.train_conditions[1]], demo.U)
    X = traj.X[:, 0]
    onset, end = 50, 60
    np.testing.assert_array_equal(X[1, :onset + 1], X[0, :onset + 1])  # nothing before the push acts
    assert not np.array_equal(X[1, onset + 2], X[0, onset + 2])
    dv = X[1:, end, w.x_vel] - X[0, end, w.x_vel]
    assert dv[0] > 0.3  # 300 N for 0.1 s on the walker's 3.5 kg torso: forward
    p2 = w.train_conditions[1].push.onset
    assert X[2, p2 + 10, w.x_vel] - X[0, p2 + 10, w.x_vel] < -0.3  # the other push: backward
    # a restart from the recorded state at step `end` (branch rollouts) replays the rest exactly:
    # the push is applied by time, not carried in the saved state
    start = traj.physics[:, :, end]
    branch = LockstepSampler().sample(w, lambda t, x, n: np.broadcast_to(demo.U[t], x.shape[:2] + (w.dU,)),
                                      [still] + list(w.train_conditions), 1, None, start=start, start_t=end,
                                      noise=np.zeros((3, 1, w.T - end, w.dU)))
    np.testing.assert_allclose(branch.X[:, 0], X[:, end:], atol=1e-12)


def test_the_planner_sees_the_push_as_the_sampler_does():
    from policysearch import ilqr

    w = tasks.make("walker", PUSHES)
    demo = tasks.make("walker").demo()
    cond = w.train_conditions[0]
    plant = ilqr.Plant(w, cond, ilqr.Config(threads=1))
    ref = plant.rollout(demo.U[:w.T])
    np.testing.assert_allclose(ref.X, _open_loop(w, [cond], demo.U).X[0, 0], atol=1e-12)
    # the chained derivatives at a pushed step predict a perturbed rollout
    A, B, G = plant.linearize(ref)
    du = 1e-5 * np.ones(w.dU)
    U2 = demo.U[:w.T].copy()
    U2[52] += du
    new = plant.rollout(U2)
    pred = B[52] @ du
    np.testing.assert_allclose(plant.diff(new.states[53], ref.states[53]), pred, atol=2e-3 * np.abs(pred).max())


SMALL_GAIT = GaitConfig(horizon=10, commit=5, iters=1, tail=5, planner=dataclasses.replace(GAIT_PLANNER, threads=1))


def test_a_push_plan_is_a_mujoco_rollout_through_the_push_and_is_cached(tmp_path, monkeypatch):
    """push_init="plan": the condition's initial controller is its own plan through the push;
    the plan is planned once and read back from the cache."""
    monkeypatch.setenv("POLICYSEARCH_PLAN_CACHE", str(tmp_path))
    monkeypatch.setattr(Walker, "push_planner", SMALL_GAIT)
    w = tasks.make("walker", ["T=30", "train_push_force=300", "train_push_onset=0.1", "push_init=plan"])
    cond = w.train_conditions[0]
    ctrl = w.initial_controller(cond)
    plan = w.push_plan(cond)
    files = list(tmp_path.iterdir())
    assert len(files) == 1 and files[0].suffix == ".npz"
    assert plan.X.shape == (w.T, w.dX) and plan.K.shape == (w.T, w.dU, w.dX) and np.all(np.abs(plan.U) <= 1.0)
    np.testing.assert_array_equal(plan.X[0], w.initial_state(cond))
    # the noise-free controller is the plan, and replayed by the sampler (which applies the push
    # itself) it reproduces the planner's states: the two see the same push
    np.testing.assert_allclose(np.einsum("tux,tx->tu", ctrl.K, plan.X) + ctrl.k, plan.U, atol=1e-10)
    policy = LinearGaussianPolicy(jax.tree.map(lambda a: jnp.asarray(a)[None], ctrl))
    traj = LockstepSampler().sample(w, policy, [cond], 1, None, noise=np.zeros((1, 1, w.T, w.dU)))
    np.testing.assert_allclose(traj.X[0, 0], plan.X, atol=1e-8)
    # a push at that time moves the plan away from the unpushed one
    still = w.push_plan(dataclasses.replace(cond, push=dataclasses.replace(cond.push, force=(0.0, 0.0, 0.0))))
    assert plan.X[15, w.x_vel] - still.X[15, w.x_vel] > 0.3
    assert len(list(tmp_path.iterdir())) == 2  # another condition, another plan
    # read back without planning; a corrupt file is planned again
    from policysearch import ilqr

    monkeypatch.setattr(ilqr, "plan_gait", lambda *a, **k: (_ for _ in ()).throw(AssertionError("planned again")))
    np.testing.assert_array_equal(w.push_plan(cond).K, plan.K)
    files[0].write_bytes(b"not an npz")
    monkeypatch.undo()
    monkeypatch.setenv("POLICYSEARCH_PLAN_CACHE", str(tmp_path))
    np.testing.assert_allclose(w.push_plan(cond, SMALL_GAIT).X, plan.X, atol=1e-12)  # deterministic


def test_push_plans_are_not_cached_when_the_cache_is_off_and_unpushed_conditions_keep_the_demo(tmp_path, monkeypatch):
    monkeypatch.setenv("POLICYSEARCH_PLAN_CACHE", "off")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    w = tasks.make("walker", ["T=20", "train_push_force=100", "train_push_onset=0.05", "push_init=plan"])
    w.push_plan(w.train_conditions[0], SMALL_GAIT)
    assert not any(tmp_path.rglob("*.npz"))
    plain = tasks.make("walker", ["T=20", "push_init=plan"])  # no pushes: the demonstration
    np.testing.assert_array_equal(plain.initial_controller(plain.train_conditions[0]).k,
                                  plain.demo_controller().k)


def test_an_unknown_push_init_is_refused_in_one_line():
    with pytest.raises(tasks.TaskOptionError, match="push_init='mpc' is not one of demo, plan") as e:
        tasks.make("walker", ["push_init=mpc"])
    assert "\n" not in str(e.value)


def test_the_demonstration_as_a_stationary_phase_policy_walks_every_condition(walker):
    policy = walker.phase_policy()
    conds = walker.train_conditions + walker.test_conditions
    X = policy.X
    np.testing.assert_array_equal(policy.phase(X[[10, 250, 400]]), [10, 250, 400])  # the nominal is its own phase
    traj = LockstepSampler().sample(walker, policy, conds, 1, None, noise=np.zeros((len(conds), 1, walker.T, walker.dU)))
    Xr = traj.X[:, 0]
    assert not walker.fell(Xr).any()  # the time-indexed gains, made stationary, still walk
    assert np.all(walker.distance(Xr) > 4.5)


def test_swimmer_wave_start_is_the_open_loop_travelling_wave_and_swims():
    """start=wave: K = 0, k_t = (sin w t, sin(w t + lag)), covariance wave_std^2 I; its mean
    swims forward in 10 s (the sweep of benchmarks/swimmer_gaits.py: about 1.9 m), while the
    default start (rest) leaves the controllers to the algorithm."""
    assert tasks.make("swimmer").initial_controller(tasks.make("swimmer").train_conditions[0]) is None
    task = tasks.make("swimmer", ["T=200", "start=wave", "wave_std=0.2"])
    ctrl = task.initial_controller(task.train_conditions[0])
    t = np.arange(task.T) * task.dt
    np.testing.assert_allclose(np.asarray(ctrl.K), 0.0)
    np.testing.assert_allclose(np.asarray(ctrl.k), np.stack([np.sin(6.0 * t), np.sin(6.0 * t - 1.26)], -1), atol=1e-12)
    np.testing.assert_allclose(np.asarray(ctrl.S), np.broadcast_to(0.04 * np.eye(2), (task.T, 2, 2)), atol=1e-12)
    policy = LinearGaussianPolicy.shared(ctrl, 1)
    X = LockstepSampler().sample(task, policy, task.train_conditions[:1], 1, None,
                                 noise=np.zeros((1, 1, task.T, task.dU))).X
    assert task.distance(X[0])[0] > 1.5
    backward = tasks.make("swimmer", ["T=200", "start=wave", "wave_lag=1.26"])
    X = LockstepSampler().sample(backward, LinearGaussianPolicy.shared(backward.initial_controller(
        backward.train_conditions[0]), 1), backward.train_conditions[:1], 1, None, noise=np.zeros((1, 1, 200, 2))).X
    assert backward.distance(X[0])[0] < 0.5  # the wave the other way does not swim forward


def test_swimmer_start_defaults_are_the_documented_ones():
    from policysearch.tasks.locomotion import SwimmerConfig

    c = SwimmerConfig()
    assert (c.T, c.start, c.wave_freq, c.wave_lag, c.wave_std) == (100, "rest", 6.0, -1.26, 0.1)


@pytest.mark.parametrize("option, message", [
    ("start=sine", "start='sine' is not one of rest, wave"),
    ("start=WAVE", "start='WAVE' is not one of rest, wave"),
    ("wave_std=0", "wave_std=0.0 is out of range; allowed: > 0"),
    ("wave_std=1e200", "wave_std=1e+200 is out of range; allowed: in [0, 10]"),
    ("wave_freq=nan", "wave_freq=nan is out of range; allowed: in [-1000, 1000]"),
    ("wave_freq=1e308", "wave_freq=1e+308 is out of range; allowed: in [-1000, 1000]"),
    ("wave_lag=-inf", "wave_lag=-inf is out of range; allowed: in [-100, 100]"),
])
def test_swimmer_start_options_are_checked(option, message):
    with pytest.raises(tasks.TaskOptionError, match=re.escape(message)):
        tasks.make("swimmer", [option])


def test_walker_v1_keeps_v0s_gait_and_its_gains_lose_the_outliers():
    v0, v1 = tasks.make("walker-v0").demo(), tasks.make("walker-v1").demo()
    assert tasks.resolve("walker") == "walker-v1"
    np.testing.assert_array_equal(v1.X, v0.X)
    np.testing.assert_array_equal(v1.U, v0.U)
    largest = np.abs(v0.K).max(axis=(1, 2))
    assert largest.max() > 1000 and np.abs(v1.K).max() < 50  # v0's spike (step 310) is gone
    change = np.abs(v1.K - v0.K).max(axis=(1, 2))
    assert np.median(change) < 0.2 and change[310] > 1000  # the same gains but at and before the outliers
    assert v1.meta["gait_config"]["outlier_factor"] == 50.0 and v1.meta["nominal_from"]["file"] == "walker_demo.npz"
    assert v1.meta["check"]["fell"] <= 0.05
