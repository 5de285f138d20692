"""`trpo` end to end: vine branches, learning on InvertedPendulum, resume, eval, bad input."""

import dataclasses

import jax
import numpy as np
import pytest

from policysearch import tasks
from policysearch.algos import trpo
from policysearch.config import EvalConfig, RenderConfig, TRPOConfig
from policysearch.run import TrainConfig, evaluate, metric_columns_equal, read_metrics, render, train
from policysearch.sampler import LockstepSampler, unit_noise
from policysearch.tasks.gym_adapter import GymTask

PENDULUM = "gym:InvertedPendulum-v5"
VINE = dict(rollouts="vine", samples=4, vine_states=128, vine_actions=2, vine_horizon=10)


@pytest.mark.parametrize("name", [PENDULUM, "swimmer"])
def test_a_branch_with_the_trunks_action_and_noise_reproduces_the_trunk(name):
    """The vine's branch from a saved state, given the trunk's action there and the trunk's
    noise after it, retraces the trunk exactly."""
    task = tasks.make(name)
    config = TRPOConfig(**VINE, init_log_std=-3.0)  # small noise: the pendulum stays up for a while
    state = trpo.init(config, task, jax.random.PRNGKey(0))
    net = trpo.policy(config, state, task)
    conds = task.train_conditions[:1]
    T, H, t = task.T, 8, 3
    # two identical trunks, so that the network sees batches of the branches' shape (XLA's
    # results may differ in the last bit between batch shapes)
    noise = np.repeat(unit_noise(jax.random.PRNGKey(1), (1, 1, T, task.dU)), 2, axis=1)
    trunk = LockstepSampler().sample(task, net, conds, 2, None, record=True, noise=noise)
    assert trunk.valid[0, 0, : t + H].all(), "the trunk must run past the branch"
    branch = LockstepSampler().sample(task, trpo._Branch(net, trunk.U[:, :, t]), conds, 2, None,
                                      start=trunk.physics[:, :, t], horizon=H, noise=noise[:, :, t:t + H])
    for k in range(2):
        np.testing.assert_array_equal(branch.X[0, k], trunk.X[0, 0, t:t + H])
        np.testing.assert_array_equal(branch.U[0, k], trunk.U[0, 0, t:t + H])


def test_vine_batch_shares_noise_across_a_states_branches_and_counts_branch_steps():
    task = tasks.make(PENDULUM)
    config = TRPOConfig(**{**VINE, "vine_states": 6, "vine_actions": 3, "vine_horizon": 5})
    state = trpo.init(config, task, jax.random.PRNGKey(0))
    batch = trpo.collect(config, task, state, LockstepSampler(), jax.random.PRNGKey(3))
    assert batch.actions.shape == (6, 3, task.dU) and batch.q.shape == (6, 3)
    assert batch.obs.shape == (6, task.dO) and batch.end_obs.shape == (6, 3, task.dO)
    assert 0 < batch.branch_steps <= 6 * 3 * 5
    # distinct first actions per state (drawn from the policy), and every Q finite here
    assert np.all(np.abs(np.diff(batch.actions[..., 0], axis=1)) > 0)
    assert np.all(np.isfinite(batch.q))
    new, metrics = trpo.step(config, task, state, batch)
    assert metrics["branch_steps"] == batch.branch_steps
    assert int(new.env_steps) == int(batch.trunks.valid.sum()) + batch.branch_steps
    assert 0 <= metrics["kl"] <= config.max_kl


def _run(tmp_path, name, iterations, **overrides):
    cfg = TrainConfig(task=PENDULUM, algo="trpo", iterations=iterations, seed=0, out=tmp_path / name,
                      algo_config=TRPOConfig(**overrides))
    train(cfg)
    return cfg, read_metrics(cfg.out / "metrics.csv")


def test_single_path_balances_the_pendulum_within_50k_steps(tmp_path):
    """Issue 10's target for single path (measured: 1000 at 32.7k steps, iteration 34)."""
    _, rows = _run(tmp_path, "single", 40)
    hit = [r for r in rows if float(r["return_mean"]) >= 900]
    assert hit, [r["return_mean"] for r in rows]
    assert int(hit[0]["env_steps"]) <= 50_000
    assert all(float(r["kl"]) <= 0.01 + 1e-12 for r in rows)
    assert all(r["line_search_ok"] in ("1", "1.0") for r in rows[:5])


@pytest.mark.slow
def test_vine_balances_the_pendulum_within_100k_steps_including_branches(tmp_path):
    """Issue 10's target for the vine, branches counted. With the default bound (0.01) it took
    73k and 110k steps on two seedings; with 0.02, 65k-68k on three seeds (docs/design.md)."""
    _, rows = _run(tmp_path, "vine", 40, **VINE, max_kl=0.02)
    hit = [r for r in rows if float(r["return_mean"]) >= 900]
    assert hit, [r["return_mean"] for r in rows]
    assert int(hit[0]["env_steps"]) <= 100_000
    assert all(int(r["branch_steps"]) > 0 for r in rows)


def test_resume_continues_exactly_and_eval_reproduces_the_mean_action(tmp_path):
    cfg, straight = _run(tmp_path, "a", 3, samples=2, vf_epochs=2, eval_every=1)
    _run(tmp_path, "b", 2, samples=2, vf_epochs=2, eval_every=1)
    resumed_cfg = TrainConfig(task=PENDULUM, algo="trpo", iterations=3, seed=0, out=tmp_path / "b",
                              algo_config=TRPOConfig(samples=2, vf_epochs=2, eval_every=1))
    train(resumed_cfg)
    assert metric_columns_equal(read_metrics(resumed_cfg.out / "metrics.csv"), straight)
    result = evaluate(EvalConfig(run=cfg.out, conditions="train", episodes=1))
    assert result["policy"] == "network"
    assert result["train_metric"] == pytest.approx(float(straight[-1]["policy/train_metric"]))
    # render follows the Gymnasium body with its own camera
    gif = render(RenderConfig(out=tmp_path / "p.gif", run=cfg.out, width=64, height=48))
    assert gif.stat().st_size > 0


def test_a_nonfinite_batch_skips_the_update_and_keeps_the_last_good_parameters():
    task = tasks.make(PENDULUM)
    config = TRPOConfig(samples=2, vf_epochs=1)
    state = trpo.init(config, task, jax.random.PRNGKey(0))
    batch = trpo.collect(config, task, state, LockstepSampler(), jax.random.PRNGKey(1))
    rewards = batch.trunks.rewards.copy()
    rewards[0, 0, 1] = np.nan
    new, metrics = trpo.step(config, task, state, batch._replace(trunks=batch.trunks._replace(rewards=rewards)))
    assert "trpo:nonfinite_step" in metrics["events"] and "trpo:nonfinite_value_fit" in metrics["events"]
    assert metrics["line_search_ok"] == 0.0
    obs = np.asarray(batch.trunks.X[0, 0, :5])
    old = trpo.policy(config, state, task).mean(obs)
    np.testing.assert_allclose(trpo.policy(config, new, task).mean(obs), old, atol=1e-9)
    assert int(new.iteration) == 1
    assert np.isfinite(float(new.ret_var)) and float(new.ret_var) > 0  # the NaN did not reach the reward scale


def test_a_vine_longer_than_the_horizon_is_refused_in_one_line(tmp_path):
    task = tasks.make("reacher2d")
    bad = TRPOConfig(rollouts="vine", vine_horizon=task.T)
    with pytest.raises(ValueError, match=r"trpo.vine_horizon=.*horizon.*must be <= "):
        trpo.init(bad, task, jax.random.PRNGKey(0))
    # the run names the horizon, not the memory a 100,000-step branch would need, and writes nothing
    huge = TrainConfig(task="hopper", algo="trpo", algo_config=TRPOConfig(rollouts="vine", vine_horizon=100_000),
                       out=tmp_path / "run")
    with pytest.raises(ValueError, match=r"^trpo.vine_horizon=100000 needs more steps than hopper-v0's horizon"):
        train(huge)
    assert not (tmp_path / "run").exists()
    with pytest.raises(ValueError, match="trpo.rollouts='tree' is not valid; allowed: single, vine"):
        TRPOConfig(rollouts="tree")
    with pytest.raises(ValueError, match="trpo.vine_actions"):
        dataclasses.replace(TRPOConfig(), vine_actions=1)


def test_a_column_measured_every_few_iterations_is_plotted_through_its_points(tmp_path):
    from policysearch.algos import Curve
    from policysearch.plotting import _figure

    rows = [{"env_steps": str(100 * i), "return_mean": str(i), **({"policy/train_metric": str(2 * i)} if i % 3 == 0
                                                                   else {})} for i in range(1, 10)]
    curves = [Curve("return_mean", "r", "a"), Curve("policy/train_metric", "m", "b")]
    png = _figure(rows, "t", curves, "env_steps", "steps")
    assert png is not None and png[:4] == b"\x89PNG"
    config = TRPOConfig(eval_every=3)
    state = trpo.init(config, tasks.make(PENDULUM), jax.random.PRNGKey(0))
    sampler = LockstepSampler()
    task = tasks.make(PENDULUM)
    assert trpo.evaluate(config, task, state._replace(iteration=state.iteration + 2), sampler) == {}
    assert "policy/train_metric" in trpo.evaluate(config, task, state._replace(iteration=state.iteration + 3), sampler)
    assert "policy/test_metric" in trpo.evaluate(config, task, state._replace(iteration=state.iteration + 1), sampler)


def test_a_rowwise_policy_sees_only_the_running_rows_and_samples_the_same():
    """trpo's NumPy network is called on the running rows only (`rowwise`); the rollouts are
    those of the same network called on every row."""
    task = GymTask("Hopper-v5", T=120)
    config = trpo.Config(samples=6)
    state = trpo.init(config, task, jax.random.PRNGKey(0))
    net = trpo.policy(config, state, task)
    assert net.rowwise
    calls = []

    class Everything:  # the same network, without rowwise: every row every step
        def __call__(self, t, x, noise):
            calls.append(x.shape)
            return net(t, x, noise)

    conds = [task.condition(s) for s in range(6)]
    a = LockstepSampler().sample(task, net, conds, 1, jax.random.PRNGKey(3))
    b = LockstepSampler().sample(task, Everything(), conds, 1, jax.random.PRNGKey(3))
    assert a.done.any() and (a.lengths < task.T).any()  # some rollouts stopped early
    assert all(shape == (6, 1, task.dO) for shape in calls)
    np.testing.assert_allclose(a.X, b.X, rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(a.valid, b.valid)
    np.testing.assert_allclose(a.rewards, b.rewards, rtol=1e-12, atol=1e-12)


def test_a_step_budget_cuts_the_running_rollouts_at_exactly_that_many_steps():
    """The sampler's budget: the rollouts are the unbudgeted ones up to the cut, the cut ones
    are neither done nor diverged, and `final` is the observation their last action reached."""
    task = tasks.make("gym:Hopper-v5")
    conds = [task.condition(j) for j in range(4)]
    shaky = lambda t, x, noise: 0.5 * noise  # noqa: E731  (hoppers that fall at different times)
    noise = unit_noise(jax.random.PRNGKey(0), (4, 1, task.T, task.dU))
    full = LockstepSampler().sample(task, shaky, conds, 1, None, noise=noise)
    lengths = full.valid.sum(-1)[:, 0]
    budget = int(lengths.sum()) - int(lengths.max()) // 2  # runs out before the longest episode ends
    cut = LockstepSampler().sample(task, shaky, conds, 1, None, noise=noise, budget=budget)
    assert int(cut.valid.sum()) == budget
    v = cut.valid
    assert np.all(full.valid[v])  # a prefix of every rollout
    np.testing.assert_array_equal(cut.X[v], full.X[v])
    np.testing.assert_array_equal(cut.U[v], full.U[v])
    np.testing.assert_array_equal(cut.rewards[v], full.rewards[v])
    was_cut = cut.valid.sum(-1)[:, 0] < lengths
    assert was_cut.any() and not cut.done[was_cut, 0].any() and not cut.diverged.any()
    np.testing.assert_array_equal(cut.done[~was_cut], full.done[~was_cut])
    for m in np.flatnonzero(was_cut):
        np.testing.assert_array_equal(cut.final[m, 0], full.X[m, 0, cut.valid[m, 0].sum()])
    with pytest.raises(ValueError, match="budget must be a positive number of steps"):
        LockstepSampler().sample(task, shaky, conds, 1, None, noise=noise, budget=0)


def test_iteration_steps_gives_exactly_that_many_steps_and_reports_whole_episodes_only():
    task = tasks.make(PENDULUM)
    config = TRPOConfig(samples=2, iteration_steps=300, vf_epochs=1, init_log_std=-3.0)
    state = trpo.init(config, task, jax.random.PRNGKey(0))
    batch = trpo.collect(config, task, state, LockstepSampler(), jax.random.PRNGKey(1))
    assert int(batch.trunks.valid.sum()) == 300
    new, metrics = trpo.step(config, task, state, batch)
    assert metrics["env_steps_iteration"] == 300 and int(new.env_steps) == 300
    whole = batch.trunks.done[:, 0]
    assert whole.any() and not whole.all()  # the round ends with rollouts cut, not terminated
    assert metrics["episode_length"] == pytest.approx(batch.trunks.valid[whole, 0].sum(-1).mean())


def test_the_update_does_not_depend_on_the_scale_of_the_rewards():
    """With normalize_reward the value function learns returns divided by their running std:
    rewards 100 times larger give the same policy and value function (to rounding)."""
    task = tasks.make(PENDULUM)
    config = TRPOConfig(samples=4, vf_epochs=2)
    state = trpo.init(config, task, jax.random.PRNGKey(0))
    batch = trpo.collect(config, task, state, LockstepSampler(), jax.random.PRNGKey(1))
    a, _ = trpo.step(config, task, state, batch)
    big = batch._replace(trunks=batch.trunks._replace(rewards=100.0 * batch.trunks.rewards))
    b, _ = trpo.step(config, task, state, big)
    for x, y in zip(jax.tree.leaves((a.policy, a.value)), jax.tree.leaves((b.policy, b.value))):
        np.testing.assert_allclose(x, y, rtol=1e-6, atol=1e-8)
    assert float(b.ret_var) == pytest.approx(1e4 * float(a.ret_var))
    R = trpo.discounted_sums(np.array([[1.0, 2.0, 3.0]]), 0.5)
    np.testing.assert_allclose(R, [[1.0, 2.5, 4.25]])


def test_orthogonal_initialization_is_orthogonal_with_the_gains_and_zero_biases():
    from policysearch import tasks
    from policysearch.algos import trpo as algo
    from policysearch.config import TRPOConfig

    task = tasks.make("gym:InvertedPendulum-v5")
    cfg = TRPOConfig(init_weights="orthogonal", init_out_scale=0.01)
    state = algo.init(cfg, task, jax.random.PRNGKey(0))
    for net, out_gain in ((state.policy.net, 0.01), (state.value.net, 1.0)):
        for i, layer in enumerate(net.layers):
            W = np.asarray(layer.weight)
            gain = out_gain if i == len(net.layers) - 1 else np.sqrt(2.0)
            G = W @ W.T if W.shape[0] <= W.shape[1] else W.T @ W  # the smaller Gram matrix is gain^2 I
            np.testing.assert_allclose(G, gain**2 * np.eye(len(G)), atol=1e-12)
            assert not np.any(np.asarray(layer.bias))
    default = algo.init(TRPOConfig(), task, jax.random.PRNGKey(0))
    assert not np.allclose(np.asarray(default.policy.net.layers[0].weight), np.asarray(state.policy.net.layers[0].weight))
