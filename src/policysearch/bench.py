"""`policysearch bench SPEC`: a sweep of tasks x algorithm variants x seeds, each job an
ordinary `train` run grown to a budget, then a results page of figures and tables.

A SPEC is a TOML file:

    name = "smoke"                      # the sweep's directory under --out
    tasks = ["reacher2d", "peg2d"]
    seeds = [0, 1, 2]
    budget = 400                        # per job, in the unit of `x`
    x = "samples"                       # "samples" (rollouts) or "env_steps"
    metric = "metric"                   # the metrics.csv column plotted and thresholded
    [task_options]                      # optional, per task: KEY=VALUE as --task-options
    peg2d = ["T=150"]
    [thresholds]                        # optional: success, per task ("below": lower is better)
    reacher2d = { value = 0.05, below = true }
    [[variants]]                        # one per curve: a label, an algorithm, its settings
    label = "lqr"
    algo = "lqr"
    settings = { samples = 5 }          # as the algorithm's --ALGO.* options (nested: tables)
    paper = { peg2d = 80 }              # optional: the paper's samples to the threshold, per task
    [[variants]]                        # optional per variant: some of the tasks, a smaller budget
    label = "pilco"
    algo = "pilco"
    tasks = ["peg2d"]
    budget = 100
    [[variants]]                        # a planner that draws no samples (ilqg): a fixed number
    label = "ilqg"                      # of iterations, drawn as a horizontal line at its final
    algo = "ilqg"                       # metric
    iterations = 30

Everything in a SPEC is checked before any job starts: an unknown key, task, algorithm or
setting, or a value out of range, is one line (`InputError`). Every job runs into its own
run directory (`OUT/NAME/TASK/LABEL/sSEED`), so a sweep killed and started again with the
same command redoes only what is unfinished: a finished run is read, an unfinished one
resumes from its checkpoint. A run already there stands for its job only with the job's
settings (a variant whose settings changed fails its jobs, naming the difference, as `train`
refuses to resume another run), and a run grown past the job's budget is read up to it. A
planner's variant needs `iterations`: its runs draw no samples to count. A job that fails is recorded with its error (in the sweep's
`sweep.log`) and the others go on.

With `--keep DIR` each finished job's config.json and metrics.csv (kilobytes; not the
checkpoint) are copied to DIR/NAME/TASK/LABEL/sSEED, and a job whose run directory has no
checkpoint is read from there when the kept run is finished and has the job's settings, as
resuming compares them (`policysearch.archive`). A directory committed with a project (e.g.
docs/data/bench) so redraws a sweep's page on a fresh checkout without training, and a
changed variant's jobs alone are run again.

Jobs run as Ray tasks when Ray is installed (`pip install 'policysearch[ray]'`): on this
machine by default, or on a cluster with `--address auto` / `ray://HOST:PORT` (the run
directories must then be on storage every node sees; the metrics come back to the driver
either way). Without Ray, or with `--serial`, they run one after another in this process,
with the same results.
"""

from __future__ import annotations

import dataclasses
import io
import logging
import math
import re
import textwrap
import time
import tomllib
import traceback
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from policysearch import algos
from policysearch.config import MAX_ITERATIONS, MAX_SEED, TrainConfig
from policysearch.errors import InputError, PolicySearchError

X_COLUMNS = ("samples", "env_steps")
SPEC_KEYS = {"name", "tasks", "seeds", "budget", "x", "metric", "task_options", "thresholds", "variants"}
VARIANT_KEYS = {"label", "algo", "settings", "paper", "iterations", "tasks", "budget"}
RAY_HINT = "Ray is not installed; install it with: pip install 'policysearch[ray]'"


class SpecError(InputError):
    """A SPEC that cannot be run as written."""


@dataclasses.dataclass(frozen=True)
class Variant:
    label: str
    algo: str
    config: Any  # the algorithm's config dataclass, settings applied
    paper: dict[str, float]  # task -> the paper's samples to the threshold
    iterations: int | None = None  # a planner's fixed iterations (its x stays 0): a horizontal line
    tasks: tuple[str, ...] | None = None  # the SPEC's tasks this variant runs on (None: all of them)
    budget: int | None = None  # its own budget, below the SPEC's (None: the SPEC's)


@dataclasses.dataclass(frozen=True)
class Threshold:
    value: float
    below: bool = True  # success is metric <= value (else >= value)

    def reached(self, metric: float) -> bool:
        return bool(metric <= self.value) if self.below else bool(metric >= self.value)


@dataclasses.dataclass(frozen=True)
class Spec:
    name: str
    tasks: tuple[str, ...]
    seeds: tuple[int, ...]
    budget: int
    variants: tuple[Variant, ...]
    x: str = "samples"
    metric: str = "metric"
    task_options: dict[str, tuple[str, ...]] = dataclasses.field(default_factory=dict)
    thresholds: dict[str, Threshold] = dataclasses.field(default_factory=dict)


@dataclasses.dataclass(frozen=True)
class Job:
    task: str
    label: str
    seed: int
    out: Path
    config: TrainConfig  # iterations: grown to the budget by run_job
    budget: int
    x: str
    iterations: int | None = None  # run exactly these iterations instead (a planner)
    kept: Path | None = None  # where its config.json and metrics.csv are kept (read when its run is gone)

    @property
    def key(self) -> tuple[str, str, int]:
        return self.task, self.label, self.seed

    def finished(self, rows: list[dict]) -> bool:
        """Whether a run's metrics rows complete this job: its budget of x reached (a
        planner: its iterations run). Rows without a value of x never do."""
        if not rows:
            return False
        if self.iterations is not None:
            return len(rows) >= self.iterations
        return rows[-1].get(self.x) not in (None, "") and float(rows[-1][self.x]) >= self.budget

    def trim(self, rows: list[dict]) -> list[dict]:
        """The rows of the job itself: a run grown further (an earlier, larger budget) is cut at
        the first row that reaches the budget (a planner: after its iterations)."""
        if self.iterations is not None:
            return rows[:self.iterations]
        end = next((i for i, r in enumerate(rows) if float(r[self.x]) >= self.budget), len(rows) - 1)
        return rows[:end + 1]


# ----------------------------------------------------------------------------- the SPEC


def _settings(cls, values: dict, where: str):
    """cls(**values) with nested config dataclasses built from tables; an unknown key names
    the keys allowed."""
    if not isinstance(values, dict):
        raise SpecError(f"{where} must be a table of settings, got {values!r}")
    fields = {f.name: f for f in dataclasses.fields(cls)}
    kwargs = {}
    for key, value in values.items():
        name = key.replace("-", "_")
        if name not in fields:
            raise SpecError(f"{where}: unknown setting {key!r}; allowed: {', '.join(sorted(fields))}")
        default = fields[name].default
        if dataclasses.is_dataclass(default):
            value = _settings(type(default), value, f"{where}.{key}")
        elif isinstance(value, list):
            value = tuple(value)
        kwargs[name] = value
    try:
        return cls(**kwargs)
    except InputError as e:
        raise SpecError(f"{where}: {e}") from None
    except TypeError as e:
        raise SpecError(f"{where}: {e}") from None


def _need(d: dict, key: str, kind, where: str):
    if key not in d:
        raise SpecError(f"{where} needs {key!r}")
    value = d[key]
    if not isinstance(value, kind) or isinstance(value, bool) and kind is not bool:
        raise SpecError(f"{where}: {key} must be {getattr(kind, '__name__', kind)}, got {value!r}")
    return value


def parse_spec(data: dict, source: str = "SPEC") -> Spec:
    """A Spec from the SPEC's parsed TOML; every task, algorithm and setting checked."""
    unknown = set(data) - SPEC_KEYS
    if unknown:
        raise SpecError(f"{source}: unknown key {sorted(unknown)[0]!r}; allowed: {', '.join(sorted(SPEC_KEYS))}")
    name = _need(data, "name", str, source)
    if not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9._-]*", name):
        raise SpecError(f"{source}: name={name!r} must be letters, digits, '.', '_' or '-' (it names a directory)")
    task_ids = _parse_tasks(data, source)
    seeds = _need(data, "seeds", list, source)
    if not seeds or not all(isinstance(s, int) and not isinstance(s, bool) and 0 <= s <= MAX_SEED for s in seeds) \
            or len(set(seeds)) != len(seeds):
        raise SpecError(f"{source}: seeds must be a non-empty list of distinct integers in [0, 2**63 - 1], "
                        f"got {seeds!r}")
    budget = _need(data, "budget", int, source)
    if budget < 1:
        raise SpecError(f"{source}: budget must be >= 1, got {budget}")
    x = data.get("x", "samples")
    if x not in X_COLUMNS:
        raise SpecError(f"{source}: x={x!r} is not valid; allowed: {', '.join(X_COLUMNS)}")
    metric = data.get("metric", "metric")
    if not isinstance(metric, str) or not metric:
        raise SpecError(f"{source}: metric must be a metrics.csv column name, got {metric!r}")
    options = _parse_task_options(data.get("task_options", {}), task_ids, source)
    thresholds = _parse_thresholds(data.get("thresholds", {}), task_ids, source)
    raw = _need(data, "variants", list, source)
    if not raw:
        raise SpecError(f"{source}: variants must list at least one [[variants]] table")
    variants = [_parse_variant(v, f"{source}: variants[{i}]", task_ids, budget) for i, v in enumerate(raw)]
    labels = [v.label for v in variants]
    if len(set(labels)) != len(labels):
        raise SpecError(f"{source}: variant labels must be distinct, got {labels}")
    return Spec(name, tuple(task_ids), tuple(seeds), budget, tuple(variants), x, metric, options, thresholds)


def _parse_tasks(data: dict, source: str) -> list[str]:
    """The SPEC's task ids: a non-empty list of known, distinct tasks (not two names of one task)."""
    from policysearch import tasks

    task_ids = _need(data, "tasks", list, source)
    if not task_ids or not all(isinstance(t, str) for t in task_ids):
        raise SpecError(f"{source}: tasks must be a non-empty list of task ids")
    if len({_slug(t) for t in task_ids}) != len(task_ids):
        raise SpecError(f"{source}: tasks must be distinct (as directory names too), got {task_ids}")
    resolved = {}
    for t in task_ids:
        try:
            resolved.setdefault(tasks.resolve(t), []).append(t)
        except InputError as e:
            raise SpecError(f"{source}: {e}") from None
    same = next((names for names in resolved.values() if len(names) > 1), None)
    if same:
        raise SpecError(f"{source}: tasks {' and '.join(map(repr, same))} are the same task "
                        f"({tasks.resolve(same[0])}); name each task once")
    return task_ids


def _parse_task_options(options, task_ids: list[str], source: str) -> dict[str, tuple[str, ...]]:
    """task_options: per SPEC task a list of KEY=VALUE strings the task accepts."""
    from policysearch import tasks

    if not isinstance(options, dict) or set(options) - set(task_ids):
        raise SpecError(f"{source}: task_options must be a table keyed by the SPEC's tasks")
    for t, v in options.items():
        if not isinstance(v, list) or not all(isinstance(o, str) for o in v):
            raise SpecError(f"{source}: task_options.{t} must be a list of KEY=VALUE strings (e.g. [\"T=150\"]), "
                            f"got {v!r}")
    options = {t: tuple(v) for t, v in options.items()}
    for t, v in options.items():
        try:
            tasks.make(t, v)
        except InputError as e:
            raise SpecError(f"{source}: task_options.{t}: {e}") from None
    return options


def _parse_thresholds(raw, task_ids: list[str], source: str) -> dict[str, Threshold]:
    """thresholds: per SPEC task { value = NUMBER, below = true|false }."""
    if not isinstance(raw, dict):
        raise SpecError(f"{source}: thresholds must be a table keyed by the SPEC's tasks, got {raw!r}")
    thresholds = {}
    for t, th in raw.items():
        if t not in task_ids:
            raise SpecError(f"{source}: thresholds.{t} is not one of the SPEC's tasks ({', '.join(task_ids)})")
        if not isinstance(th, dict) or set(th) - {"value", "below"} or not _finite(th.get("value")) \
                or not isinstance(th.get("below", True), bool):
            raise SpecError(f"{source}: thresholds.{t} must be {{ value = NUMBER, below = true|false }} with a finite "
                            f"NUMBER, got {th!r}")
        thresholds[t] = Threshold(float(th["value"]), th.get("below", True))
    return thresholds


def _parse_variant(v, where: str, task_ids: list[str], budget: int) -> Variant:
    """One [[variants]] table: its label, algorithm, settings (checked against the algorithm's
    config), paper figures, and its own iterations, tasks or budget where given."""
    if not isinstance(v, dict):
        raise SpecError(f"{where}: must be a [[variants]] table, got {v!r}")
    if set(v) - VARIANT_KEYS:
        raise SpecError(f"{where}: unknown key {sorted(set(v) - VARIANT_KEYS)[0]!r}; allowed: "
                        f"{', '.join(sorted(VARIANT_KEYS))}")
    label = _need(v, "label", str, where)
    if not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9._+-]*", label):
        raise SpecError(f"{where}: label={label!r} must be letters, digits, '.', '_', '+' or '-'")
    try:
        entry = algos.entry(_need(v, "algo", str, where))
    except algos.UnknownAlgorithmError as e:
        raise SpecError(f"{where}: {e}") from None
    config = _settings(entry.config_cls, v.get("settings", {}), f"{where} ({label}).settings")
    paper = v.get("paper", {})
    if not isinstance(paper, dict) or not all(_finite(p) and p >= 0 for p in paper.values()):
        raise SpecError(f"{where}: paper must be a table of task = samples (numbers >= 0), got {paper!r}")
    if set(paper) - set(task_ids):
        raise SpecError(f"{where}: paper.{sorted(set(paper) - set(task_ids))[0]} is not one of the SPEC's tasks "
                        f"({', '.join(task_ids)})")
    iterations = v.get("iterations")
    if iterations is not None and (not isinstance(iterations, int) or isinstance(iterations, bool)
                                   or not 1 <= iterations <= MAX_ITERATIONS):
        raise SpecError(f"{where}: iterations must be an integer in [1, {MAX_ITERATIONS}], got {iterations!r}")
    only = v.get("tasks")
    if only is not None and (not isinstance(only, list) or not only or not all(isinstance(t, str) for t in only)
                             or set(only) - set(task_ids)):
        raise SpecError(f"{where}: tasks must list some of the SPEC's tasks ({', '.join(task_ids)}), got {only!r}")
    own = v.get("budget")
    if own is not None and (not isinstance(own, int) or isinstance(own, bool) or not 1 <= own <= budget):
        raise SpecError(f"{where}: budget must be an integer in [1, {budget}] (the SPEC's budget), got {own!r}")
    return Variant(label, entry.name, config, {t: float(p) for t, p in paper.items()}, iterations,
                   None if only is None else tuple(only), own)


def _finite(value) -> bool:
    """A TOML number (not a boolean) that is finite."""
    return isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)


def load_spec(path: str | Path) -> Spec:
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise SpecError(f"no SPEC file at {path}") from None
    except (OSError, UnicodeDecodeError) as e:
        raise SpecError(f"cannot read the SPEC {path}: {e}") from None
    except tomllib.TOMLDecodeError as e:
        raise SpecError(f"{path} is not valid TOML: {e}") from None
    return parse_spec(data, str(path))


def select(spec: Spec, tasks: tuple[str, ...] = (), variants: tuple[str, ...] = (),
           seeds: tuple[int, ...] = ()) -> Spec:
    """The SPEC cut to some of its tasks, variant labels and seeds (empty: all of them), in the
    SPEC's order. A name or seed the SPEC does not have is a SpecError naming the ones it has.
    Cutting by seed lets one sweep be shared by several processes or machines without
    touching the SPEC (each job's directory is the same either way). Each process's page shows
    its own cut: give each its own --write, and draw the whole sweep's page afterwards with the
    command uncut (its finished jobs are read, not run again)."""
    for kind, names, have in (("task", tasks, spec.tasks), ("variant", variants, [v.label for v in spec.variants]),
                              ("seed", seeds, spec.seeds)):
        unknown = [str(n) for n in names if n not in have]
        if unknown:
            raise SpecError(f"--{kind}s {' '.join(unknown)}: not a {kind} of the SPEC {spec.name} "
                            f"(it has: {', '.join(map(str, have))})")
    keep_tasks = tuple(t for t in spec.tasks if not tasks or t in tasks)
    keep = tuple(v for v in spec.variants if not variants or v.label in variants)
    keep_seeds = tuple(s for s in spec.seeds if not seeds or s in seeds)
    return dataclasses.replace(spec, tasks=keep_tasks, variants=keep, seeds=keep_seeds)


def _slug(task: str) -> str:
    """A task id as one directory name (gym:Hopper-v5 -> gym-Hopper-v5)."""
    return re.sub(r"[^A-Za-z0-9._-]+", "-", task).strip("-")


def jobs(spec: Spec, root: Path, keep: Path | None = None) -> list[Job]:
    """Every job of the sweep, in the order task, variant, seed; with `keep`, each one's data
    kept under keep/NAME/TASK/LABEL/sSEED (the layout of its run directory under `root`)."""
    out = []
    for task in spec.tasks:
        for v in spec.variants:
            if v.tasks is not None and task not in v.tasks:
                continue
            for seed in spec.seeds:
                where = Path(spec.name) / _slug(task) / v.label / f"s{seed}"
                run_dir = Path(root) / where
                cfg = TrainConfig(task=task, task_options=spec.task_options.get(task, ()), algo=v.algo,
                                  iterations=1, seed=seed, out=run_dir, algo_config=v.config)
                out.append(Job(task, v.label, seed, run_dir, cfg, v.budget or spec.budget, spec.x, v.iterations,
                               None if keep is None else Path(keep) / where))
    return out


# ----------------------------------------------------------------------------- running jobs


def _rows(metrics: Path, x: str) -> list[dict]:
    """A run's metrics rows; RunDirError when a row has no value of x (a damaged or foreign file)."""
    from policysearch.run import read_metrics

    return _with_x(read_metrics(metrics), metrics, x)


def _with_x(rows: list[dict], metrics: Path, x: str) -> list[dict]:
    """rows (read from `metrics`) when every one has a value of x; else RunDirError naming the file."""
    from policysearch.rundir import RunDirError

    if any(r.get(x) in (None, "") for r in rows):
        raise RunDirError(f"{metrics} has rows without a value of {x}; the run directory is damaged (start it over "
                          f"with a new --out, or delete it)")
    return rows


def grow(config: TrainConfig, budget: float, x: str = "samples", chunk: int | None = None) -> list[dict]:
    """The run of `config` (its `out`) grown to at least `budget` of column x; returns its
    metrics rows. Iterations are added (the run resumes) by the latest iteration's share of x
    (one iteration first, to measure it), at most `chunk` at a time when given (an iteration's
    share may grow, as episodes lengthen). A run that already has the budget is read, not
    trained; a run already there must have config's settings (`run.check_same_run`).

    Raises:
      RuntimeError: a call added no iteration.
      SpecError: the budget needs more than MAX_ITERATIONS, or an iteration drew no x (a planner).
      ConfigMismatchError, RunDirError: the run already there is another run, or is damaged.
    """
    from rich.console import Console

    from policysearch.run import check_same_run, train

    metrics = Path(config.out) / "metrics.csv"
    rows = _rows(metrics, x) if metrics.exists() else []
    if rows:  # a run already there is this job's only with the job's settings, finished or not
        check_same_run(config)
    while not rows or float(rows[-1][x]) < budget:
        done = float(rows[-1][x]) if rows else 0.0
        per = float(rows[-1][x]) - float(rows[-2][x]) if len(rows) > 1 else done
        if rows and per <= 0:  # the latest iteration drew none (e.g. env_steps of rollouts all diverged at once)
            per = done / len(rows)  # the run's own mean share
        if rows and per <= 0:
            raise SpecError(f"the run in {config.out} drew no {x} in its iteration {len(rows)} ({config.algo} may be a "
                            f"planner): give its variant `iterations` in the SPEC instead of a budget")
        more = max(1, math.ceil((budget - done) / per)) if rows else 1
        if len(rows) + more > MAX_ITERATIONS:
            raise SpecError(f"a budget of {budget:,.0f} {x} needs about {len(rows) + more:,} iterations at "
                            f"{per:,g} {x} per iteration; at most {MAX_ITERATIONS:,} are allowed: lower the budget")
        more = more if chunk is None else min(chunk, more)
        train(dataclasses.replace(config, iterations=len(rows) + more), console=Console(file=io.StringIO()))
        new = _rows(metrics, x)
        if len(new) <= len(rows):  # nothing was added: the run cannot grow
            raise RuntimeError(f"the run in {config.out} did not grow past iteration {len(rows)}")
        rows = new
    return rows


def run_job(job: Job) -> dict:
    """The job's run grown to its budget: iterations are added (the run resumes) by the
    latest iteration's share of `x` until the run has the budget; a finished run is read.
    With `job.kept`: a job whose run directory has no checkpoint is read from its kept data
    when that is finished and has the job's settings (`archive.kept_rows`), and a job run here
    is kept there once finished (`archive.keep`).
    Returns {"key", "status": "done" | "failed", "rows" (metrics rows), "error", "seconds",
    "kept" (read from the kept data)}."""
    import jax
    from rich.console import Console

    import policysearch
    from policysearch import archive
    from policysearch.run import check_same_run, read_metrics, train

    policysearch.enable_compilation_cache()
    t0 = time.perf_counter()
    metrics = job.out / "metrics.csv"
    try:
        rows = None if job.kept is None else archive.kept_rows(job.config, job.kept, job.finished)
        if rows is not None:
            rows = _with_x(rows, job.kept / "metrics.csv", job.x)  # checked as a run's own rows are
            return {"key": job.key, "status": "done", "rows": job.trim(rows), "error": "",
                    "seconds": time.perf_counter() - t0, "kept": True}
        if job.iterations is not None:  # a planner: its iterations, not a budget of samples
            rows = read_metrics(metrics) if metrics.exists() else []
            if rows:
                check_same_run(job.config)
            if len(rows) < job.iterations:
                train(dataclasses.replace(job.config, iterations=job.iterations), console=Console(file=io.StringIO()))
                rows = read_metrics(metrics)
        else:
            rows = grow(job.config, job.budget, job.x)
        if job.kept is not None:
            archive.keep(job.out, job.kept)
        return {"key": job.key, "status": "done", "rows": job.trim(rows), "error": "",
                "seconds": time.perf_counter() - t0, "kept": False}
    except Exception as e:  # noqa: BLE001 (a failed job is recorded; the sweep goes on)
        # the project's own errors say what was wrong in their message; anything else is a bug: its type too
        last = str(e) if isinstance(e, PolicySearchError) else traceback.format_exception_only(type(e), e)[-1].strip()
        return {"key": job.key, "status": "failed", "rows": [], "error": last, "seconds": time.perf_counter() - t0,
                "kept": False}
    finally:
        # A worker runs job after job: each one's compiled programs would stay mapped in the
        # process (a few regions each; Linux allows 65,530) and are released here instead.
        jax.clear_caches()


def _kept_finished(job: Job) -> bool:
    """Whether the job's kept data stands for it (`archive.kept_rows`); a damaged kept file
    counts as none here, so that it fails its own job when run (`run_job`), not the sweep."""
    from policysearch import archive, rundir

    if job.kept is None:
        return False
    try:
        return archive.kept_rows(job.config, job.kept, job.finished) is not None
    except rundir.RunDirError:
        return False


def check_jobs(job_list: list[Job], source: str, metric: str | None = None, memory: bool = True) -> None:
    """What `train` checks before its first iteration (the task made, the algorithm's needs and
    settings, with `memory` an iteration's memory here), once per task and variant, before any
    job starts: a SPEC that would fail in every seed of a job fails here instead, naming the
    task and the variant. The memory of a job that has started (its checkpoint exists) was
    checked when it started and is not checked again, nor that of a job whose kept data is
    there (`Job.kept`), so that a finished sweep redraws its page on a busy machine. With
    `metric`, also that some job writes that column.

    Raises:
      SpecError: naming the SPEC, the task, the variant and what `train` would have said.
    """
    from policysearch.run import metrics_columns, preflight

    seen, columns = set(), set()
    for job in job_list:
        key = (job.task, job.label)
        if key in seen:
            continue
        seen.add(key)
        try:
            started = (job.out / "checkpoint.npz").is_file() or _kept_finished(job)
            algo, task = preflight(job.config, memory=memory and not started)
        except InputError as e:
            raise SpecError(f"{source}: task {job.task}, variant {job.label}: {e}") from None
        columns.update(metrics_columns(algo, job.config.algo_config, task))
    if metric is not None and columns and metric not in columns:
        raise SpecError(f"{source}: metric={metric!r} is not a column any job writes; allowed: "
                        f"{', '.join(sorted(c for c in columns if not c.startswith(('time/', 'wall_s'))))}")


def _make_dir(path: Path, what: str) -> None:
    """Creates path (and its parents); one line naming `what` when it cannot be a directory."""
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise InputError(f"{what}: cannot make the directory {str(path)!r} ({e.strerror or type(e).__name__})") \
            from None


def _ray():
    try:
        import ray
    except ImportError:
        return None
    return ray


def execute(job_list: list[Job], address: str | None = None, serial: bool = False, progress=None) -> list[dict]:
    """Every job's result (run_job's dict), in job order: as Ray tasks when Ray is installed
    (and not `serial`), one CPU each, on the local machine or at `address`; else in this
    process one after another. progress(result) is called as each finishes."""
    ray = None if serial else _ray()
    if ray is None and address is not None:
        raise InputError(f"--address {address} needs Ray. {RAY_HINT}")
    progress = progress or (lambda result: None)
    if ray is None:
        results = []
        for job in job_list:
            results.append(run_job(job))
            progress(results[-1])
        return results
    started_here = not ray.is_initialized()
    if started_here:
        try:
            ray.init(address=address, include_dashboard=False, log_to_driver=False, logging_level=logging.WARNING)
        except Exception as e:  # noqa: BLE001 (Ray's own errors: no cluster there, a malformed address, ...)
            where = f"--address {address}" if address else "a local Ray instance"
            first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
            raise InputError(f"{where}: Ray could not start or connect: {first}") from None
    try:
        remote = ray.remote(num_cpus=1, max_retries=0)(run_job)
        pending = {remote.remote(job): i for i, job in enumerate(job_list)}
        results: list[dict | None] = [None] * len(job_list)
        while pending:
            ready, _ = ray.wait(list(pending), num_returns=1)
            for ref in ready:
                i = pending.pop(ref)
                try:
                    results[i] = ray.get(ref)
                except Exception as e:  # noqa: BLE001 (a worker that died: the job failed)
                    results[i] = {"key": job_list[i].key, "status": "failed", "rows": [],
                                  "error": f"{type(e).__name__}: {str(e).splitlines()[0] if str(e) else ''}",
                                  "seconds": float("nan"), "kept": False}
                progress(results[i])
        return results  # type: ignore[return-value]
    finally:
        if started_here:
            ray.shutdown()


# ----------------------------------------------------------------------------- the results


def curve(rows: list[dict], x: str, metric: str) -> tuple[np.ndarray, np.ndarray]:
    """(x [n], metric [n]) of a run's rows where the metric was measured (non-empty)."""
    pts = [(float(r[x]), float(r[metric])) for r in rows if r.get(metric) not in (None, "")]
    if not pts:
        return np.zeros(0), np.zeros(0)
    a = np.asarray(pts)
    return a[:, 0], a[:, 1]


def on_grid(xs: np.ndarray, ys: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """The latest measurement at or before each grid point (nan before the first)."""
    idx = np.searchsorted(xs, grid, side="right") - 1
    return np.where(idx >= 0, ys[np.clip(idx, 0, None)], np.nan)


def to_threshold(rows: list[dict], x: str, metric: str, th: Threshold) -> float:
    """The first x at which the metric reached the threshold (nan: never)."""
    for xv, yv in zip(*curve(rows, x, metric)):
        if np.isfinite(yv) and th.reached(yv):
            return float(xv)
    return float("nan")


def median_hit(hits: list[float]) -> float:
    """The median over seeds of each one's x to the threshold (`to_threshold`; nan: never
    reached), a seed that never reached it counting as beyond every one that did; inf when
    most seeds never reached it (or there are none)."""
    reached = [h for h in hits if np.isfinite(h)]
    if len(reached) * 2 <= len(hits) or not hits:
        return float("inf")
    return float(np.median([h if np.isfinite(h) else np.inf for h in hits]))


def _fmt(v: float) -> str:
    return "-" if not np.isfinite(v) else f"{v:,.0f}" if abs(v) >= 100 else f"{v:.3g}"


def _metric_label(task: str, spec: Spec) -> str:
    """The figure's y label: the task's own metric name for the columns that hold it."""
    if spec.metric not in ("metric", "policy/train_metric", "policy/test_metric"):
        return spec.metric
    from policysearch import tasks

    try:
        name = tasks.make(task, spec.task_options.get(task, ())).metric_name
    except Exception:  # noqa: BLE001 (a label is not worth failing a page for)
        return spec.metric
    return name if spec.metric == "metric" else f"{name}, network ({spec.metric.split('_')[0].split('/')[1]})"


PLANNER_STYLES = ("--", "-.", ":")
"""The line styles of a figure's planners (horizontal lines at their final metric), in turn."""


def _variant_color(index: int, count: int):
    """The colour of the index-th of a SPEC's count variants: matplotlib's tab10 up to 10
    variants, tab20 up to 20, then evenly spaced hues."""
    from matplotlib import colormaps

    if count <= 10:
        return colormaps["tab10"](index)
    if count <= 20:
        return colormaps["tab20"](index)
    return colormaps["hsv"](index / count)


def page(spec: Spec, results: list[dict], img_dir: Path, img_link: str) -> list[str]:
    """The markdown of the sweep: per task a figure (median and interquartile band over seeds
    per variant, metric against x) and a table (samples to the threshold, final metric)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    by_key = {tuple(r["key"]): r for r in results}
    img_dir.mkdir(parents=True, exist_ok=True)
    grid = f"{len(spec.tasks)} task(s) x {len(spec.variants)} variant(s) x {len(spec.seeds)} seed(s)"
    count = sum(len(spec.seeds) for t in spec.tasks for v in spec.variants if v.tasks is None or t in v.tasks)
    if count != len(spec.tasks) * len(spec.variants) * len(spec.seeds):
        grid = f"{count} jobs ({grid}, some variants on some of the tasks only)"
    own = [f"{v.label} {v.budget:,}" for v in spec.variants if v.budget is not None]
    lines = [f"# Sweep `{spec.name}`", "",
             f"{grid}, {spec.budget:,} {spec.x} per job" + (f" (but {', '.join(own)})" if own else "")
             + f"; `{spec.metric}` against {spec.x}, median and interquartile range over seeds.", ""]
    for task in spec.tasks:
        th = spec.thresholds.get(task)
        fig, ax = plt.subplots(figsize=(6, 3.6))
        head = ["variant", "seeds done", f"final {spec.metric}, median (IQR)"]
        if th:
            head += [f"{spec.x} to {'<=' if th.below else '>='} {th.value:g}, median (reached)", "paper"]
        table = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        planners = 0
        for index, v in enumerate(spec.variants):
            if v.tasks is not None and task not in v.tasks:
                continue
            color = _variant_color(index, len(spec.variants))  # a variant's colour is the same on every task
            res = [by_key.get((task, v.label, s)) for s in spec.seeds]
            done = [r for r in res if r and r["status"] == "done"]
            curves = [curve(r["rows"], spec.x, spec.metric) for r in done]
            curves = [c for c in curves if c[0].size]
            finals = [c[1][-1] for c in curves]
            if curves and v.iterations is not None:  # a planner: its final metric across the figure
                ax.axhline(float(np.median(finals)), color=color, linewidth=1.5, label=f"{v.label} (planner)",
                           linestyle=PLANNER_STYLES[planners % len(PLANNER_STYLES)])
                planners += 1
            elif curves:
                grid = np.unique(np.concatenate([c[0] for c in curves]))
                ys = np.stack([on_grid(*c, grid) for c in curves])
                with warnings.catch_warnings():  # a grid point no seed has reached yet: nan
                    warnings.simplefilter("ignore", RuntimeWarning)
                    med, lo, hi = (np.nanpercentile(ys, q, axis=0) for q in (50, 25, 75))
                ax.plot(grid, med, label=v.label, color=color)
                ax.fill_between(grid, lo, hi, color=color, alpha=0.2, linewidth=0)
            q = np.nanpercentile(finals, [50, 25, 75]) if finals else [np.nan] * 3
            row = [v.label, f"{len(done)} of {len(spec.seeds)}", f"{_fmt(q[0])} ({_fmt(q[1])} to {_fmt(q[2])})"]
            if th and v.iterations is not None:
                reached = [f for f in finals if np.isfinite(f) and th.reached(f)]
                row += [f"planner, no samples: {'reached' if len(reached) * 2 > len(finals) else 'not reached'} "
                        f"({len(reached)} of {len(finals)})", _fmt(v.paper.get(task, float("nan")))]
            elif th:
                hits = [to_threshold(r["rows"], spec.x, spec.metric, th) for r in done]
                hit, reached = median_hit(hits), sum(np.isfinite(h) for h in hits)
                row += [f"{_fmt(hit) if np.isfinite(hit) else 'not reached'} ({reached} of {len(hits)})",
                        _fmt(v.paper.get(task, float("nan")))]
            table.append("| " + " | ".join(row) + " |")
        if th:
            ax.axhline(th.value, color="grey", linestyle=":", linewidth=1)
        ax.set_xlabel(spec.x)
        ax.set_ylabel(textwrap.fill(_metric_label(task, spec), 40))  # a long task metric name on two lines
        ax.set_title(task)
        if ax.get_legend_handles_labels()[0]:  # none when every job of the task failed
            ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0)  # beside the curves
        fig.tight_layout()
        name = f"{spec.name}-{_slug(task)}.png"
        fig.savefig(img_dir / name, dpi=110, bbox_inches="tight")
        plt.close(fig)
        lines += [f"## {task}", "", f"![{task}]({img_link}/{name})", ""] + table + [""]
    failed = [r for r in results if r["status"] == "failed"]
    if failed:
        lines += ["## Failed jobs", ""] + [f"- {r['key'][0]} / {r['key'][1]} / seed {r['key'][2]}: {r['error']}"
                                            for r in failed] + [""]
    waiting = [r for r in results if r["status"] not in ("done", "failed")]  # e.g. a page made before they ran
    if waiting:
        lines += ["## Not run yet", "", ", ".join(f"{r['key'][0]} / {r['key'][1]} / seed {r['key'][2]}"
                                                  for r in waiting), ""]
    return lines


def sweep(cfg, console=None) -> list[dict]:
    """`policysearch bench`: the SPEC's jobs (skipping what is finished), the sweep's log, and
    its results page. Raises RunError after writing the page if any job failed."""
    from rich.console import Console

    from policysearch.errors import RunError
    from policysearch.rundir import write_text

    console = console or Console()
    if cfg.serial and cfg.address is not None:
        raise InputError(f"--serial runs the jobs in this process and --address {cfg.address} sends them to a Ray "
                         "cluster: give one of them")
    ray = None if cfg.serial else _ray()
    if cfg.address is not None and ray is None:
        raise InputError(f"--address {cfg.address} needs Ray. {RAY_HINT}")
    spec = select(load_spec(cfg.spec), tuple(cfg.tasks), tuple(cfg.variants), tuple(cfg.seeds))
    job_list = jobs(spec, cfg.out, cfg.keep)
    if not job_list:
        raise SpecError(f"the SPEC {spec.name} runs none of the variants {' '.join(v.label for v in spec.variants)} "
                        f"on the tasks {' '.join(spec.tasks)}")
    root = Path(cfg.out) / spec.name
    out = Path(cfg.write) if cfg.write else root / "results.md"
    if out.is_dir():
        raise InputError(f"--write {out} is a directory; give the page's file, e.g. --write {out / 'results.md'}")
    _make_dir(root, f"--out {cfg.out}")  # both checked before any job runs
    _make_dir(out.parent / "img", f"--write {out}")
    if cfg.keep is not None:
        _make_dir(Path(cfg.keep), f"--keep {cfg.keep}")
    mode = "in this process" if ray is None else f"as Ray tasks ({cfg.address or 'this machine'})"
    console.print(f"sweep {spec.name}: {len(job_list)} jobs {mode}, into {root}")
    log = root / "sweep.log"
    count = {"n": 0}

    def progress(result):
        count["n"] += 1
        task, label, seed = result["key"]
        status = result["status"] if result["status"] == "done" else f"FAILED: {result['error']}"
        status += " (read from --keep)" if result.get("kept") else ""
        line = f"[{count['n']}/{len(job_list)}] {task} {label} seed {seed}: {status} ({result['seconds']:.0f} s)"
        console.print(line)
        with open(log, "a") as f:
            f.write(time.strftime("%Y-%m-%d %H:%M:%S ") + line + "\n")

    # memory only where the jobs run here: a cluster's workers are not this machine
    check_jobs(job_list, str(cfg.spec), spec.metric, memory=cfg.address is None)
    results = execute(job_list, cfg.address, cfg.serial, progress)
    rows = [row for r in results for row in r["rows"]]
    if rows and not any(spec.metric in row for row in rows):  # (known only once a job has written its columns)
        raise SpecError(f"{cfg.spec}: metric={spec.metric!r} is not a column of the jobs' metrics.csv; they have: "
                        f"{', '.join(sorted(set().union(*rows)))}")
    img = out.parent / "img"
    write_text(out, "\n".join(page(spec, results, img, "img")) + "\n")
    console.print(f"wrote {out}")
    failed = [r for r in results if r["status"] != "done"]
    if failed:
        raise RunError(f"{len(failed)} of {len(results)} jobs failed (their errors: {log})")
    return results
