"""The data behind the results page, kept in the repository (docs/data/).

A run directory under runs/ holds a checkpoint of megabytes and is not committed; what the page
is drawn from is only each job's config.json and metrics.csv (kilobytes). `policysearch.archive`
copies those two files of a job into docs/data/ (the same layout as its run directory) and
gives a job's rows back from there when its run directory is gone (a fresh checkout, another
machine), after checking that the job's settings are the kept run's, as resuming would. So a
section of the page can be redrawn, or one algorithm's runs redone, without training the others
again. A job with a checkpoint is always trained or resumed as usual: the run directory wins.
"""

from __future__ import annotations

import dataclasses
import io
from pathlib import Path

from rich.console import Console

from policysearch import archive
from policysearch.run import TrainConfig, read_metrics, train

ROOT = Path(__file__).resolve().parent.parent
DATA = ROOT / "docs" / "data"


def keep(out: Path, kept: Path) -> None:
    """archive.keep, with the config's `out` written relative to the repository."""
    archive.keep(out, kept, ROOT)


def kept_rows(cfg: TrainConfig, kept: Path, iterations: int) -> list[dict] | None:
    """The first `iterations` metrics rows of the job `cfg` kept in `kept`, or None when it
    is not there with those settings and that many rows (`archive.kept_rows`).

    Raises:
      RunDirError: a kept metrics.csv that cannot be read.
    """
    rows = archive.kept_rows(cfg, kept, lambda rows: len(rows) >= iterations)
    return None if rows is None else rows[:iterations]


def rows_of(cfg: TrainConfig, kept: Path | None, iterations: int) -> tuple[list[dict], bool]:
    """The first `iterations` metrics rows of the job `cfg` and whether it was trained: read
    from `kept` when it holds the job (`kept_rows`), or else trained (resumed, never
    shortened: a longer run is read at `iterations`) and then kept there (kept=None:
    trained only, nothing kept).

    Raises:
      InputError: from `train` (e.g. a run directory made with other settings).
    """
    rows = None if kept is None else kept_rows(cfg, kept, iterations)
    if rows is not None:
        return rows, False
    metrics = Path(cfg.out) / "metrics.csv"
    done = len(read_metrics(metrics)) if metrics.is_file() else 0
    train(dataclasses.replace(cfg, iterations=max(iterations, done)), console=Console(file=io.StringIO()))
    if kept is not None:
        keep(Path(cfg.out), kept)
    return read_metrics(metrics)[:iterations], done < iterations
