"""Environment steps per second of trpo's sampling against the raw `mj_step` floor.

The sampler rows are what `trpo` pays per iteration, with benchmarks/trpo_mujoco.py's
settings: 2048 steps an iteration in rounds of Gymnasium environments in lockstep (2 first, then
as many as the episode length so far asks for, the last rollouts cut at the 2048th step), one
batched policy call per step, the physics, then the observations, rewards and
terminations (by Gymnasium's own `step`, or by the batched kernel of
`policysearch.tasks.gym_vector`), on 1 or more threads. Rollouts that terminate early end
(a fresh policy's hopper falls within a few dozen steps), as in training.

The floor is MuJoCo alone on one MjData: `mj_step(model, data, nstep=frame_skip)` in a loop,
no observation, no reward, no policy, measured two ways: (a) replaying the very transitions
the sampler made (each saved state and its action, only the mj_step timed), and (b) one
rollout stepped from the reset state with a constant control. The share is against the
faster of the two. Prints a table; docs/benchmarks.md has the figures of this machine.

    python benchmarks/trpo_sampling.py [--env Hopper-v5] [--steps 20000] [--envs 2]
    python benchmarks/trpo_sampling.py --write docs/benchmarks.md   # refresh that section only
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import jax
import mujoco
import numpy as np
from rich.console import Console
from rich.table import Table

from _page import replace_section

from policysearch import tasks
from policysearch.algos import trpo
from policysearch.config import SamplerConfig, TRPOConfig
from policysearch.sampler import RECORD_SPEC, make_sampler


MIN_STEPS = 2048  # per iteration, as benchmarks/trpo_mujoco.py trains


def loop_floor(task, steps: int) -> float:
    """Steps per second of bare mj_step at the env's frame skip from the reset state."""
    env = task.make_env()
    model, data = env.model, env.data
    mujoco.mj_resetData(model, data)
    data.ctrl[:] = 0.1
    t0 = time.perf_counter()
    for _ in range(steps):
        mujoco.mj_step(model, data, nstep=env.frame_skip)
    return steps / (time.perf_counter() - t0)


def replay_floor(task, batch) -> float:
    """Steps per second of bare mj_step on the sampler's own transitions (saved state, action)."""
    env = task.make_env()
    model, data = env.model, env.data
    traj = batch.trunks
    rows, steps = np.nonzero(traj.valid[:, 0])
    spent = 0.0
    for r, k in zip(rows, steps):
        mujoco.mj_setState(model, data, traj.physics[r, 0, k], RECORD_SPEC)
        data.ctrl[:] = traj.U[r, 0, k]
        t0 = time.perf_counter()
        mujoco.mj_step(model, data, nstep=env.frame_skip)
        spent += time.perf_counter() - t0
    return rows.size / spent


def sampler_rate(task, steps: int, envs: int, threads: int, kernel) -> float:
    """Valid environment steps per second of trpo's collect (single path) on `envs` rollouts,
    stepped by the batched kernel (None: by Gymnasium's step)."""
    task.__dict__["kernel"] = kernel
    config = TRPOConfig(samples=envs, iteration_steps=MIN_STEPS)
    state = trpo.init(config, task, jax.random.PRNGKey(0))
    sampler = make_sampler(SamplerConfig(threads=threads))
    trpo.collect(config, task, state, sampler, jax.random.PRNGKey(1))  # make the envs
    done, t0, k = 0, time.perf_counter(), 0
    while done < steps:
        batch = trpo.collect(config, task, state._replace(iteration=state.iteration + k), sampler,
                             jax.random.PRNGKey(2 + k))
        done += int(batch.trunks.valid.sum())
        k += 1
    return done / (time.perf_counter() - t0)


ROUNDS = 3  # the machine's speed drifts: each round measures the floors and every row back to back


def measure(env_id: str = "Hopper-v5", steps: int = 20000, envs: int = 2,
            rounds: int = ROUNDS) -> tuple[str, list[tuple[str, str, str]], int]:
    """(title, rows of (what, median steps/s, median share of its round's floor), the best
    1-thread share in %). Each round measures both floors and then every sampler row; a row's
    share is against the faster floor of its own round."""
    task = tasks.make(f"gym:{env_id}")
    fs = int(task.env.frame_skip)
    config = TRPOConfig(samples=envs, iteration_steps=MIN_STEPS)
    state = trpo.init(config, task, jax.random.PRNGKey(0))
    trunks = trpo._trajectories(config, task, state, make_sampler(SamplerConfig()), jax.random.PRNGKey(1), True)[0]
    kernel = task.kernel
    variants = [(f"trpo collect, {label}: rounds from {envs} envs in lockstep, batched policy, {threads} thread(s)", use, threads)
                for label, use, threads in (("Gymnasium's step", False, 1), ("batched kernel", True, 1),
                                            ("batched kernel", True, 2)) if not (use and kernel is None)]
    names = ["floor (a): mj_step replaying the sampler's transitions",
             "floor (b): mj_step looping from the reset state"] + [v[0] for v in variants]
    rates: dict[str, list[float]] = {n: [] for n in names}
    shares: dict[str, list[float]] = {n: [] for n in names}
    for _ in range(rounds):
        got = [replay_floor(task, trpo.Batch(trunks, ())), loop_floor(task, steps)]
        got += [sampler_rate(task, steps, envs, threads, kernel if use else None) for _, use, threads in variants]
        floor = max(got[:2])
        for name, rate in zip(names, got):
            rates[name].append(rate)
            shares[name].append(100 * rate / floor)
    med = lambda v: float(np.median(v))  # noqa: E731
    rows = [(n, f"{med(rates[n]):,.0f}", f"{med(shares[n]):.0f}% ({min(shares[n]):.0f}-{max(shares[n]):.0f}%)")
            for n in names]
    best = max(round(med(shares[v[0]])) for v in variants if v[2] == 1)
    return (f"{env_id}, frame_skip {fs}: environment steps per second (a fresh policy; median of {rounds} rounds)",
            rows, best)


def markdown_section() -> list[str]:
    """The measurement as a section of docs/benchmarks.md, with the issue's target."""
    title, rows, share = measure()
    return [f"## trpo sampling: {title}", "",
            "`benchmarks/trpo_sampling.py`. Target: at least 60% of the floor at frame_skip 4 for Hopper: "
            f"**{'met' if share >= 60 else 'not met'}** ({share}% on 1 thread, the median over rounds). The floor is "
            "MuJoCo alone on one MjData, measured on the sampler's own transitions and from the reset state; a "
            "row's share is against the faster floor of the same round (this machine's speed drifts by a third "
            "between minutes, so each round measures everything back to back; the range is over rounds). The batched kernel (`policysearch.tasks.gym_vector`) computes the observations, rewards and "
            "terminations of all rollouts in one NumPy expression, equal to Gymnasium's step bit for bit; the "
            "policy is evaluated in NumPy (`policy.host_mean`). With 2 threads the rounds of many trajectories "
            "step their physics in two chunks at once (mj_step releases the GIL).", "",
            "| what | steps/s | of the floor (range) |", "|---|---:|---:|"] + [f"| {a} | {b} | {c} |" for a, b, c in rows] + [""]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--env", default="Hopper-v5")
    p.add_argument("--steps", type=int, default=20000)
    p.add_argument("--envs", type=int, default=2, help="trajectories in the first round (trpo.samples)")
    p.add_argument("--write", metavar="PATH", help="replace the 'trpo sampling' section of this markdown file "
                   "(docs/benchmarks.md; Hopper-v5 and the defaults)")
    args = p.parse_args()
    if args.write:
        replace_section(Path(args.write), markdown_section(), "## trpo sampling")
        print(f"wrote its section of {args.write}")
        return
    title, rows, _ = measure(args.env, args.steps, args.envs)
    table = Table(title=title)
    for col in ("what", "steps/s", "of the floor"):
        table.add_column(col, justify="right" if col != "what" else "left")
    for row in rows:
        table.add_row(*row)
    Console().print(table)


if __name__ == "__main__":
    main()
