"""How far the swimmer can go in its horizon: a sweep of open-loop travelling-wave gaits.

u_1(t) = sin(w t), u_2(t) = sin(w t + phi), at full command amplitude, over a grid of
frequencies w and phase lags phi, on the unperturbed training condition. The best of them
is a reference for what the learned controllers reach (docs/design.md, "The swimmer's
distance"). Prints a table: per horizon, the best gaits and their distance and speed.

    python benchmarks/swimmer_gaits.py [--horizons 100 200]
"""

from __future__ import annotations

import argparse
import itertools

import numpy as np
from rich.console import Console
from rich.table import Table

from policysearch import tasks
from policysearch.sampler import LockstepSampler

FREQUENCIES = (1.5, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 10.0, 12.0)  # rad/s
PHASES = tuple(np.pi * f for f in (-2 / 3, -1 / 2, -2 / 5, -1 / 3, -1 / 4, 1 / 4, 1 / 3, 1 / 2, 2 / 3))


def gait_distance(task, w: float, phi: float) -> float:
    """Forward travel of one noise-free rollout of the gait (w, phi)."""
    dt = task.dt

    def policy(t, x, noise):
        u = np.array([np.sin(w * t * dt), np.sin(w * t * dt + phi)])
        return np.broadcast_to(u, x.shape[:-1] + (task.dU,)).copy()

    conds = task.train_conditions[:1]
    X = LockstepSampler().sample(task, policy, conds, 1, None, noise=np.zeros((1, 1, task.T, task.dU))).X
    return float(task.distance(X[0])[0])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--horizons", type=int, nargs="+", default=[100, 200], help="swimmer T (control steps)")
    parser.add_argument("--top", type=int, default=3, help="gaits listed per horizon")
    args = parser.parse_args()
    table = Table(title="swimmer: open-loop travelling-wave gaits, u = sin(w t), sin(w t + phi)")
    for col in ("horizon", "w (rad/s)", "phi (rad)", "distance (m)", "speed (m/s)"):
        table.add_column(col, justify="right")
    for T in args.horizons:
        task = tasks.make("swimmer", [f"T={T}"])
        seconds = T * task.dt
        results = sorted(((gait_distance(task, w, p), w, p) for w, p in itertools.product(FREQUENCIES, PHASES)),
                         reverse=True)
        for d, w, p in results[: args.top]:
            table.add_row(f"{T} ({seconds:g} s)", f"{w:g}", f"{p:.2f}", f"{d:.2f}", f"{d / seconds:.3f}")
    Console().print(table)


if __name__ == "__main__":
    main()
