"""One iLQR iteration on the humanoid (humanoid-run, T = 100 control steps), its parts timed,
with the derivatives computed on 1 thread and split over the machine's cores by time step.

Parts: the derivatives (`Plant.linearize`: MuJoCo's chained finite differences of every
step and the Jacobian of the task's state), the cost expansion (JAX), the backward pass and
the line search (rollouts in the model); then one whole `ilqr.iterate`. From a rollout of
zero actions, every part repeated `--repeats` times (the median; the first call of each
compiles or warms up and is left out).

    python benchmarks/ilqr_timing.py [--T 100] [--repeats 5] [--write docs/benchmarks.md]

Run it alone on the machine: other work running beside it inflates the times. With --write it
replaces the "## iLQR: one iteration on the humanoid" section of that file.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.table import Table

from _page import replace_section

from policysearch import ilqr, tasks

HEADING = "## iLQR: one iteration on the humanoid"


def timed(fn, repeats: int) -> tuple[float, object]:
    out = fn()  # warm-up: compilation, caches
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), out


def measure(T: int, threads: int, repeats: int, centred: bool) -> dict:
    task = tasks.make("humanoid-run", [f"T={T}"])
    plant = ilqr.Plant(task, task.train_conditions[0], ilqr.Config(threads=threads, centred=centred))
    traj = plant.rollout(np.zeros((T, task.dU)))
    row = {"threads": threads}
    row["derivatives"], (A, B, G) = timed(lambda: plant.linearize(traj), repeats)
    row["expansion"], terms = timed(lambda: ilqr.cost_expansion(plant, traj, G), repeats)
    row["backward"], gains = timed(lambda: ilqr.backward(A, B, *terms, 1.0), repeats)
    row["rollout"], _ = timed(lambda: plant.rollout(traj.V, ref=traj, gains=gains, alpha=1.0), repeats)
    row["iteration"], step = timed(lambda: ilqr.iterate(plant, traj, ilqr.Schedule(1.0)), repeats)
    row["line_search_rollouts"] = step.model_steps // T
    return row


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--T", type=int, default=100)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--forward", action="store_true", help="forward differences (default: centred)")
    p.add_argument("--write", metavar="PATH")
    args = p.parse_args(argv)
    cores = os.cpu_count() or 1
    rows = [measure(args.T, n, args.repeats, not args.forward) for n in sorted({1, cores})]
    table = Table(title=f"one iLQR iteration, humanoid-run, T={args.T} (seconds, median of {args.repeats})")
    cols = ("threads", "derivatives", "expansion", "backward", "rollout", "iteration", "line_search_rollouts")
    for c in cols:
        table.add_column(c, justify="right")
    for r in rows:
        table.add_row(*(f"{r[c]:.3f}" if isinstance(r[c], float) else str(r[c]) for c in cols))
    console = Console()
    console.print(table)
    speedup = rows[0]["derivatives"] / rows[-1]["derivatives"]
    task = tasks.make("humanoid-run", [f"T={args.T}"])
    model = task.model(task.train_conditions[0])
    nS = 2 * model.nv + model.na
    lines = [HEADING, "",
             f"`python benchmarks/ilqr_timing.py --T {args.T} --write docs/benchmarks.md`: `policysearch.ilqr` on "
             f"humanoid-run-v0 (nS = {nS} tangent states, dU = {task.dU}, frame_skip {task.frame_skip}, so each "
             f"control step chains {task.frame_skip} `mjd_transitionFD` calls, "
             f"{'forward' if args.forward else 'centred'} differences), from a rollout of zero actions; seconds, "
             f"the median of {args.repeats} after a warm-up. `iteration` is one whole `ilqr.iterate` (derivatives, "
             "expansion, backward pass, line search; the humanoid falls under zero actions, so the line search "
             f"tries several steps: `line_search_rollouts`). The derivatives dominate: every physics step takes "
             f"2 (nS + dU) + 1 = {2 * (nS + task.dU) + 1} evaluations of MuJoCo's dynamics, each with the contact "
             f"solver (the fallen humanoid touches the ground at many points). On {cores} cores the derivatives, "
             f"split over the threads by time step, ran {speedup:.2f}x as fast as on one.", "",
             "| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(f"{r[c]:.3f}" if isinstance(r[c], float) else str(r[c]) for c in cols) + " |"
              for r in rows]
    if args.write:
        replace_section(Path(args.write), lines, HEADING)
        console.print(f"wrote its section of {args.write}")


if __name__ == "__main__":
    main()
