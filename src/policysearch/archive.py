"""A run's data kept apart from its run directory: its config.json and metrics.csv.

A run directory holds a checkpoint of megabytes; what a results page or a sweep's figures are
drawn from is only the run's config.json and metrics.csv (kilobytes). `keep` copies those two
files into another directory (e.g. one committed with the project), and `kept_rows` gives the
rows back from there when the run directory is gone (a fresh checkout, another machine), after
checking that the run's settings are the kept run's, as resuming compares them
(`run.config_differences`). A run directory that holds a checkpoint always wins: such a run
is resumed or read as usual, never replaced by the kept copy.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

from policysearch import checkpoint, rundir
from policysearch.config import TrainConfig

FILES = ("config.json", "metrics.csv")


def keep(out: Path, kept: Path, root: Path | None = None) -> bool:
    """Copies the run directory `out`'s config.json and metrics.csv into `kept` (made when
    missing); False, and nothing copied, when `out` lacks one of them. The config's `out` is
    written relative to `root` (default: the current directory) where it lies inside it, so
    that kept data names no machine's path (resuming ignores `out`)."""
    out, kept = Path(out), Path(kept)
    if not all((out / f).is_file() for f in FILES):
        return False
    kept.mkdir(parents=True, exist_ok=True)
    config = json.loads((out / "config.json").read_text())
    root = (Path.cwd() if root is None else Path(root)).resolve()
    where = Path(str(config.get("out", ""))).resolve()
    if where.is_relative_to(root):
        config["out"] = str(where.relative_to(root))
    # each file replaced whole (a reader never sees half of one), the old settings removed first so
    # that a kill between the two never pairs new rows with old settings
    (kept / "config.json").unlink(missing_ok=True)
    rundir.write_bytes(kept / "metrics.csv", (out / "metrics.csv").read_bytes())
    rundir.write_text(kept / "config.json", json.dumps(config, indent=2) + "\n")
    return True


def kept_rows(cfg: TrainConfig, kept: Path, enough: Callable[[list[dict]], bool]) -> list[dict] | None:
    """Every metrics row of the run `cfg` kept in `kept`, or None when it cannot stand for the
    run: the run directory `cfg.out` holds a checkpoint (resume or read it instead), nothing
    is kept, the kept config.json is not JSON, the kept rows are not `enough` (e.g. fewer
    iterations than asked for), or the kept run's settings differ from `cfg`'s.

    Raises:
      RunDirError: a kept metrics.csv that cannot be read.
    """
    from policysearch.run import config_differences, read_metrics  # run imports the algorithms: only when used

    kept = Path(kept)
    if checkpoint.exists(Path(cfg.out) / "checkpoint") or not all((kept / f).is_file() for f in FILES):
        return None
    try:
        saved = json.loads((kept / "config.json").read_text())
    except ValueError:
        return None
    if not isinstance(saved, dict):
        return None
    rows = read_metrics(kept / "metrics.csv")
    if not rows or not enough(rows) or config_differences(cfg, saved):
        return None
    return rows
