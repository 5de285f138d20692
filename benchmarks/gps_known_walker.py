"""`gps-known` (the simulator as a known model) against `gps` and `mdgps` (fitted dynamics) on
the walker, from the shipped demonstration, at equal simulator steps: a table.

Every run has the same iterations and samples (5 per condition, 2 training conditions) and the
walker's settings of the results page (`results.SPECS`: the network, nu, the KL step), so
the sampled steps are equal; `gps-known` also simulates in the model (its `model_steps`:
each controller's noise-free rollout, linearized every iteration), which the table adds to
its simulator steps. The finite differences behind each linearization are reported apart
(2 (nS + dU) + 1 physics steps per physics step for centred differences).

    python benchmarks/gps_known_walker.py [--iterations 10] [--seeds 0 1 2] [--write PATH]

Runs go to runs/gps-known-walker/ALGO-sSEED (finished ones are reused), except `gps`'s: those are
the results page's walker runs (--page-runs, runs/results/walker-v0-gps-sSEED, the same setting; the
table is on walker-v0, see TASK),
read up to --iterations, or made there when missing. Each job's config.json and metrics.csv are
kept in docs/data/ (benchmarks/_archive.py), which a fresh checkout reads instead of training.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.table import Table

import _archive
import results
from _page import replace_section

from policysearch.run import TrainConfig

ROOT = Path(__file__).resolve().parent.parent
ALGOS = ("gps", "mdgps", "gps-known")
HEADING = "## Walker: gps-known against gps and mdgps"


# The table was made on walker-v0, before walker-v1's gains without outliers, and its runs are
# kept in docs/data for that version: the table stays on it until it is made again.
TASK = "walker-v0"


def run(algo: str, seed: int, iterations: int, runs: Path, page_runs: Path, console: Console) -> list[dict]:
    if algo == "gps":  # the results page's walker run of that version (mdgps is not run there: it falls)
        out = page_runs / f"{TASK}-gps-s{seed}"
        kept = _archive.DATA / "results" / out.name
    else:
        out = runs / f"{algo}-s{seed}"
        kept = _archive.DATA / "gps-known-walker" / out.name
    cfg = TrainConfig(task=TASK, algo=algo, iterations=iterations, seed=seed, out=out,
                      algo_config=results.algo_config("walker", algo))
    rows, trained = _archive.rows_of(cfg, kept, iterations)
    if trained:
        console.print(f"{TASK} {algo} seed {seed}: {iterations} iterations")
    return rows


def summary(rows: list[dict]) -> dict:
    last = rows[-1]
    steps = int(last["env_steps"]) + int(last.get("model_steps") or 0)
    ctrl_fell = float(last.get("extra/fell", "nan"))
    net_fell = np.nanmean([float(last.get("policy/train_fell", "nan")), float(last.get("policy/test_fell", "nan"))])
    return {"samples": int(last["samples"]), "simulator steps": steps, "controllers fell": ctrl_fell,
            "network fell (train+test)": net_fell, "network distance (train)": float(last["policy/train_metric"]),
            "wall s": float(last["wall_s"])}


def part(iterations: int, seeds: list[int], runs: Path, console: Console, page_runs: Path | None = None) -> list[str]:
    """Trains (or reuses) the runs; prints the table and returns the page's section."""
    page_runs = ROOT / "runs" / "results" if page_runs is None else page_runs
    runs_rows = {a: [run(a, s, iterations, runs, page_runs, console) for s in seeds] for a in ALGOS}
    results = {a: [summary(rows) for rows in per_seed] for a, per_seed in runs_rows.items()}
    cols = list(next(iter(results.values()))[0])
    table = Table(title=f"walker, {iterations} iterations, seeds {seeds} (median over seeds)")
    table.add_column("algorithm")
    for c in cols:
        table.add_column(c, justify="right")
    fmt = lambda v: f"{v:,.0f}" if abs(v) >= 100 else f"{v:.2f}"  # noqa: E731
    rows = []
    for a, per_seed in results.items():
        med = [float(np.nanmedian([r[c] for r in per_seed])) for c in cols]
        rows.append([a] + [fmt(v) if np.isfinite(v) else "nan" for v in med])
        table.add_row(*rows[-1])
    console.print(table)
    lines = [HEADING, "",
             f"`python benchmarks/gps_known_walker.py --iterations {iterations} --seeds "
             f"{' '.join(map(str, seeds))}`: the walker from its demonstration, 5 samples per condition, each "
             "algorithm with the walker's settings of the results page (`benchmarks/results.py`, its heading "
             "above); the last iteration, median over seeds. `gps`'s runs are the walker section's jobs (its setting "
             f"and its run directories, runs/results), read at iteration {iterations} (its wall time is theirs); where "
             "that section's runs were made on another machine, the digits can differ (docs/design.md, "
             "\"Reproducibility across machines\"). Simulator steps are the sampled steps plus "
             "`gps-known`'s rollouts in the model (its finite differences not included). `network distance`: the "
             "network's mean-action rollouts that did not fall (nan: all fell). `wall s` is as each job ran, "
             "perhaps beside other jobs on the same cores.", "",
             "| algorithm | " + " | ".join(cols) + " |", "|---|" + "---|" * len(cols)]
    return lines + ["| " + " | ".join(r) + " |" for r in rows] + [""] + [per_seed_text(runs_rows, seeds), ""]


def standing(row: dict) -> int:
    """The network's mean-action rollouts that stood, of one per training and test condition."""
    return results.standing(row)[0]


def per_seed_text(runs_rows: dict[str, list[list[dict]]], seeds: list[int]) -> str:
    """Per algorithm: the network's standing rollouts per seed at the last iteration, the most
    in any iteration and the first iteration any stood, and the controllers' worst share of
    falls over the run."""
    parts = []
    for algo, per_seed in runs_rows.items():
        last = ", ".join(str(standing(rows[-1])) for rows in per_seed)
        most = max(standing(r) for rows in per_seed for r in rows)
        first = [next((r["iteration"] for r in rows if standing(r) > 0), "never") for rows in per_seed]
        worst = max(float(r.get("extra/fell") or "nan") for rows in per_seed for r in rows)
        when = (f"at most {most} in any iteration; first standing at iteration {', '.join(first)}" if most
                else "none in any iteration")
        of = results.standing(per_seed[0][-1])[1]
        parts.append(f"`{algo}` {last} of {of} ({when}), its controllers falling on at most {worst:.0%} of their "
                     "rollouts in an iteration")
    return (f"Per seed ({', '.join(map(str, seeds))}), the network's mean-action rollouts standing at the last "
            "iteration: " + "; ".join(parts) + ". `gps`'s network needs more iterations (the walker section above "
            "runs 30). `gps-known`'s controllers keep walking where its network does not: the known model's linear "
            "dynamics predict a state spread that explodes along the gait (1e8 at the horizon against the rollouts' "
            "115), so the C-step's KL estimate is meaningless (docs/design.md, \"Why the known model fails on the "
            "walker\"; `python benchmarks/walker_model_spread.py`). `mdgps`'s controllers fall from iteration 2 "
            "(docs/design.md, \"`mdgps` with the walker setting\").")


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--iterations", type=int, default=10)
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--runs", type=Path, default=ROOT / "runs" / "gps-known-walker")
    p.add_argument("--page-runs", type=Path, default=ROOT / "runs" / "results",
                   help="the results page's runs, where gps's are read (or made)")
    p.add_argument("--write", metavar="PATH")
    args = p.parse_args(argv)
    console = Console()
    lines = part(args.iterations, args.seeds, args.runs, console, args.page_runs)
    if args.write:
        replace_section(Path(args.write), lines, HEADING)
        console.print(f"wrote its section of {args.write}")


if __name__ == "__main__":
    main()
