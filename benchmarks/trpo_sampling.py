"""Environment steps per second of trpo's sampling against the raw `mj_step` floor.

The floor is MuJoCo alone: `mj_step(model, data, nstep=frame_skip)` in a loop on one MjData,
no observation, no reward, no policy. The sampler rows are what `trpo` pays per iteration:
`n` Gymnasium environments in lockstep, one batched policy call per step, Gymnasium's own
step (observation, reward, termination), on 1 or more threads. Rollouts that terminate early
are reset (so every row runs the full step count). Prints a table; docs/benchmarks.md has
the figures of this machine.

    python benchmarks/trpo_sampling.py [--env Hopper-v5] [--steps 20000] [--envs 8]
"""

from __future__ import annotations

import argparse
import time

import jax
import mujoco
from rich.console import Console
from rich.table import Table

from policysearch import tasks
from policysearch.algos import trpo
from policysearch.config import SamplerConfig, TRPOConfig
from policysearch.sampler import make_sampler


def floor(env_id: str, steps: int) -> tuple[float, int]:
    """(steps per second of bare mj_step at the env's frame skip, frame skip)."""
    task = tasks.make(f"gym:{env_id}")
    env = task.make_env()
    model, data = env.model, env.data
    fs = int(env.frame_skip)
    mujoco.mj_resetData(model, data)
    data.ctrl[:] = 0.1
    t0 = time.perf_counter()
    for _ in range(steps):
        mujoco.mj_step(model, data, nstep=fs)
    return steps / (time.perf_counter() - t0), fs


def sampler_rate(env_id: str, steps: int, envs: int, threads: int) -> float:
    """Valid environment steps per second of trpo's collect (single path) on `envs` rollouts."""
    task = tasks.make(f"gym:{env_id}")
    config = TRPOConfig(samples=envs)
    state = trpo.init(config, task, jax.random.PRNGKey(0))
    sampler = make_sampler(SamplerConfig(threads=threads))
    trpo.collect(config, task, state, sampler, jax.random.PRNGKey(1))  # compile the policy, make the envs
    done, t0, k = 0, time.perf_counter(), 0
    while done < steps:
        batch = trpo.collect(config, task, state._replace(iteration=state.iteration + k), sampler,
                             jax.random.PRNGKey(2 + k))
        done += int(batch.trunks.valid.sum())
        k += 1
    return done / (time.perf_counter() - t0)


def measure(env_id: str = "Hopper-v5", steps: int = 20000, envs: int = 8) -> tuple[str, list[tuple[str, str, str]]]:
    """(title, rows of (what, steps/s, share of the floor))."""
    rate0, fs = floor(env_id, steps)
    rows = [("raw mj_step floor (one MjData, no policy)", f"{rate0:,.0f}", "100%")]
    for threads in (1, 2):
        r = sampler_rate(env_id, steps, envs, threads)
        rows.append((f"trpo collect: {envs} envs in lockstep, batched policy, {threads} thread(s)", f"{r:,.0f}",
                     f"{100 * r / rate0:.0f}%"))
    return f"{env_id}, frame_skip {fs}: environment steps per second (a fresh policy)", rows


def markdown_section() -> list[str]:
    """The measurement as a section of docs/benchmarks.md, with the issue's target."""
    title, rows = measure()
    share = int(rows[1][2].rstrip("%"))
    return [f"## trpo sampling: {title}", "",
            "`benchmarks/trpo_sampling.py`. Target: at least 60% of the floor at frame_skip 4 for Hopper: "
            f"**{'met' if share >= 60 else 'not met'}** ({share}% on 1 thread). Gymnasium's own Python `step` "
            "(observation, health check, reward) costs about as much as the physics, so the floor is out of "
            "reach while the sampler goes through it.", "",
            "| what | steps/s | of the floor |", "|---|---:|---:|"] + [f"| {a} | {b} | {c} |" for a, b, c in rows] + [""]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--env", default="Hopper-v5")
    p.add_argument("--steps", type=int, default=20000)
    p.add_argument("--envs", type=int, default=8)
    args = p.parse_args()
    title, rows = measure(args.env, args.steps, args.envs)
    table = Table(title=title)
    for col in ("what", "steps/s", "of the floor"):
        table.add_column(col, justify="right" if col != "what" else "left")
    for row in rows:
        table.add_row(*row)
    Console().print(table)


if __name__ == "__main__":
    main()
