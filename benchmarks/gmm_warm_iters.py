"""How many EM iterations the warm-started GMM needs: learning with lqr.gmm_warm_iters capped.

Trains the lqr algorithm (default LQRConfig apart from the cap) on reacher2d, peg2d and
octopus for several seeds and caps and prints, per task and cap: the final metric of each
seed; for peg2d the iteration at which every rollout first inserted and the mean share of
inserting rollouts from iteration 5 on; and the GMM's time per iteration once it is warm.
docs/design.md quotes its results.

    python benchmarks/gmm_warm_iters.py                        # the full sweep (~20 min, 2 cores)
    python benchmarks/gmm_warm_iters.py --tasks reacher2d --seeds 0 --caps 1 100   # a quick look
"""

from __future__ import annotations

import argparse
import os
import tempfile
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.table import Table

from policysearch.algos.trajopt import LQRConfig
from policysearch.run import TrainConfig, read_metrics, train

ITERATIONS = {"reacher2d": 10, "peg2d": 10, "octopus": 8}
SEEDS = {"reacher2d": [0, 1, 2], "peg2d": [0, 1, 2, 3, 4, 5], "octopus": [0, 1]}
WARM_FROM = 3  # from the third iteration on the buffer holds 10+ trajectories and K stays at 20


def run(task: str, seed: int, cap: int, root: Path) -> dict:
    out = root / f"{task}-s{seed}-w{cap}"
    cfg = TrainConfig(task=task, iterations=ITERATIONS[task], seed=seed, out=out, resume=False,
                      lqr=LQRConfig(gmm_warm_iters=cap))
    with open(os.devnull, "w") as quiet:
        train(cfg, console=Console(file=quiet))
    rows = read_metrics(out / "metrics.csv")
    success = [float(r["extra/inserted"]) if "extra/inserted" in r else np.nan for r in rows]
    return dict(
        metric=float(rows[-1]["metric"]),
        first_success=next((i + 1 for i, s in enumerate(success) if s >= 1.0), None),
        late_success=float(np.mean(success[4:])) if len(success) > 4 else np.nan,
        gmm_s=float(np.mean([float(r["time/gmm_s"]) for r in rows[WARM_FROM:]])),
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--tasks", nargs="+", default=list(ITERATIONS), choices=list(ITERATIONS))
    parser.add_argument("--seeds", nargs="+", type=int, help="seeds (default: per task)")
    parser.add_argument("--caps", nargs="+", type=int, default=[1, 2, 100])
    args = parser.parse_args()
    console = Console()
    table = Table(title="lqr with the warm-started GMM capped at gmm_warm_iters EM iterations")
    for name in ["task", "gmm_warm_iters", "final metric per seed", "first all-success iteration",
                 "mean success, iterations 5+", "GMM s per iteration (warm)"]:
        table.add_column(name, justify="left" if name == "task" else "right")
    with tempfile.TemporaryDirectory() as tmp:
        for task in args.tasks:
            for cap in args.caps:
                seeds = args.seeds or SEEDS[task]
                results = []
                for seed in seeds:
                    console.print(f"{task} seed {seed} gmm_warm_iters={cap} ...")
                    results.append(run(task, seed, cap, Path(tmp)))
                table.add_row(
                    task, str(cap), ", ".join(f"{r['metric']:.4g}" for r in results),
                    ", ".join(str(r["first_success"]) for r in results) if task == "peg2d" else "-",
                    f"{np.nanmean([r['late_success'] for r in results]):.3f}"
                    if task == "peg2d" else "-",
                    f"{np.mean([r['gmm_s'] for r in results]):.3f}",
                )
    console.print(table)


if __name__ == "__main__":
    main()
