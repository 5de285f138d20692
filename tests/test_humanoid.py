"""humanoid-run: the model, per-condition terrain, the cost's terms, the metric, pushes."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from conftest import assert_demo_fits
from policysearch import tasks
from policysearch.sampler import LinearGaussianPolicy, LockstepSampler


@pytest.fixture(scope="module")
def task():
    return tasks.make("humanoid-run", ["T=40"])


def test_dimensions_and_observation(task):
    assert (task.dX, task.dO, task.dU) == (47, 45, 17)
    assert task.dt == pytest.approx(0.015)
    assert list(task.obs_idx[:2]) == [2, 3]  # the root's x and y are hidden
    assert task.state_labels[task.x_vel] == "qd_root_vx"


def test_each_condition_has_its_own_terrain_flat_at_the_start(task):
    conds = task.train_conditions + task.test_conditions
    fields = [task.model(c).hfield_data.copy() for c in conds]
    assert all(0 <= f.min() and f.max() <= task.config.terrain_height + 1e-12 for f in fields)
    assert all(not np.array_equal(a, b) for i, a in enumerate(fields) for b in fields[i + 1:])
    for c in conds:
        assert task.terrain_height_at(c, 0.0) == 0.0 and task.terrain_height_at(c, 0.9) == 0.0  # level start
        assert max(task.terrain_height_at(c, x) for x in np.linspace(3, 15, 60)) > 0.02  # bumps ahead
    flat = tasks.make("humanoid-run", ["terrain_height=0"])
    assert flat.model(flat.train_conditions[0]).hfield_data.max() == 0.0


def test_terrain_smoothing_is_scipys_gaussian_filter_bit_for_bit():
    """smooth_wrap replaces scipy.ndimage.gaussian_filter(mode="wrap") (half a second to import)."""
    from scipy.ndimage import gaussian_filter

    from policysearch.tasks.humanoid import smooth_wrap

    rng = np.random.default_rng(0)
    shapes = [(161, 481), (5, 7), (1, 30)] + [tuple(rng.integers(2, 90, 2)) for _ in range(30)]
    for i, shape in enumerate(shapes):
        z = rng.normal(size=shape)
        sigmas = (3.2, 10.0) if i == 0 else tuple(rng.uniform(0.0, 12.0, 2))  # radius > size, too
        np.testing.assert_array_equal(smooth_wrap(z, sigmas), gaussian_filter(z, sigmas, mode="wrap"))
    z = rng.normal(size=(9, 11))
    np.testing.assert_array_equal(smooth_wrap(z, (0.0, 2.0)), gaussian_filter(z, (0.0, 2.0), mode="wrap"))


def test_cost_terms_at_the_standing_pose(task):
    x = jnp.asarray(task.initial_state(task.train_conditions[0]))
    terms = {k: float(v) for k, v in task.terms(x, jnp.zeros(task.dU), 0).items()}
    assert terms["upright"] < 5e-3 and terms["action"] == 0.0  # upright (within the initial noise), no command
    vx = float(x[task.x_vel])  # the initial noise only
    c = task.config
    assert terms["speed"] == pytest.approx(c.w_speed * vx**2, rel=1e-9)  # the speed target ramps up from 0
    half = c.ramp_time / 2 / task.dt  # the step halfway up the ramp
    assert float(task.terms(x, jnp.zeros(task.dU), half)["speed"]) == pytest.approx(
        c.w_speed * (vx - c.v_target / 2) ** 2, rel=1e-9)
    for t in (c.ramp_time / task.dt, 300):
        assert float(task.terms(x, jnp.zeros(task.dU), t)["speed"]) == pytest.approx(
            c.w_speed * (vx - c.v_target) ** 2, rel=1e-9)
    tilted = x.at[3:7].set(jnp.array([np.cos(0.25), np.sin(0.25), 0.0, 0.0]))  # 0.5 rad about x
    up_z = np.cos(0.5)
    assert float(task.terms(tilted, jnp.zeros(task.dU), 0)["upright"]) == pytest.approx(
        task.config.w_upright * (1 - up_z), rel=1e-6)


def test_a_limp_humanoid_falls_and_its_metric_stops_at_the_fall():
    task = tasks.make("humanoid-run", ["T=100"])  # 1.5 s
    zero = lambda t, x, n: np.zeros(x.shape[:2] + (task.dU,))  # noqa: E731
    traj = LockstepSampler().sample(task, zero, task.train_conditions[:1], 1, jax.random.PRNGKey(0))
    X = traj.X[0]
    assert task.fell(X)[0] and task.metric_extras(X, traj.U[0], None)["fell"][0] == 1.0
    first = int(task.unhealthy(X)[0].argmax())
    assert task.metric(X, traj.U[0], None)[0] == pytest.approx(X[0, first, 0] - X[0, 0, 0])


def test_pushes_take_a_direction_in_the_horizontal_plane():
    t = tasks.make("humanoid-run", ["train_push_force=300,300", "train_push_onset=0.3,0.3",
                                    "train_push_angle=0,90", "T=60"])
    f0, f1 = (c.push.force for c in t.train_conditions)
    np.testing.assert_allclose(f0, (300, 0, 0), atol=1e-9)
    np.testing.assert_allclose(f1, (0, 300, 0), atol=1e-9)
    assert t.train_conditions[0].push.steps == 7  # 105 ms at 15 ms per control step
    with pytest.raises(tasks.TaskOptionError, match="push_angle needs one value per push"):
        tasks.make("humanoid-run", ["train_push_force=300", "train_push_onset=0.3", "train_push_angle=0,90"])


# ----------------------------------------------------------------------------- the demonstration


@pytest.fixture(scope="module")
def runner():
    return tasks.make("humanoid-run")


def test_demo_loads_and_is_a_flat_ground_run_from_the_first_pose(runner):
    demo = runner.demo()
    assert_demo_fits(runner, demo, 0.4)
    assert demo.meta["task_options"] == ["terrain_height=0"]
    dU = runner.dU
    np.testing.assert_array_equal(demo.X[0], runner.initial_state(runner.train_conditions[0]))
    assert not runner.fell(demo.X[None])[0] and demo.X[-1, 0] - demo.X[0, 0] > 10.0  # 10 m without falling
    # an open-loop MuJoCo rollout on flat ground (the terrain starts flat: the first 0.5 s agree on it too)
    flat = tasks.make("humanoid-run", ["terrain_height=0"])
    open_loop = lambda t, x, noise: np.broadcast_to(demo.U[t], x.shape[:2] + (dU,))  # noqa: E731
    traj = LockstepSampler().sample(flat, open_loop, flat.train_conditions[:1], 1, jax.random.PRNGKey(0))
    np.testing.assert_allclose(traj.X[0, 0, :60], demo.X[:60], atol=1e-6)  # the open loop is unstable later


def test_demo_controller_runs_on_the_training_terrain_early_on(runner):
    import dataclasses

    short = type(runner)(dataclasses.replace(runner.config, T=100))  # the first 1.5 s
    ctrl = short.demo_controller(action_std=0.02)
    conds = short.train_conditions
    policy = LinearGaussianPolicy.shared(ctrl, len(conds))
    X = LockstepSampler().sample(short, policy, conds, 2, jax.random.PRNGKey(0)).X.reshape(-1, short.T, short.dX)
    assert not short.fell(X).any()
    assert np.all(X[:, -1, 0] - X[:, 0, 0] > 1.5)  # (the nominal without feedback: 7 of these 8 fall)


def test_filmstrip_shows_the_demo_side_by_side(runner):
    from policysearch.render import filmstrip

    demo = runner.demo()
    img = filmstrip(runner, runner.train_conditions[0], demo.X, [0, 200], width=40, height=60)
    assert img.shape == (60, 80, 3) and img.dtype == np.uint8
    assert not np.array_equal(img[:, :40], img[:, 40:])  # two different poses (the camera follows)
    with pytest.raises(ValueError, match="not MuJoCo's"):
        filmstrip(tasks.make("reacher2d"), tasks.make("reacher2d").train_conditions[0], demo.X, [0])
