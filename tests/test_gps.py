"""Guided policy search: the policy's fit and linearization, and MDGPS end to end."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from policysearch import policy as pol
from policysearch.algos import gps
from policysearch.run import TrainConfig, metric_columns_equal, read_metrics, train


def test_rewhiten_keeps_the_policy_function():
    cfg = pol.PolicyConfig(width=16, depth=2)
    params = pol.init(cfg, 3, 2, jax.random.PRNGKey(0))
    obs = jax.random.normal(jax.random.PRNGKey(1), (64, 3)) * jnp.array([1.0, 10.0, 0.1]) + 5.0
    again = pol.rewhiten(params, obs)
    np.testing.assert_allclose(pol.mean(cfg, again, obs), pol.mean(cfg, params, obs), atol=1e-12)
    np.testing.assert_allclose(again.obs_std, jnp.std(obs, axis=0), rtol=1e-12)


def test_fit_matches_a_linear_controller_and_sets_the_noise_from_the_precision():
    cfg = pol.PolicyConfig(steps=3000)
    key = jax.random.PRNGKey(2)
    obs = jax.random.normal(key, (400, 4))
    A = jax.random.normal(jax.random.PRNGKey(3), (2, 4))
    target = obs @ A.T + jnp.array([0.5, -1.0])
    prec = jnp.broadcast_to(jnp.diag(jnp.array([4.0, 1.0])), (400, 2, 2))
    params = pol.rewhiten(pol.init(cfg, 4, 2, jax.random.PRNGKey(4)), obs)
    opt_state = pol.optimizer(cfg).init(params.net)
    params, _, before, after = pol.fit(cfg, params, opt_state, obs, target, prec, jnp.ones(400), key)
    assert after < 0.01 * before, (before, after)
    np.testing.assert_allclose(params.std, [0.5, 1.0], rtol=1e-12)  # 1 / sqrt(diag(mean precision))
    # Points of weight 0 do not count.
    w = jnp.ones(400).at[:200].set(0.0)
    loss = pol.weighted_loss(cfg, params, obs, target.at[:200].add(100.0), prec, w)
    assert float(loss) == pytest.approx(float(pol.weighted_loss(cfg, params, obs[200:], target[200:], prec[200:],
                                                                jnp.ones(200))))


def test_linearization_of_a_linear_policy_is_exact():
    """depth 0: mu(o) = W (o - m) / s + b, so K = W / s, k = b - K m and S = diag(sigma^2)."""
    cfg = pol.PolicyConfig(depth=0)
    params = pol.init(cfg, 4, 2, jax.random.PRNGKey(5), std=0.3)
    X = jax.random.normal(jax.random.PRNGKey(6), (5, 10, 4)) * 0.2 + jnp.linspace(0, 1, 10)[None, :, None]
    params = pol.rewhiten(params, X.reshape(-1, 4))
    lin = pol.linearize(cfg, params, lambda x: x, X, reg=0.0)  # reg > 0 biases K by about reg / var(x)
    layer = params.net.layers[0]
    K = layer.weight / params.obs_std
    k = layer.bias - K @ params.obs_mean
    np.testing.assert_allclose(lin.K, jnp.broadcast_to(K, lin.K.shape), atol=1e-9)
    np.testing.assert_allclose(lin.k, jnp.broadcast_to(k, lin.k.shape), atol=1e-9)
    np.testing.assert_allclose(lin.S, jnp.broadcast_to(jnp.diag(params.std**2), lin.S.shape), atol=1e-9)


@pytest.fixture(scope="module")
def pointmass_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("mdgps") / "run"
    train(TrainConfig(task="pointmass", algo="mdgps", iterations=4, seed=0, out=out))
    return out


def test_mdgps_policy_reaches_training_and_test_starts_on_pointmass(pointmass_run):
    """One network for 4 training starts, evaluated on 4 new ones (measured: 4.8e-3 and
    4.1e-3 at iteration 4, from 0.16 and 0.19 after the first)."""
    rows = read_metrics(pointmass_run / "metrics.csv")
    first, last = rows[0], rows[-1]
    assert float(last["policy/train_metric"]) < 0.02, last
    assert float(last["policy/test_metric"]) < 0.02, last
    assert float(last["metric"]) < 0.1 * float(first["metric"])  # the controllers learned too
    assert (pointmass_run / "learning_curve.png").stat().st_size > 10_000


def test_mdgps_resumes_exactly(pointmass_run, tmp_path):
    out = tmp_path / "resumed"
    train(TrainConfig(task="pointmass", algo="mdgps", iterations=2, seed=0, out=out))
    train(TrainConfig(task="pointmass", algo="mdgps", iterations=4, seed=0, out=out))
    assert metric_columns_equal(read_metrics(pointmass_run / "metrics.csv"), read_metrics(out / "metrics.csv"))


@pytest.mark.parametrize(
    "make,message",
    [
        (lambda: gps.MDGPSConfig(step_rule="newton"), "mdgps.step_rule='newton' is not valid; allowed: classic, policy"),
        (lambda: gps.MDGPSConfig(samples=1), "mdgps.samples=1 is out of range"),
        (lambda: pol.PolicyConfig(activation="sigmoid"), "policy.activation='sigmoid' is not valid"),
        (lambda: pol.PolicyConfig(batch_size=0), "policy.batch_size=0 is out of range"),
    ],
)
def test_configs_reject_bad_values(make, message):
    with pytest.raises(ValueError, match=message.replace("(", r"\(").replace(")", r"\)")):
        make()


def test_render_shows_the_learned_network(pointmass_run, tmp_path):
    import imageio.v3 as iio

    from policysearch.run import RenderConfig, render

    path = render(RenderConfig(out=tmp_path / "policy.gif", run=pointmass_run, width=64, height=48))
    frames = iio.imread(path)
    assert frames.shape[0] == 50 and frames.shape[2] == 4 * 64  # T frames, the 4 training starts side by side


def test_a_nonfinite_policy_fit_keeps_the_last_network_and_is_logged(monkeypatch):
    from policysearch import tasks
    from policysearch.sampler import LockstepSampler

    task = tasks.make("pointmass")
    cfg = gps.MDGPSConfig(policy=pol.PolicyConfig(steps=10))
    state = gps.init(cfg, task, jax.random.PRNGKey(0))
    traj = LockstepSampler().sample(task, gps.policy(state), task.train_conditions, cfg.samples, jax.random.PRNGKey(1))
    state, _ = gps.step(cfg, task, state, traj)  # a normal first iteration
    real_fit = pol.fit

    def broken_fit(*args, **kwargs):
        params, opt_state, before, after = real_fit(*args, **kwargs)
        return jax.tree.map(lambda a: a * jnp.nan, params), opt_state, before, after * jnp.nan

    monkeypatch.setattr(pol, "fit", broken_fit)
    traj = LockstepSampler().sample(task, gps.policy(state), task.train_conditions, cfg.samples, jax.random.PRNGKey(2))
    new, metrics = gps.step(cfg, task, state, traj)
    assert "policy:nonfinite_fit" in metrics["events"]
    for a, b in zip(jax.tree.leaves(new.policy), jax.tree.leaves(state.policy)):
        np.testing.assert_array_equal(a, b)
    assert int(new.iteration) == 2


def test_a_c_step_without_a_positive_definite_solution_falls_back_and_is_logged(monkeypatch):
    from policysearch import lqr, tasks
    from policysearch.sampler import LockstepSampler

    task = tasks.make("pointmass")
    cfg = gps.MDGPSConfig(policy=pol.PolicyConfig(steps=10))
    state = gps.init(cfg, task, jax.random.PRNGKey(0))
    sampler = LockstepSampler()
    traj = sampler.sample(task, gps.policy(state), task.train_conditions, cfg.samples, jax.random.PRNGKey(1))
    state, _ = gps.step(cfg, task, state, traj)
    real = lqr.kl_constrained_update

    def no_pd(cost, dyn, prev, eta0, epsilon, cfg=lqr.DualConfig()):
        upd = real(cost, dyn, prev, eta0, epsilon)
        return upd._replace(pd_failed=np.bool_(True), converged=np.bool_(False), fail_t=np.int64(9))

    # Every update fails, the fallback's too, so each condition keeps its last accepted controller.
    monkeypatch.setattr(gps.lqr, "kl_constrained_update", no_pd)
    traj = sampler.sample(task, gps.policy(state), task.train_conditions, cfg.samples, jax.random.PRNGKey(2))
    new, metrics = gps.step(cfg, task, state, traj)
    assert metrics["events"].split(";") == [f"cond{m}:no_pd_t9" for m in range(4)]
    assert np.all(np.asarray(new.traj.step_mult) < np.asarray(state.traj.step_mult))  # the steps shrank
    for a, b in zip(jax.tree.leaves(new.traj.ctrl), jax.tree.leaves(state.traj.prev_ctrl)):
        np.testing.assert_array_equal(a, b)
