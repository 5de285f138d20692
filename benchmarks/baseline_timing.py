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
ROOT = Path(__file__).resolve().parent.parent
FIGURE1_RUNS = ROOT / "runs" / "bench" / "paper3-figure1"  # where benchmarks/figure1.py puts its jobs


def pilco_seconds(task: str, runs: Path = FIGURE1_RUNS) -> tuple[float, float, float, int] | None:
    """PILCO's update on `task`, read from the Figure 1 sweep's runs rather than run again (an
    iteration takes minutes): the medians over their iterations 2 onward of the whole update,
    the GP fit and the policy optimization, and the iterations counted; None without runs."""
    rows = [r for path in sorted((runs / task / "pilco-5").glob("s*/metrics.csv")) for r in read_metrics(path)[1:]]
    if not rows:
        return None
    med = lambda k: statistics.median(float(r[k]) for r in rows)  # noqa: E731
    return med("time/update_s"), med("time/gp_s"), med("time/policy_s"), len(rows)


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
    pilco = {t: pilco_seconds(t) for t in args.tasks}
    lines = ["## Baselines: one update, sampling excluded", "",
             f"`python benchmarks/baseline_timing.py --iterations {args.iterations}`: seconds of one iteration's update "
             "(`time/update_s`, the median of iterations 2 onward; the first compiles), alone on this machine. "
             "Settings as in paper 3's comparison: 20 samples per condition for the baselines, 5 for `lqr` (GMM "
             "prior); `ilqg`'s iteration is one backward pass with MuJoCo's finite-difference derivatives and its "
             "line search in the model. PILCO (5 samples per condition) is read from the Figure 1 sweep's runs "
             "(`runs/bench/paper3-figure1/TASK/pilco-5`), where it ran: an iteration takes minutes.", "",
             "| method | " + " | ".join(args.tasks) + " |", "|---|" + "---:|" * len(args.tasks)]
    lines += [f"| {a} | " + " | ".join(f"{times[t, a]:.3f}" for t in args.tasks) + " |" for a, _ in METHODS]
    lines.append("| pilco | " + " | ".join("not run" if pilco[t] is None else f"{pilco[t][0]:.1f}" for t in args.tasks)
                 + " |")
    lines += ["", "PILCO's update split into its GP fit (hyperparameters by L-BFGS on the marginal likelihood) and "
              "its policy optimization (L-BFGS on the moment-matched predicted cost, every condition), beside the "
              "paper's about 50 minutes per iteration on the swimmer:", "",
              "| task | update s | GP fit s | policy s | iterations timed | against the paper's 50 min (swimmer) |",
              "|---|---:|---:|---:|---:|---|"]
    for t in args.tasks:
        if pilco[t] is not None:
            u, g, pol, n = pilco[t]
            vs = f"{PAPER_PILCO_S / u:.0f}x faster" if t == "swimmer" else "-"
            lines.append(f"| {t} | {u:.1f} | {g:.1f} | {pol:.1f} | {n} | {vs} |")
    lines.append("")
    if args.write:
        replace_section(Path(args.write), lines, "## Baselines: one update")
        console.print(f"wrote its section of {args.write}")


if __name__ == "__main__":
    main()
