"""What the benchmark scripts that make a markdown page share: printing and writing the
page, and growing a resumable training run to a step budget."""

from __future__ import annotations

import io
from pathlib import Path

from rich.console import Console

from policysearch.run import TrainConfig, read_metrics, train


def replace_section(path: Path, section: list[str], heading: str) -> None:
    """Puts `section` (its first line a heading starting with `heading`) in place of that
    section of the markdown file at path (up to the next '## '), or at its end if it has none."""
    lines = path.read_text().splitlines()
    start = next((i for i, line in enumerate(lines) if line.startswith(heading)), None)
    if start is None:
        lines += [""] + section
    else:
        end = next((i for i in range(start + 1, len(lines)) if lines[i].startswith("## ")), len(lines))
        lines[start:end] = section
    path.write_text("\n".join(lines).rstrip("\n") + "\n")


def emit(lines: list[str], write: str | None, console: Console) -> None:
    """Prints the page's markdown lines and, with a path, writes them there."""
    text = "\n".join(lines)
    print(text)
    if write:
        Path(write).write_text(text)
        console.print(f"wrote {write}")


def train_to_steps(task: str, algo_config, seed: int, out: Path, steps: int, first_estimate: int,
                   chunk: int | None = None) -> list[dict]:
    """A trpo run in `out` to at least `steps` environment steps; returns its metrics rows.

    Iterations are added (the run resumes) in batches sized by the latest iteration's steps
    (`first_estimate` before there is one), at most `chunk` at a time when given (steps per
    iteration grow as episodes lengthen), until the run has them. A run that already has
    them is read, not trained."""
    rows = read_metrics(out / "metrics.csv") if (out / "metrics.csv").exists() else []
    while not rows or int(rows[-1]["env_steps"]) < steps:
        done = int(rows[-1]["env_steps"]) if rows else 0
        latest = max(1, int(rows[-1]["env_steps_iteration"])) if rows else first_estimate
        more = max(1, -(-(steps - done) // latest))
        iterations = len(rows) + (more if chunk is None else min(chunk, more))
        train(TrainConfig(task=task, algo="trpo", iterations=iterations, seed=seed, out=out,
                          algo_config=algo_config), console=Console(file=io.StringIO()))
        rows = read_metrics(out / "metrics.csv")
    return rows
