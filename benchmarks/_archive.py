"""The data behind the results page, kept in the repository.

A run directory under runs/ holds a checkpoint of megabytes and is not committed; what the page
is drawn from is only each job's config.json and metrics.csv (kilobytes). `keep` copies those
two files of a job into docs/data/ (the same layout as its run directory), and `kept_rows` gives
a job's rows back from there when its run directory is gone (a fresh checkout, another
machine), after checking that the job's settings are the kept run's, as resuming would
(`policysearch.run.config_differences`). So a section of the page can be redrawn, or one
algorithm's runs redone, without training the others again. A job with a checkpoint is always
trained or resumed as usual: the run directory wins over the archive.
"""

from __future__ import annotations

import dataclasses
import io
import json
import shutil
from pathlib import Path

from rich.console import Console

from policysearch import checkpoint
from policysearch.run import TrainConfig, config_differences, read_metrics, train

ROOT = Path(__file__).resolve().parent.parent
DATA = ROOT / "docs" / "data"
FILES = ("config.json", "metrics.csv")


def keep(out: Path, kept: Path) -> None:
    """Copies a finished job's config.json and metrics.csv from its run directory `out` into
    `kept` (made when missing); a job without both files is left alone. The config's `out`
    is written relative to the repository where it lies inside it (no machine's path in the
    kept data; resuming ignores `out`)."""
    if not all((out / f).is_file() for f in FILES):
        return
    kept.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(out / "metrics.csv", kept / "metrics.csv")
    config = json.loads((out / "config.json").read_text())
    where = Path(str(config.get("out", ""))).resolve()
    if where.is_relative_to(ROOT):
        config["out"] = str(where.relative_to(ROOT))
    (kept / "config.json").write_text(json.dumps(config, indent=2) + "\n")


def kept_rows(cfg: TrainConfig, kept: Path, iterations: int) -> list[dict] | None:
    """The first `iterations` metrics rows of the job `cfg` kept in `kept`, or None when it
    is not there: its run directory holds a checkpoint (train it instead), nothing is kept,
    the kept config.json is not JSON, the kept run has fewer rows, or its settings differ
    from `cfg`'s.

    Raises:
      RunDirError: a kept metrics.csv that cannot be read.
    """
    if checkpoint.exists(Path(cfg.out) / "checkpoint") or not all((kept / f).is_file() for f in FILES):
        return None
    try:
        saved = json.loads((kept / "config.json").read_text())
    except ValueError:
        return None
    rows = read_metrics(kept / "metrics.csv")
    if len(rows) < iterations or config_differences(cfg, saved):
        return None
    return rows[:iterations]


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
