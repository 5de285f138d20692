"""trpo's single path on Gymnasium MuJoCo ids at a step budget, over seeds: the return with
the policy's mean action and with its noise, and the wall time, beside issue 10's targets.

    python benchmarks/trpo_mujoco.py [--envs Hopper-v5 Walker2d-v5 Swimmer-v5] [--steps 1000000]
                                     [--seeds 0 1 2] [--write PATH]

Each run is `policysearch train --algo trpo --trpo.samples 2 --trpo.iteration-steps 2048`
(and the env's settings below) in runs/trpo-mujoco/ (finished runs are reused; a run made
with other settings is refused by name). About 4-5 minutes per million steps on the 2-core
machine.
"""

from __future__ import annotations

import argparse
import io
import statistics
from pathlib import Path

from rich.console import Console

from _page import emit, train_to_steps

from policysearch.config import TRPOConfig
from policysearch.run import read_metrics

ROOT = Path(__file__).resolve().parent.parent
MIN_STEPS = 2048
TARGETS = {"Hopper-v5": 3000.0, "Walker2d-v5": 3000.0, "Swimmer-v5": 340.0}  # issue 10, return at 1M steps


# Per env, where they differ from the defaults. Hopper and Walker2d: the RL zoo's settings for
# sb3-contrib's TRPO on Hopper, in our terms (target KL 0.04, 25 CG steps, 20 critic epochs);
# Walker2d-v5 seed 0 went from 1702 to 3992 (test return at 1M) with them. Swimmer: the zoo's
# discount 0.9999 as well (with 0.99 it stalls near 120), the task's own reward scale (with
# rewards scaled, seed 0's sampled return at 100k was 110, not 238, and its entropy collapsed at
# a return near 140), and the zoo's Swimmer KL bound 0.01 (its default; 0.04 is its HalfCheetah
# value): test returns at 1M 343, 326, 299 against 289, 144, 156 with 0.04; and sb3-contrib's
# (and rllab's) line-search factor 0.8: 355, 356, 301. docs/design.md has the measurements.
# Every env: 2 trajectories in lockstep and exactly 2048 steps per update (the zoo's 2
# environments x 1024 steps; the last rollouts are cut), and the mean action evaluated every 25
# updates (about 20 times per 1M steps; it costs as much as sampling).
COMMON = {"samples": 2, "iteration_steps": MIN_STEPS, "eval_every": 25}
ZOO = {"max_kl": 0.04, "cg_iters": 25, "vf_epochs": 20}
SETTINGS = {"Hopper-v5": ZOO, "Walker2d-v5": ZOO,
            "Swimmer-v5": {**ZOO, "gamma": 0.9999, "normalize_reward": False, "max_kl": 0.01, "backtrack_ratio": 0.8}}


def flag(name: str, value) -> str:
    """A setting as its command-line flag (booleans as tyro writes them)."""
    option = name.replace("_", "-")
    if isinstance(value, bool):
        return f"--trpo.{option}" if value else f"--trpo.no-{option}"
    return f"--trpo.{option} {value:g}"


CHUNK = 50  # the most iterations added between two looks at the step count


def run(runs: Path, env: str, seed: int, steps: int, console: Console) -> list[dict]:
    """One run to `steps` environment steps: iterations are added (the run resumes) in chunks
    sized by the latest iteration's steps (which grow as episodes lengthen), at most CHUNK at
    a time, until it has them. A run that already has them is read, not trained."""
    config = TRPOConfig(**{**COMMON, **SETTINGS.get(env, {})})
    rows = train_to_steps(f"gym:{env}", config, seed, runs / f"{env}-s{seed}", steps, CHUNK)
    console.print(f"{env} seed {seed}: {rows[-1]['env_steps']} steps in {float(rows[-1]['wall_s']):.0f} s")
    return rows


def at_budget(rows: list[dict], steps: int) -> dict:
    """The first row at or past the budget, with the last mean-action evaluation up to it."""
    row = next(r for r in rows if int(r["env_steps"]) >= steps)
    upto = rows[: rows.index(row) + 1]
    evals = [float(r["policy/train_metric"]) for r in upto if r.get("policy/train_metric") not in (None, "")]
    return {"steps": int(row["env_steps"]), "sampled": float(row["return_mean"]),
            "mean_action": evals[-1] if evals else float("nan"), "wall": float(row["wall_s"])}


GIF_STEPS = 200  # control steps shown in a gait's GIF


def test_return(run_dir: Path) -> float:
    """The mean action's return of the run's last checkpoint, averaged over the task's test
    conditions (4 reset seeds the run never trained from)."""
    from policysearch.config import EvalConfig
    from policysearch.run import evaluate

    return float(evaluate(EvalConfig(run=run_dir, conditions="test"))["test_metric"])


def section(runs: Path, envs: list[str], seeds: list[int], steps: int, console: Console,
            img: Path | None = None) -> list[str]:
    """The markdown table of the runs (made or reused) at the budget, against the targets; with
    img, also a GIF there of each env's gait (the best seed's last checkpoint, the mean action)."""
    lines = [f"`python benchmarks/trpo_mujoco.py --steps {steps} --seeds {' '.join(map(str, seeds))}`: "
             "`--trpo.samples 2 --trpo.iteration-steps 2048 --trpo.eval-every 25`, defaults otherwise"
             + "".join(f"; {env}: " + ", ".join(f"`{flag(k, v)}`" for k, v in kw.items())
                       for env, kw in SETTINGS.items() if env in envs)
             + ". **Test return**: the last checkpoint (the first iteration at or past the budget), its mean "
             "action, averaged over the 4 test reset seeds; mean +- standard deviation over the training seeds, "
             "then each seed. The target is judged on that mean, as the published figures are means over seeds. "
             "In-run: the last evaluation during training (every 25 iterations, one training episode), median "
             "over seeds; sampled: the mean return of the last iteration's episodes, with the policy's noise.", "",
             "| env | target | test return | per seed | in-run (median) | sampled (median) | wall s per run | met |",
             "|---|---:|---:|---|---:|---:|---:|---|"]
    gifs = []
    for env in envs:
        res = [at_budget(run(runs, env, s, steps, console), steps) for s in seeds]
        tests = [test_return(runs / f"{env}-s{s}") for s in seeds]
        if img is not None:
            best = seeds[max(range(len(seeds)), key=lambda i: tests[i])]
            gifs.append(gait_gif(runs / f"{env}-s{best}", img / f"trpo-{env}.gif", env, best))
        target = TARGETS.get(env, float("nan"))
        mean = statistics.mean(tests)
        std = statistics.stdev(tests) if len(tests) > 1 else 0.0
        met = "-" if env not in TARGETS else ("**met**" if mean >= target else "missed")
        lines.append(f"| {env} | {target:g} | {mean:.0f} +- {std:.0f} | {', '.join(f'{v:.0f}' for v in tests)} | "
                     f"{statistics.median(r['mean_action'] for r in res):.0f} | "
                     f"{statistics.median(r['sampled'] for r in res):.0f} | "
                     f"{statistics.median(r['wall'] for r in res):.0f} | {met} |")
    return lines + [""] + gifs + ([""] if gifs else [])


def gait_gif(run_dir: Path, gif: Path, env: str, seed: int) -> str:
    """Renders the run's policy (one episode, the mean action, the first GIF_STEPS steps);
    returns the markdown line."""
    from policysearch.config import RenderConfig
    from policysearch.run import render

    rows = read_metrics(run_dir / "metrics.csv")
    gif.parent.mkdir(parents=True, exist_ok=True)
    render(RenderConfig(out=gif, run=run_dir, width=128, height=96, max_conditions=1, max_steps=GIF_STEPS),
           console=Console(file=io.StringIO()))
    return (f"![{env}](img/{gif.name}) {env}, seed {seed} (the best test return), its last checkpoint "
            f"({int(rows[-1]['env_steps']):,} steps), the mean action, the first {GIF_STEPS} steps.")


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--envs", nargs="+", default=list(TARGETS))
    p.add_argument("--steps", type=int, default=1_000_000)
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--runs", type=Path, default=ROOT / "runs" / "trpo-mujoco")
    p.add_argument("--write", metavar="PATH", help="write the markdown table")
    args = p.parse_args(argv)
    console = Console()
    lines = [f"# trpo (single path) on Gymnasium MuJoCo at {args.steps:,} steps", ""]
    lines += section(args.runs, args.envs, args.seeds, args.steps, console)
    emit(lines, args.write, console)


if __name__ == "__main__":
    main()
