"""Vine against single path on the task suite's swimmer, hopper and walker, at equal
environment steps (branch steps counted): a table, a figure and a GIF of each learned gait.

    python benchmarks/trpo_vine_vs_single.py [--steps 300000] [--seeds 0 1 2] [--write PATH]

Each run is `policysearch train --algo trpo` in runs/trpo-vs/ (finished runs are reused; a
run directory made with other settings is refused by name). The return is the task's
(minus its cost); the distance is the task's own metric with the policy's mean action.
"""

from __future__ import annotations

import argparse
import io
import statistics
from pathlib import Path

from rich.console import Console

from _page import emit, train_to_steps

from policysearch.config import RenderConfig, TRPOConfig
from policysearch.run import render

ROOT = Path(__file__).resolve().parent.parent
TASKS = ("swimmer", "hopper", "walker")
MIN_STEPS = 2000  # single path: steps per iteration, at least (whole episodes)


def variant(name: str, task_T: int) -> TRPOConfig:
    """The config of a variant."""
    if name == "single":  # whole episodes (the task suite's metrics need the full horizon), one round
        return TRPOConfig(samples=-(-MIN_STEPS // task_T))
    return TRPOConfig(rollouts="vine")


def run(runs: Path, task: str, name: str, seed: int, steps: int, console: Console) -> list[dict]:
    """One run to at least `steps` environment steps (branches included): iterations are added
    (the run resumes), sized by the latest iteration's steps, until it has them."""
    from policysearch import tasks

    cfg = variant(name, tasks.make(task).T)
    rows = train_to_steps(task, cfg, seed, runs / f"{task}-{name}-s{seed}", steps)
    console.print(f"{task} {name} seed {seed}: {len(rows)} iterations, {rows[-1]['env_steps']} steps")
    return rows


def last(rows: list[dict], column: str) -> float:
    values = [float(r[column]) for r in rows if r.get(column) not in (None, "")]
    return values[-1] if values else float("nan")


def section(runs: Path, tasks: list[str], seeds: list[int], steps: int, console: Console,
            img: Path | None = None) -> list[str]:
    """The markdown table of the runs (made or reused); with img, also the figure and a GIF of
    each task's learned gait there (linked as img/NAME)."""
    results = {(t, v, s): run(runs, t, v, s, steps, console) for t in tasks for v in ("single", "vine") for s in seeds}
    lines = [f"`python benchmarks/trpo_vine_vs_single.py --steps {steps} --seeds {' '.join(map(str, seeds))}`. "
             "Equal environment steps per run, branch steps counted (vine: "
             f"{TRPOConfig().vine_states} states x {TRPOConfig().vine_actions} actions x "
             f"{TRPOConfig().vine_horizon}-step branches per iteration; single path: {MIN_STEPS} steps per "
             "iteration); median and range over seeds. Return: minus the task's cost, of the sampled trajectories "
             "in the last iteration; metric: the task's own (distance travelled; nan on the walker where it "
             "fell) with the policy's mean action at the last evaluation.", "",
             "| task | rollouts | env steps | return | mean-action metric |", "|---|---|---:|---|---|"]
    rng = lambda v: f"{statistics.median(v):.4g} ({min(v):.4g} to {max(v):.4g})"  # noqa: E731
    for t in tasks:
        for v in ("single", "vine"):
            rs = [results[t, v, s] for s in seeds]
            steps_done = statistics.median(int(r[-1]["env_steps"]) for r in rs)
            lines.append(f"| {t} | {v} | {steps_done:,.0f} | {rng([last(r, 'return_mean') for r in rs])} | "
                         f"{rng([last(r, 'policy/train_metric') for r in rs])} |")
    lines.append("")
    if img is None:
        return lines
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    img.mkdir(parents=True, exist_ok=True)
    fig, axes = plt.subplots(1, len(tasks), figsize=(5 * len(tasks), 3.6), constrained_layout=True, squeeze=False)
    for ax, t in zip(axes[0], tasks):
        for v, colour in (("single", "tab:blue"), ("vine", "tab:orange")):
            for s in seeds:
                rows = results[t, v, s]
                ax.plot([int(r["env_steps"]) for r in rows], [float(r["return_mean"]) for r in rows], color=colour,
                        alpha=0.8, label=v if s == seeds[0] else None)
        ax.set_title(t)
        ax.set_xlabel("environment steps (branches included)")
        ax.set_ylabel("return (minus the cost)")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
    fig.savefig(img / "trpo-vine-vs-single.png", dpi=110)
    plt.close(fig)
    lines += ["![vine against single path, every seed](img/trpo-vine-vs-single.png)", ""]
    for t in tasks:
        for v in ("single", "vine"):
            best = max(seeds, key=lambda s: last(results[t, v, s], "return_mean"))
            gif = img / f"trpo-{t}-{v}.gif"
            render(RenderConfig(out=gif, run=runs / f"{t}-{v}-s{best}", width=96, height=72),
                   console=Console(file=io.StringIO()))
            lines.append(f"![{t} {v}](img/{gif.name}) {t}, {v}, seed {best} (the best return), the mean action.")
    return lines + [""]


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=300_000, help="environment steps per run, branches included")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--tasks", nargs="+", default=list(TASKS), choices=list(TASKS))
    p.add_argument("--runs", type=Path, default=ROOT / "runs" / "trpo-vs")
    p.add_argument("--write", metavar="PATH", help="write the markdown page and its figure and GIFs")
    args = p.parse_args(argv)
    console = Console()
    img = Path(args.write).parent / "img" if args.write else None
    lines = ["# TRPO: vine against single path on the task suite", ""]
    lines += section(args.runs, args.tasks, args.seeds, args.steps, console, img)
    emit(lines, args.write, console)


if __name__ == "__main__":
    main()
