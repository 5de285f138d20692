"""One iteration of each of paper 3's comparison methods on its tasks, sampling excluded:
the algorithm's update alone (`time/update_s` of metrics.csv), the median of iterations 2 to
`--iterations` (the first compiles), with the paper's settings (20 samples per condition for
the baselines, 5 for lqr with the GMM prior; ilqg plans with the known model).

    python benchmarks/baseline_timing.py [--tasks peg2d peg3d octopus swimmer] [--iterations 4]
                                         [--write docs/benchmarks.md]

Run it alone on the machine: other work running beside it inflates the times. With --write it
replaces the "## Baselines: one update" section of that file.
"""

from __future__ import annotations

import argparse
import io
import statistics
import tempfile
from pathlib import Path

from rich.console import Console
from rich.table import Table

from _page import replace_section

from policysearch import algos
from policysearch.run import TrainConfig, read_metrics, train

METHODS = [("lqr", {"samples": 5}), ("reps", {}), ("reps-pseudo", {}), ("rwr", {}), ("cem", {}), ("ilqg", {})]
PAPER_PILCO_S = 50 * 60  # paper 3, sec. 5.1: PILCO's GP optimization took about 50 minutes per iteration (swimmer)


def update_seconds(task: str, algo: str, settings: dict, iterations: int) -> float:
    cfg = algos.entry(algo).config_cls(**settings)
    with tempfile.TemporaryDirectory() as tmp:
        train(TrainConfig(task=task, algo=algo, iterations=iterations, seed=0, out=Path(tmp) / "run",
                          algo_config=cfg), console=Console(file=io.StringIO()))
        rows = read_metrics(Path(tmp) / "run" / "metrics.csv")
    return statistics.median(float(r["time/update_s"]) for r in rows[1:])


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--tasks", nargs="+", default=["peg2d", "peg3d", "octopus", "swimmer"])
    p.add_argument("--iterations", type=int, default=4)
    p.add_argument("--write", metavar="PATH")
    args = p.parse_args(argv)
    console = Console()
    times = {(t, a): update_seconds(t, a, kw, args.iterations) for t in args.tasks for a, kw in METHODS}
    table = Table(title="one update, sampling excluded (s)")
    for col in ["method", *args.tasks]:
        table.add_column(col, justify="right")
    for a, _ in METHODS:
        table.add_row(a, *(f"{times[t, a]:.3f}" for t in args.tasks))
    console.print(table)
    lines = ["## Baselines: one update, sampling excluded", "",
             f"`python benchmarks/baseline_timing.py --iterations {args.iterations}`: seconds of one iteration's update "
             "(`time/update_s`, the median of iterations 2 onward; the first compiles), alone on this machine. "
             "Settings as in paper 3's comparison: 20 samples per condition for the baselines, 5 for `lqr` (GMM "
             "prior); `ilqg`'s iteration is one backward pass with MuJoCo's finite-difference derivatives and its "
             "line search in the model. Paper 3 reports about 50 minutes per iteration for PILCO on the swimmer "
             "(not in the library yet).", "",
             "| method | " + " | ".join(args.tasks) + " |", "|---|" + "---:|" * len(args.tasks)]
    lines += [f"| {a} | " + " | ".join(f"{times[t, a]:.3f}" for t in args.tasks) + " |" for a, _ in METHODS]
    lines.append("")
    if args.write:
        replace_section(Path(args.write), lines, "## Baselines: one update")
        console.print(f"wrote its section of {args.write}")


if __name__ == "__main__":
    main()
