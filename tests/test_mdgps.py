"""Guided policy search: the policy's fit and linearization, and MDGPS end to end."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from policysearch import guided
from policysearch import policy as pol
from policysearch.algos import mdgps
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
    # not even where they are not finite (a fallen walker's states: its steps after the fall are
    # left out of the fit, and its tumbling overflows the squared error)
    wild = target.at[:100].set(jnp.inf).at[100:200].set(1e30)
    assert float(pol.weighted_loss(cfg, params, obs.at[:50].set(jnp.nan), wild, prec, w)) == pytest.approx(float(loss))


def test_augmented_states_keep_the_samples_and_perturb_by_their_spread():
    scale = jnp.array([1.0, 2.0, 0.0])
    X = jax.random.normal(jax.random.PRNGKey(20), (2, 400, 3, 3)) * scale
    use = jnp.ones((2, 400, 3), bool).at[1, 1:, 2].set(False)  # one usable sample: no spread
    Xa, ua = guided.augment_states(X, use, 2, 0.5, jax.random.PRNGKey(21))
    assert Xa.shape == (2, 1200, 3, 3) and ua.shape == (2, 1200, 3)
    np.testing.assert_array_equal(Xa[:, :400], X)  # the samples first, then their copies
    np.testing.assert_array_equal(ua, jnp.tile(use, (1, 3, 1)))
    d = (Xa[:, 400:].reshape(2, 2, 400, 3, 3) - X[:, None])  # [M, copies, N, T, dX]
    np.testing.assert_allclose(d[0].std(axis=(0, 1)), 0.5 * jnp.broadcast_to(scale, (3, 3)), rtol=0.1)
    assert float(jnp.abs(d[1, :, :, 2]).max()) == 0.0  # a step with one usable sample is copied as it is
    # an unused step's state does not count, even where it is not finite (a fallen walker's)
    part = use.at[0, 200:, 1].set(False)
    wild, _ = guided.augment_states(X.at[0, 200:, 1].set(jnp.nan), part, 2, 0.5, jax.random.PRNGKey(21))
    kept = wild[0, :, 1].reshape(3, 400, 3)[:, :200]  # the usable samples and their copies
    assert bool(jnp.all(jnp.isfinite(kept)))
    ratio = (kept[1:] - kept[0]).std(axis=(0, 1))[:2] / X[0, :200, 1, :2].std(axis=0)
    np.testing.assert_allclose(ratio, [0.5, 0.5], rtol=0.1)  # the spread of the 200 usable ones
    # only the dimensions given are perturbed: the fit gives those the observation depends on
    dims = guided.observed_dims(lambda x: jnp.exp(x[..., 2:3]) * x[..., :1], X[0, 0])
    np.testing.assert_array_equal(dims, [True, False, True])
    Xo, _ = guided.augment_states(X, use, 2, 0.5, jax.random.PRNGKey(21), dims)
    np.testing.assert_array_equal(Xo[..., 1], jnp.tile(X[..., 1], (1, 3, 1)))
    np.testing.assert_array_equal(Xo[..., 0], Xa[..., 0])


def test_augmented_fit_learns_the_controllers_feedback_where_the_samples_do_not_vary():
    """Samples of a linear controller u = K x + k that lie on one line in state space do not
    determine K off that line; the fit on their perturbed copies, each labelled K x' + k, does.
    A linear network (depth 0) shows its gains directly."""
    from policysearch.lingauss import from_covariance

    dX, dU, T, N = 4, 2, 3, 30
    K = jax.random.normal(jax.random.PRNGKey(22), (dU, dX))
    k = jnp.array([0.3, -0.2])
    ctrl = from_covariance(jnp.broadcast_to(K, (1, T, dU, dX)), jnp.broadcast_to(k, (1, T, dU)),
                           jnp.broadcast_to(jnp.eye(dU), (1, T, dU, dU)))
    along = jnp.array([1.0, 1.0, 1.0, 1.0]) / 2
    X = (jax.random.normal(jax.random.PRNGKey(23), (1, N, T, 1)) * along)  # every state on one line
    gains = {}
    for copies in (0, 4):
        cfg = pol.PolicyConfig(depth=0, steps=3000, lr=1e-2, augment=copies, augment_std=1.0)
        params = pol.init(cfg, dX, dU, jax.random.PRNGKey(24))
        opt_state = pol.optimizer(cfg).init(params.net)
        params, *_ = guided.fit_policy(cfg, lambda x: x, params, opt_state, ctrl, X, jnp.ones((1,), bool),
                                       jax.random.PRNGKey(25))
        gains[copies] = params.net.layers[0].weight / params.obs_std
    err = {c: float(jnp.linalg.norm(g - K) / jnp.linalg.norm(K)) for c, g in gains.items()}
    assert err[4] < 0.05, err
    assert err[0] > 0.3, err  # the plain fit only matches K along the line


def test_the_memory_estimate_counts_the_augmented_copies():
    from policysearch import tasks

    task = tasks.make("pointmass")
    base = mdgps.Config(policy_buffer=3)
    more = mdgps.Config(policy_buffer=3, policy=pol.PolicyConfig(augment=4))
    points = 3 * len(task.train_conditions) * base.samples * task.T  # every step the fit holds, this iteration's too
    per_copy = 8 * 3 * (task.dO + task.dU + task.dU**2) + 8 * task.dX
    assert mdgps.memory_bytes(more, task) - mdgps.memory_bytes(base, task) >= 4 * points * per_copy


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
        (lambda: mdgps.Config(step_rule="newton"), "mdgps.step_rule='newton' is not valid; allowed: classic, policy"),
        (lambda: mdgps.Config(samples=1), "mdgps.samples=1 is out of range"),
        (lambda: mdgps.Config(sample="both"), "mdgps.sample='both' is not valid"),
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


def _after_one_iteration(algo):
    """pointmass, `algo` (a module) with a 10-step fit, its state after one normal iteration,
    and the next iteration's rollouts."""
    from policysearch import tasks
    from policysearch.sampler import LockstepSampler

    task = tasks.make("pointmass")
    cfg = algo.Config(policy=pol.PolicyConfig(steps=10))
    state = algo.init(cfg, task, jax.random.PRNGKey(0))
    traj = LockstepSampler().sample(task, algo.policy(cfg, state, task), task.train_conditions, cfg.samples,
                                    jax.random.PRNGKey(1))
    state, metrics = algo.step(cfg, task, state, traj)
    assert "policy:" not in metrics["events"] and np.isfinite(metrics["policy/loss_after"])
    traj = LockstepSampler().sample(task, algo.policy(cfg, state, task), task.train_conditions, cfg.samples,
                                    jax.random.PRNGKey(2))
    return task, cfg, state, traj


def test_a_nonfinite_policy_fit_keeps_the_last_network_and_is_logged():
    """An absurd learning rate makes the S-step's network non-finite: it is not kept."""
    task, _, state, traj = _after_one_iteration(mdgps)
    broken = mdgps.Config(policy=pol.PolicyConfig(steps=10, lr=1e300))
    new, metrics = mdgps.step(broken, task, state, traj)
    assert "policy:nonfinite_fit" in metrics["events"]
    for a, b in zip(jax.tree.leaves(new.policy), jax.tree.leaves(state.policy)):
        np.testing.assert_array_equal(a, b)
    assert int(new.iteration) == 2


def test_sampling_the_network_from_iteration_two(monkeypatch):
    """sample="policy": the first iteration rolls out the initial controllers, the next ones the
    network with its noise; the core then sees the network's linearization as the controller the
    samples came from (and as the KL reference). sample="controllers" rolls out the controllers."""
    from policysearch import local_lqr, tasks
    from policysearch.sampler import LinearGaussianPolicy, LockstepSampler

    seen = []  # (state.ctrl, reference) the core was handed
    real = local_lqr.update

    def recording(config, cost, state, *args, **kw):
        seen.append((state.ctrl, kw["reference"]))
        return real(config, cost, state, *args, **kw)

    monkeypatch.setattr(local_lqr, "update", recording)
    task = tasks.make("pointmass")
    sampler = LockstepSampler()
    cfg = mdgps.Config(policy=pol.PolicyConfig(steps=100), sample="policy")
    state = mdgps.init(cfg, task, jax.random.PRNGKey(0))
    assert isinstance(mdgps.policy(cfg, state, task), LinearGaussianPolicy)
    traj = sampler.sample(task, mdgps.policy(cfg, state, task), task.train_conditions, cfg.samples, jax.random.PRNGKey(1))
    s1, _ = mdgps.step(cfg, task, state, traj)
    net = mdgps.policy(cfg, s1, task)
    assert isinstance(net, guided.NetworkPolicy)
    x = np.asarray(traj.X[:, :, 3])  # [M, N, dX]
    noise = np.ones(x.shape[:-1] + (task.dU,))
    mean = np.asarray(pol.mean(cfg.policy, s1.policy, task.observation(jnp.asarray(x))))
    np.testing.assert_allclose(net(3, x, noise), mean + np.asarray(s1.policy.std), rtol=1e-6, atol=1e-9)
    traj2 = sampler.sample(task, net, task.train_conditions, cfg.samples, jax.random.PRNGKey(2))
    mdgps.step(cfg, task, s1, traj2)
    (ctrl1, ref1), (ctrl2, ref2) = seen
    np.testing.assert_array_equal(np.asarray(ctrl1.K), np.asarray(state.traj.ctrl.K))  # iteration 1: the controllers
    np.testing.assert_array_equal(np.asarray(ctrl2.K), np.asarray(ref2.K))  # iteration 2: the network's linearization
    off = mdgps.Config(policy=pol.PolicyConfig(steps=100), sample="controllers")
    assert isinstance(mdgps.policy(off, s1, task), LinearGaussianPolicy)


@pytest.mark.parametrize("step_rule", ["classic", "policy"])
def test_step_rules_anchor_the_adaptation_on_controllers_or_on_the_policy(step_rule, monkeypatch):
    """"classic": previous = J(p_prev, old model), actual = J(p, new model); "policy": the
    policy's linearizations pi_lin_old and pi_lin take the controllers' places. The step
    multiplier of iteration 2 is recomputed here by hand from fresh estimates (the core keeps
    previous and predicted from the iteration before)."""
    from policysearch import local_lqr, lqr, tasks
    from policysearch.sampler import LockstepSampler

    references = []  # the linearizations mdgps hands the core as the KL reference
    real = local_lqr.update

    def recording(*args, **kw):
        references.append(kw["reference"])
        return real(*args, **kw)

    monkeypatch.setattr(local_lqr, "update", recording)
    task = tasks.make("pointmass")
    cfg = mdgps.Config(policy=pol.PolicyConfig(steps=200), step_rule=step_rule, sample="controllers")
    sampler = LockstepSampler()
    state = mdgps.init(cfg, task, jax.random.PRNGKey(0))
    traj = sampler.sample(task, mdgps.policy(cfg, state, task), task.train_conditions, cfg.samples, jax.random.PRNGKey(1))
    s1, _ = mdgps.step(cfg, task, state, traj)
    traj2 = sampler.sample(task, mdgps.policy(cfg, s1, task), task.train_conditions, cfg.samples, jax.random.PRNGKey(2))
    s2, metrics = mdgps.step(cfg, task, s1, traj2)
    assert metrics["events"] == ""
    lin1, lin2 = references
    ts = s1.traj
    for m in range(len(task.train_conditions)):
        c = lambda tree: jax.tree.map(lambda a: a[m], tree)  # noqa: E731
        # The new local model as the core fits it: its dynamics and cost are stored as prev_* now.
        dyn, cost = c(s2.traj.prev_dyn), c(s2.traj.prev_cost)
        a_prev, a_cur = (c(lin1), c(lin2)) if step_rule == "policy" else (c(ts.prev_ctrl), c(ts.ctrl))
        previous = lqr.estimate_cost(a_prev, c(ts.prev_dyn), c(ts.prev_cost))
        predicted = lqr.estimate_cost(c(ts.ctrl), c(ts.prev_dyn), c(ts.prev_cost))
        actual = lqr.estimate_cost(a_cur, dyn, cost)
        expected = lqr.step_multiplier(ts.step_mult[m], previous, predicted, actual, cfg.traj.min_step_mult,
                                       cfg.traj.max_step_mult)
        assert float(s2.traj.step_mult[m]) == pytest.approx(float(expected), rel=1e-9)
        # The C-step's KL is measured against the policy's linearization.
        eps = cfg.traj.kl_step * float(s2.traj.step_mult[m]) * task.T
        kl = float(lqr.trajectory_kl(c(s2.traj.ctrl), c(lin2), dyn))
        assert abs(kl - eps) < 0.1 * eps or kl < eps


def test_flags_of_another_algorithm_are_refused(tmp_path):
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "-m", "policysearch.cli", "train", "--lqr.kl-step", "2", "--algo", "mdgps",
                        "--out", str(tmp_path / "x")], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert "option --lqr.kl-step belongs to --algo lqr, but the chosen algorithm is mdgps" in r.stderr
    assert not (tmp_path / "x").exists()
    r = subprocess.run([sys.executable, "-m", "policysearch.cli", "train", "--mdgps.traj.samples", "3", "--algo",
                        "mdgps", "--out", str(tmp_path / "y")], capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "unknown option --mdgps.traj.samples" in r.stderr  # samples is mdgps.samples only


def test_the_sample_buffer_keeps_the_last_iterations_newest_first_and_feeds_the_fit():
    """policy_buffer B: the fit sees this iteration's samples and the B - 1 before (an empty slot
    or an unusable condition weighs 0); with B = 1 it is this iteration's alone."""
    M, N, T, dX = 2, 3, 4, 5
    batches = [jnp.full((M, N, T, dX), float(i)) for i in range(4)]
    buf = guided.init_buffer(3, M, N, T, dX)
    ok = jnp.broadcast_to(jnp.array([True, False])[:, None, None], (M, N, T))
    X, use = guided.with_buffer(buf, batches[0], ok)
    assert X.shape == (M, 3 * N, T, dX) and use.shape == (M, 3 * N, T)
    np.testing.assert_array_equal(use[:, :, 0], [[True] * N + [False] * 2 * N, [False] * 3 * N])  # empty slots
    keep = np.ones((M, N, T), bool)
    keep[1, 2, 2:] = False  # one rollout of the last iteration pushed is usable up to its step 2 only
    for i, b in enumerate(batches):
        buf = guided.push_buffer(buf, b, jnp.asarray(keep) if i == 3 else jnp.ones((M, N, T), bool))
    np.testing.assert_array_equal(buf.X[:, 0, 0, 0, 0], [3.0, 2.0])  # newest first, the oldest dropped
    X, use = guided.with_buffer(buf, batches[0], jnp.ones((M, N, T), bool))
    np.testing.assert_array_equal(X[0, :, 0, 0], [0.0] * N + [3.0] * N + [2.0] * N)
    np.testing.assert_array_equal(use[1, N + 2], [True, True, False, False])  # the step mask kept
    assert int((~use).sum()) == 2
    # B = 1 holds nothing and the fit's input is this iteration's
    one = guided.init_buffer(1, M, N, T, dX)
    assert guided.push_buffer(one, batches[1], ok).X.shape[0] == 0
    X1, use1 = guided.with_buffer(one, batches[1], ok)
    np.testing.assert_array_equal(X1, batches[1])
    np.testing.assert_array_equal(use1, ok)
    with pytest.raises(ValueError, match=r"the sample buffer holds \[M, N, T, dX\] = \[2, 3, 4, 5\] per iteration"):
        guided.with_buffer(buf, jnp.zeros((M, N + 1, T, dX)), jnp.ones((M, N + 1, T), bool))


def test_a_fit_with_the_buffer_equals_the_fit_on_all_the_samples_together():
    """mdgps with policy_buffer 2: the second iteration's S-step is the fit on both iterations'
    samples toward the new controllers (the same network, to rounding)."""
    from policysearch import tasks
    from policysearch.sampler import LockstepSampler

    task = tasks.make("pointmass")
    cfg = mdgps.Config(policy=pol.PolicyConfig(steps=50), policy_buffer=2, sample="controllers")
    state = mdgps.init(cfg, task, jax.random.PRNGKey(0))
    sampler = LockstepSampler()
    first = sampler.sample(task, mdgps.policy(cfg, state, task), task.train_conditions, cfg.samples, jax.random.PRNGKey(1))
    state, _ = mdgps.step(cfg, task, state, first)
    np.testing.assert_array_equal(state.buffer.X[0], first.X)
    second = sampler.sample(task, mdgps.policy(cfg, state, task), task.train_conditions, cfg.samples, jax.random.PRNGKey(2))
    new, _ = mdgps.step(cfg, task, state, second)
    np.testing.assert_array_equal(new.buffer.X[0], second.X)
    # the same fit by hand: both iterations' samples, toward the new controllers
    _, _, k_fit, _ = jax.random.split(state.key, 4)
    X_all = jnp.concatenate([jnp.asarray(second.X), jnp.asarray(first.X)], axis=1)
    use = jnp.ones(X_all.shape[:2], bool)
    params, *_ = guided.fit_policy(cfg.policy, task.observation, state.policy, state.opt_state, new.traj.ctrl,
                                   X_all, use, k_fit)
    for a, b in zip(jax.tree.leaves(new.policy), jax.tree.leaves(params)):
        np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-9)
    with pytest.raises(ValueError, match=r"mdgps.policy_buffer=0 is out of range"):
        mdgps.Config(policy_buffer=0)


def test_uniform_weighting_weighs_every_point_alike_and_keeps_the_noise_from_the_precisions():
    """policy.weighting "uniform": the regression's P is the precisions' mean (tr P / dU) I.
    Where every P is already c I that is the precision weighting itself; elsewhere the fit
    differs, and the noise is the precision weighting's in both."""
    from policysearch.lingauss import from_covariance

    M, N, T, dX, dU = 1, 4, 3, 2, 2
    X = jax.random.normal(jax.random.PRNGKey(0), (M, N, T, dX))
    K = jnp.broadcast_to(jnp.array([[1.0, -0.5], [0.3, 0.8]]), (M, T, dU, dX))
    k = jnp.zeros((M, T, dU))
    use = jnp.ones((M,), bool)

    def fits(S):
        ctrl = jax.vmap(from_covariance)(K, k, jnp.broadcast_to(S, (M, T, dU, dU)))
        out = []
        for weighting in ("precision", "uniform"):
            cfg = pol.PolicyConfig(width=8, depth=1, steps=30, weighting=weighting)
            params = pol.init(cfg, dX, dU, jax.random.PRNGKey(1))
            out.append(guided.fit_policy(cfg, lambda x: x, params, pol.optimizer(cfg).init(params.net), ctrl, X, use,
                                         jax.random.PRNGKey(2))[0])
        return out

    same_p, same_u = fits(0.25 * jnp.eye(dU))
    for a, b in zip(jax.tree.leaves(same_p), jax.tree.leaves(same_u)):
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-12)
    aniso_p, aniso_u = fits(jnp.diag(jnp.array([1.0, 0.01])))
    assert not np.allclose(aniso_p.net.layers[-1].weight, aniso_u.net.layers[-1].weight)
    np.testing.assert_allclose(aniso_u.std, aniso_p.std, rtol=1e-12)
    np.testing.assert_allclose(aniso_u.std, [1.0, 0.1], rtol=1e-9)
    with pytest.raises(ValueError, match="policy.weighting='kl' is not valid"):
        pol.PolicyConfig(weighting="kl")


def test_steps_left_out_of_the_fit_do_not_change_it_and_the_policy_kl_skips_them():
    """fit_policy with use [M, N, T]: the values at the steps left out (a fallen walker's
    states, where the controller's label is meaningless) change nothing; policy_kl averages
    over the steps kept only, and a step with none kept has KL 0."""
    from policysearch.lingauss import from_covariance

    M, N, T, dX, dU = 2, 3, 4, 2, 2
    X = jax.random.normal(jax.random.PRNGKey(0), (M, N, T, dX))
    K = jnp.broadcast_to(jnp.array([[1.0, -0.5], [0.3, 0.8]]), (M, T, dU, dX))
    ctrl = jax.vmap(from_covariance)(K, jnp.zeros((M, T, dU)), jnp.broadcast_to(0.25 * jnp.eye(dU), (M, T, dU, dU)))
    use = np.ones((M, N, T), bool)
    use[0, 1, 2:] = False  # a rollout that "fell" at step 2
    use[1, :, 3] = False  # a step with no rollout kept
    wild = X.at[0, 1, 2:].set(1e6).at[1, :, 3].set(-1e6)
    cfg = pol.PolicyConfig(width=8, depth=1, steps=30)
    params = pol.init(cfg, dX, dU, jax.random.PRNGKey(1))
    fits = [guided.fit_policy(cfg, lambda x: x, params, pol.optimizer(cfg).init(params.net), ctrl, x, jnp.asarray(use),
                              jax.random.PRNGKey(2)) for x in (X, wild)]
    for a, b in zip(jax.tree.leaves(fits[0]), jax.tree.leaves(fits[1])):
        np.testing.assert_allclose(a, b, rtol=1e-12)
    fitted = fits[0][0]
    kl = guided.policy_kl(cfg, fitted, lambda x: x, ctrl, wild, jnp.asarray(use))
    assert np.all(np.isfinite(kl)) and float(kl[1, 3]) == 0.0
    kept = guided.policy_kl(cfg, fitted, lambda x: x, ctrl, X[:, [0, 2]])  # condition 0, step 3: rollouts 0 and 2
    np.testing.assert_allclose(kl[0, 3], kept[0, 3], rtol=1e-10)
    full = guided.policy_kl(cfg, fitted, lambda x: x, ctrl, X)
    np.testing.assert_allclose(kl[:, :2], full[:, :2], rtol=1e-10)  # nothing left out before step 2


def test_the_walker_leaves_a_rollout_that_fell_out_of_the_fit():
    """Task.fit_steps: all steps by default; the walker's leave out every step of a rollout that
    fell, and a task without the method (a user's duck-typed one) keeps every step."""
    from types import SimpleNamespace

    from policysearch.tasks import make

    walker = make("walker")
    X = np.repeat(walker.initial_state(walker.train_conditions[0])[None], 3 * walker.T, 0).reshape(3, walker.T, -1)
    X[1, 7:, 1] = 0.1  # the torso's height below the healthy range from step 7 on
    X[2, -1, 1] = 0.1  # at the last step only
    keep = walker.fit_steps(X)
    assert keep.shape == (3, walker.T)
    np.testing.assert_array_equal(keep.all(axis=1), [True, False, False])
    assert not keep[1:].any()
    both = guided.fit_steps(walker, X[None], jnp.array([True]))
    np.testing.assert_array_equal(both[0], keep)
    plain = guided.fit_steps(SimpleNamespace(), X[None], jnp.array([False]))
    assert plain.shape == (1, 3, walker.T) and not bool(plain.any())  # a diverged condition: none
    assert make("peg2d").fit_steps(np.zeros((3, 5, 1))).all()


def test_tail_averaging_returns_the_mean_of_the_last_iterates():
    """policy.average: 0 and one iterate's worth are both the last iterate; averaging the tail
    of a noisy fit (a large learning rate, small batches) lands nearer the optimum than its last
    iterate, and the Adam state is the last iterate's either way."""
    rng = np.random.default_rng(0)
    n, dO, dU = 400, 3, 2
    obs = jnp.asarray(rng.standard_normal((n, dO)))
    W = jnp.asarray(rng.standard_normal((dU, dO)))
    target = obs @ W.T + 0.3 * jnp.asarray(rng.standard_normal((n, dU)))
    prec = jnp.broadcast_to(jnp.eye(dU), (n, dU, dU))
    weight = jnp.ones(n)

    def fit(average, steps=200):
        cfg = pol.PolicyConfig(depth=0, steps=steps, batch_size=4, lr=0.05, average=average)
        params = pol.init(cfg, dO, dU, jax.random.PRNGKey(1))
        return pol.fit(cfg, params, pol.optimizer(cfg).init(params.net), obs, target, prec, weight,
                       jax.random.PRNGKey(2))

    last, one = fit(0.0), fit(1 / 200)
    for a, b in zip(jax.tree.leaves(last), jax.tree.leaves(one)):
        np.testing.assert_allclose(a, b, rtol=1e-14, atol=1e-15)  # a + 1 (x - a): x up to rounding
    tail = fit(0.5)
    for a, b in zip(jax.tree.leaves(last[1]), jax.tree.leaves(tail[1])):
        np.testing.assert_array_equal(a, b)  # Adam's state: the last iterate's
    assert float(tail[3]) < float(last[3])  # the loss after, over all points
    with pytest.raises(ValueError, match=r"policy.average=1.5 is out of range"):
        pol.PolicyConfig(average=1.5)


@pytest.mark.parametrize("name", ["mdgps", "gps"])
def test_an_iteration_with_nothing_to_fit_keeps_the_network_and_says_so(name):
    """Every rollout diverged (on the walker: every one fell): no fit, NaN losses, an event."""
    import importlib

    algo = importlib.import_module(f"policysearch.algos.{name}")
    task, cfg, state, traj = _after_one_iteration(algo)
    new, metrics = algo.step(cfg, task, state, traj._replace(diverged=np.ones_like(traj.diverged)))
    assert "policy:no_usable_samples" in metrics["events"]
    assert np.isnan(metrics["policy/loss_before"]) and np.isnan(metrics["policy/loss_after"])
    for a, b in zip(jax.tree.leaves(new.policy), jax.tree.leaves(state.policy)):
        np.testing.assert_array_equal(a, b)
