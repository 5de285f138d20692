"""Push recovery on the walker (paper 2): a policy trained on four pushes, tested on a grid of
push magnitudes x onsets (gait phases) not used in training; a push is recovered from when
the walker does not fall within 2 s after it. Prints the grid, draws it as a figure, and
measures the shipped demonstration's stabilized controller on the same grid for reference
(the largest push it recovers from).

    python benchmarks/push_recovery.py [--algo gps] [--seeds 0 1 2] [--iterations 30]
                                       [--write docs/results.md]

Training pushes: +300 N and +400 N (forward) at 2 s, -300 N and -400 N (backward) at 1 s, each
condition started from its own receding-horizon iLQR recovery plan through the push (task option
push_init=plan; the planner recovers from these four, docs/design.md); test grid:
50-500 N (the target's 250, 300, 400, 500 N and smaller ones, to find the largest push the
planar walker takes), forward and backward, at onsets 1.25, 1.75, 2.25 and 2.75 s (the
demonstration's gait phases there differ from the training onsets'). The algorithm has the walker's
settings of the results page (`results.SPECS`). Runs go to
runs/push-recovery/ALGO-sSEED (finished ones are reused).
"""

from __future__ import annotations

import argparse
import io
from pathlib import Path

import numpy as np
from rich.console import Console
from rich.table import Table

import results
from _page import replace_section

from policysearch import tasks
from policysearch.run import TrainConfig, _load_run, read_metrics, train
from policysearch.sampler import LinearGaussianPolicy, LockstepSampler

ROOT = Path(__file__).resolve().parent.parent
TRAIN = ["train_push_force=300,400,-300,-400", "train_push_onset=2,2,1,1", "push_init=plan"]
TRAIN_TEXT = "+300 N and +400 N at 2 s, -300 N and -400 N at 1 s, for 100 ms"
MAGNITUDES = (50.0, 100.0, 150.0, 200.0, 250.0, 300.0, 400.0, 500.0)  # the target: 250-500 N
TARGET_FROM = 250.0
ONSETS = (1.25, 1.75, 2.25, 2.75)
WINDOW_S = 2.0  # recovered: no fall within this long after the push starts
HEADING = "## Push recovery (walker)"


def grid_task():
    forces = [s * m for m in MAGNITUDES for s in (1, -1) for _ in ONSETS]
    onsets = [o for _ in MAGNITUDES for _ in (1, -1) for o in ONSETS]
    opts = TRAIN + ["test_push_force=" + ",".join(f"{f:g}" for f in forces),
                    "test_push_onset=" + ",".join(f"{o:g}" for o in onsets)]
    return tasks.make("walker", opts)


def recovered(task, X: np.ndarray, condition) -> np.ndarray:
    """[N] bool: no fall from the push's onset to WINDOW_S after it."""
    p = condition.push
    end = min(task.T, p.onset + int(round(WINDOW_S / task.dt)))
    return ~task.unhealthy(X[:, :end]).any(-1)


def grid(task, policy) -> np.ndarray:
    """Recovered fraction [magnitudes, onsets] (forward and backward pooled) of the policy's
    mean-action rollouts on the grid's test conditions."""
    conds = task.test_conditions
    traj = LockstepSampler().sample(task, policy, conds, 1, None, noise=np.zeros((len(conds), 1, task.T, task.dU)))
    ok = np.array([recovered(task, traj.X[m], c)[0] for m, c in enumerate(conds)], float)
    return ok.reshape(len(MAGNITUDES), 2, len(ONSETS)).mean(1)


def demo_policy(task):
    ctrl = task.demo_controller(action_std=0.05)
    return LinearGaussianPolicy.shared(ctrl, len(task.test_conditions))


def trained(algo: str, seed: int, iterations: int, runs: Path, console: Console) -> Path:
    out = runs / f"{algo}-s{seed}"
    console.print(f"training {algo} seed {seed} on 4 pushes ({iterations} iterations) -> {out}")
    train(TrainConfig(task="walker", task_options=tuple(TRAIN), algo=algo, iterations=iterations, seed=seed, out=out,
                      algo_config=results.algo_config("walker", algo)), console=Console(file=io.StringIO()))
    return out


def network_grid(run: Path, task) -> np.ndarray:
    train_cfg, _, algo, state, _ = _load_run(run, None, "evaluate")
    return grid(task, algo.eval_policy(train_cfg.algo_config, state, task))


def figure(grids: dict[str, np.ndarray], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(grids), figsize=(3.6 * len(grids), 3.2), constrained_layout=True, squeeze=False)
    for ax, (label, g) in zip(axes[0], grids.items()):
        im = ax.imshow(g, vmin=0, vmax=1, cmap="RdYlGn", origin="lower", aspect="auto")
        ax.set_xticks(range(len(ONSETS)), [f"{o:g}" for o in ONSETS])
        ax.set_yticks(range(len(MAGNITUDES)), [f"{m:g}" for m in MAGNITUDES])
        ax.set_xlabel("push onset (s)")
        ax.set_ylabel("push (N, 100 ms)")
        ax.set_title(label, fontsize=9)
        for i in range(g.shape[0]):
            for j in range(g.shape[1]):
                ax.text(j, i, f"{g[i, j]:.2f}", ha="center", va="center", fontsize=8)
    fig.colorbar(im, ax=axes[0].tolist(), label="recovered (no fall within 2 s)")
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def training_rows(run: Path) -> list[str]:
    """The run's last iteration: the network's falls on the training pushes and on the unpushed
    test poses, and the controllers' falls (from metrics.csv)."""
    last = read_metrics(run / "metrics.csv")[-1]
    cells = [last["iteration"], last["samples"], float(last["policy/train_fell"]), float(last["policy/test_fell"]),
             float(last["extra/fell"])]
    return [f"{c:.2f}" if isinstance(c, float) else str(c) for c in cells]


def part(algo: str, seeds: list[int], iterations: int, runs: Path, img_dir: Path, console: Console) -> list[str]:
    """Trains (or reuses) the runs, measures the grids, prints them, draws the figure into
    img_dir and returns the page's section."""
    task = grid_task()
    demo_label, net_label = "demonstration (stabilized, noise-free)", f"{algo} network, mean of seeds {seeds}"
    grids = {demo_label: grid(task, demo_policy(task))}
    done = [trained(algo, s, iterations, runs, console) for s in seeds]
    grids[net_label] = np.mean([network_grid(run, task) for run in done], 0)
    training = ["| seed | iteration | samples | network fell: training pushes | network fell: no push | "
                "controllers fell |", "|---|---|---|---|---|---|"]
    training += [f"| {s} | " + " | ".join(training_rows(run)) + " |" for s, run in zip(seeds, done)]
    for label, g in grids.items():
        table = Table(title=f"{label}: recovered fraction (forward and backward pushes)")
        table.add_column("push (N)")
        for o in ONSETS:
            table.add_column(f"{o:g} s", justify="right")
        for m, row in zip(MAGNITUDES, g):
            table.add_row(f"{m:g}", *(f"{v:.2f}" for v in row))
        console.print(table)
    def largest(g) -> str:
        ok = [m for m, row in zip(MAGNITUDES, g) if row.min() == 1.0]
        return f"{max(ok):g} N" if ok else "none"

    img = img_dir / "push-recovery-walker.png"
    figure(grids, img)
    net, demo = grids[net_label], grids[demo_label]
    target = net[np.asarray(MAGNITUDES) >= TARGET_FROM].mean()
    return [HEADING, "",
            f"`python benchmarks/push_recovery.py --algo {algo} --seeds {' '.join(map(str, seeds))} "
            f"--iterations {iterations}`: trained on four pushes ({TRAIN_TEXT}), each from its own recovery plan "
            "(receding-horizon iLQR through the push, `push_init=plan`), "
            "tested with the mean action on 50-500 N pushes, forward and backward, at onsets 1.25-2.75 s; "
            "recovered: no fall within 2 s of the push.", "",
            f"![push recovery](img/{img.name})", "",
            "The runs' last iteration (fractions of rollouts that fell; the network with its mean action, "
            "the controllers with their noise):", "", *training, "",
            f"- {algo}'s network: {target:.0%} of the 250-500 N pushes recovered (target: at least 80% at 4 unseen "
            f"phases, **{'met' if target >= 0.8 else 'missed'}**); the largest push recovered at every onset and in "
            f"both directions: {largest(net)}.",
            f"- The demonstration's stabilized controller alone: "
            f"{demo[np.asarray(MAGNITUDES) >= TARGET_FROM].mean():.0%} of the 250-500 N pushes; the largest push "
            f"recovered at every onset and in both directions: {largest(demo)}.", ""]


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--algo", default="gps")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--iterations", type=int, default=30)
    p.add_argument("--runs", type=Path, default=ROOT / "runs" / "push-recovery")
    p.add_argument("--write", metavar="PATH")
    args = p.parse_args(argv)
    console = Console()
    img_dir = Path(args.write).parent / "img" if args.write else ROOT / "runs" / "push-recovery"
    lines = part(args.algo, args.seeds, args.iterations, args.runs, img_dir, console)
    if args.write:
        replace_section(Path(args.write), lines, HEADING)
        console.print(f"wrote its section of {args.write}")


if __name__ == "__main__":
    main()
