"""The training loop: collection, algorithm steps, logging, checkpoints, plots.

The loop knows no algorithm: it asks the chosen one (`policysearch.algos`) for its state,
its data (`collect`), its step, its metric columns, its headline columns and its curves.

A run directory holds
- `config.json`: the resolved configuration (the chosen algorithm's settings under its name);
- `metrics.csv`: one row per iteration, `iteration, samples, env_steps, wall_s`, then the
  algorithm's columns, then the runner's timings;
- `checkpoint.npz` + `checkpoint.json`: the algorithm state after the last
  completed iteration (a killed run resumes from it and loses nothing);
- `learning_curve.png`.
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import io
import json
import logging
import math
import signal
import time
from pathlib import Path
from typing import Any

import jax
import numpy as np
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from policysearch import algos, checkpoint, rundir, tasks
from policysearch.arrays import nanmean
from policysearch.config import EvalConfig, RenderConfig, TrainConfig
from policysearch.errors import InputError, RunError
from policysearch.plotting import plot_learning_curve
from policysearch.sampler import episode_metric, make_sampler

__all__ = ["TrainConfig", "RenderConfig", "RunError", "train", "preflight", "render", "read_metrics",
           "metric_columns_equal", "config_from_dict", "resolved_config", "config_differences", "COLUMNS"]

COLUMNS = ("iteration", "samples", "env_steps", "wall_s")
"""The runner's leading columns of metrics.csv; the algorithm's columns follow."""

RUNNER_TIMINGS = ("time/sample_s", "time/eval_s")
"""The runner's own timing columns, after the algorithm's: collection and evaluation."""

TIMING_PREFIXES = ("wall_s", "time/")
"""Columns that measure time and so differ between otherwise identical runs."""


class ConfigMismatchError(InputError):
    """A run directory holds a run with other settings."""


def config_from_dict(d: dict) -> TrainConfig:
    """Rebuilds a TrainConfig from its config.json (keys that are not fields are ignored)."""
    entry = algos.entry(d.get("algo", TrainConfig.algo))
    cfg = _dataclass_from_dict(TrainConfig, d)  # algo_config is not a key: it comes from the section
    if entry.section in d:
        cfg = dataclasses.replace(cfg, algo_config=_dataclass_from_dict(entry.config_cls, d[entry.section],
                                                                             f"{entry.section}."))
    return cfg


def _dataclass_from_dict(cls, d: dict, where: str = ""):
    """cls(**d) with nested config dataclasses rebuilt too, paths as Path and JSON lists as tuples.

    Raises:
      TypeError: naming the section (`where`) that is not a JSON object.
    """
    if not isinstance(d, dict):
        raise TypeError(f"{where.rstrip('.') or 'the configuration'} is {json.dumps(d)}, not an object of settings")
    kwargs = {}
    for f in dataclasses.fields(cls):
        if f.name not in d:
            continue
        value = d[f.name]
        if dataclasses.is_dataclass(f.default):
            value = _dataclass_from_dict(type(f.default), value, f"{where}{f.name}.")
        elif isinstance(f.default, Path):
            value = Path(value)
        elif isinstance(value, list):
            value = tuple(value)
        kwargs[f.name] = value
    return cls(**kwargs)


def resolved_config(cfg: TrainConfig, task=None) -> dict:
    """The run's config as JSON data: the common settings, the chosen algorithm's under its
    name, the task id resolved to its version and, under "task_config", every setting of the
    task as built (defaults and --task-options)."""
    d = _jsonable(dataclasses.asdict(cfg))
    d[algos.entry(cfg.algo).section] = d.pop("algo_config")
    d["task"] = tasks.resolve(cfg.task)
    config = getattr(task, "config", None)
    if dataclasses.is_dataclass(config):
        d["task_config"] = _jsonable(dataclasses.asdict(config))
    return d


def _jsonable(x):
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, Path):
        return str(x)
    return x


IGNORED_ON_RESUME = ("iterations", "out", "resume", "task_options")
"""Settings a resumed run may change: its length, its path, and the task options as typed
(the task compares as built, under task_config)."""


def _task_defaults(task_name: str) -> dict:
    """The task's own default config (`tasks.default_config`: what it builds without options,
    e.g. peg2d's ramp) as config.json writes it: a task option added after a run started
    compares as that default. {} for a task without a config."""
    try:
        config = tasks.default_config(task_name)
    except InputError:  # a config that cannot be made without options: no defaults to assume
        return {}
    return _jsonable(dataclasses.asdict(config)) if dataclasses.is_dataclass(config) else {}


def _differences(saved: dict, new: dict, prefix: str = "", defaults: dict | None = None) -> list[str]:
    """'key: old -> new' for every setting that differs (nested keys dotted). A setting the
    saved config lacks (it was added to the library after the run started) is no difference
    when the new config holds its default (`defaults`, the same layout), which behaves as the
    run did."""
    out = []
    defaults = defaults or {}
    for k in sorted(set(saved) | set(new)):
        if not prefix and k in IGNORED_ON_RESUME:
            continue
        a, b = saved.get(k, "(unset)"), new.get(k, "(unset)")
        if isinstance(a, dict) and isinstance(b, dict):
            sub = defaults.get(k) if isinstance(defaults.get(k), dict) else {}
            out += _differences(a, b, f"{prefix}{k}.", sub)
        elif a == "(unset)" and k in defaults and defaults[k] == b:
            continue
        elif a != b:
            out.append(f"{prefix}{k}: {a} -> {b}")
    return out


def config_differences(cfg: TrainConfig, saved: dict, task=None) -> list[str]:
    """'key: old -> new' for every setting in which `cfg` differs from a run's saved
    config.json (`saved`), as resuming compares them: the length, path and typed task options
    aside, and a setting the saved config lacks being no difference while `cfg` holds its
    default. [] when `cfg` would continue that run. `task`: `cfg`'s task, when already made."""
    task = preflight(cfg, memory=False)[1] if task is None else task
    section = algos.entry(cfg.algo).section
    defaults = {section: resolved_config(dataclasses.replace(cfg, algo_config=None), task)[section],
                "task_config": _task_defaults(cfg.task)}
    return _differences(saved, resolved_config(cfg, task), defaults=defaults)


TEXT_COLUMNS = frozenset({"events"})
"""The metrics columns that hold text; every other cell is a number or empty (not measured)."""


def read_metrics(path: Path) -> list[dict]:
    """The rows of a metrics.csv (as strings); RunDirError naming it when it cannot be read or
    a cell outside TEXT_COLUMNS is neither empty nor a number (an edited or foreign file, which
    would otherwise fail later, in a plot or a sweep's page)."""
    text = rundir.read_text(path, "the metrics file")
    try:
        rows = list(csv.DictReader(io.StringIO(text, newline="")))
    except csv.Error as e:
        raise rundir.RunDirError(f"{path} is not a readable CSV file ({e}); the run directory is damaged") from None
    for line, row in enumerate(rows, start=2):
        for key, value in row.items():
            if key is None or key in TEXT_COLUMNS or value in (None, ""):
                continue  # cut or extra cells: the resume check names them
            try:
                float(value)
            except ValueError:
                raise rundir.RunDirError(f"{path}, line {line}: column {key!r} holds {value[:40]!r}, not a number; "
                                         "the run directory is damaged") from None
    return rows


def _write_metrics(path: Path, columns: list[str], rows: list[dict]) -> None:
    """Rewrites metrics.csv with every row, atomically (a killed run keeps the old file)."""
    buf = io.StringIO(newline="")
    w = csv.DictWriter(buf, fieldnames=columns, extrasaction="ignore")
    w.writeheader()
    w.writerows(rows)
    rundir.write_text(path, buf.getvalue())


def capabilities(task) -> frozenset[str]:
    """What a task offers an algorithm (see algos.CAPABILITIES): the project's own tasks a
    differentiable cost (and minus it as a reward) and a MuJoCo model; Gymnasium tasks
    rewards and a model."""
    if isinstance(task, tasks.Task):
        return frozenset({"cost", "reward", "model"})
    return frozenset({"reward", "model"})


def _check_task(algo: algos.Algorithm, task) -> None:
    missing = algo.needs - capabilities(task)
    if missing:
        what = {"cost": "a differentiable cost l(x, u, t)", "reward": "per-step rewards", "model": "a MuJoCo model"}
        valid = ", ".join(tasks.names()) if "cost" in missing else "the task suite or gym:<id>"
        raise InputError(f"algorithm {algo.name!r} needs a task with {' and '.join(what[m] for m in sorted(missing))}; "
                         f"{task.id} has none; valid tasks for it: {valid}")


RUN_FILES = ("config.json", "metrics.csv", "checkpoint.npz", "checkpoint.json", "learning_curve.png")
"""The files a run writes in its directory (each atomically; none may be a symbolic link)."""


class Interrupted(KeyboardInterrupt):
    """Ctrl-C during a run; the message says what is saved."""


_ACTIVE: dict = {"out": None, "saved": 0, "target": 0, "deferring": False, "pending": 0}
"""The run in progress in this process (its directory and the iterations in its checkpoint),
for `interrupt_message`; whether an interruption must wait (`defer_interrupt`)."""


class _ConsoleHandler(logging.Handler):
    def __init__(self, console: Console):
        super().__init__(logging.INFO)
        self.console = console

    def emit(self, record: logging.LogRecord) -> None:
        self.console.print(record.getMessage(), style="dim", markup=False, highlight=False)


@contextlib.contextmanager
def _progress_logged(console: Console):
    """The library's progress messages (INFO on the `policysearch` logger) on the console."""
    logger = logging.getLogger("policysearch")
    handler, level = _ConsoleHandler(console), logger.level
    logger.addHandler(handler)
    if logger.getEffectiveLevel() > logging.INFO:
        logger.setLevel(logging.INFO)
    try:
        yield
    finally:
        logger.removeHandler(handler)
        logger.setLevel(level)


@contextlib.contextmanager
def _interrupts_deferred():
    """Inside the block an interrupt handler that asks `defer_interrupt` waits; the deferred
    signal (SIGINT or SIGTERM) is raised again when the block ends. Python runs signal
    handlers in the main thread between bytecodes, whichever thread the signal reached, so
    this holds where masking the signal in one thread does not (JAX and the sampler run
    threads of their own)."""
    _ACTIVE.update(deferring=True, pending=0)
    try:
        yield
    finally:
        pending = _ACTIVE["pending"]
        _ACTIVE.update(deferring=False, pending=0)
        if pending:
            signal.raise_signal(pending)  # the signal that was deferred (SIGINT or SIGTERM)


def defer_interrupt(signum: int = signal.SIGINT) -> bool:
    """For a SIGINT or SIGTERM handler: True (and the signal is remembered) while a checkpoint
    and the count that reports it are being written together; the handler then returns at
    once, and the signal is raised again when the write is done."""
    if _ACTIVE["deferring"]:
        _ACTIVE["pending"] = signum
        return True
    return False


def interrupt_message() -> str:
    """What an interruption now leaves: which iterations are saved where."""
    out, saved = _ACTIVE["out"], _ACTIVE["saved"]
    if out is None:
        return "interrupted"
    if saved == 0:
        return f"interrupted before iteration 1 completed; nothing was saved in {out}"
    done = "iteration 1 is saved" if saved == 1 else f"iterations 1-{saved} are saved"
    if saved >= _ACTIVE["target"]:
        return f"interrupted after the last iteration; {done} in {out}: the run is complete"
    return f"interrupted; {done} in {out}; rerun the same command to resume"


def train(cfg: TrainConfig, console: Console | None = None) -> Path:
    """Runs (or resumes) training; returns the run directory.

    The run holds a lock on its directory (a second run on it is refused), writes every
    file atomically, and refuses a directory that holds another run's results without a
    checkpoint to resume from (start over with resume=False).

    Raises:
      InputError: a bad task, configuration or run directory (one line, nothing written).
      RunError: the algorithm cannot go on (the last completed iteration is saved).
      Interrupted: Ctrl-C (a KeyboardInterrupt saying what is saved).
    """
    console = console or Console()
    algo, task = preflight(cfg)
    out = rundir.make(cfg.out)
    for name in RUN_FILES:
        rundir.check_regular(out / name)
    with rundir.lock(out):
        rundir.remove_temporaries(out, RUN_FILES)  # left by a run killed mid-write
        _ACTIVE.update(out=out, saved=0)
        try:
            return _train_locked(cfg, algo, task, out, console)
        finally:
            _ACTIVE.update(out=None, saved=0)


def metrics_columns(algo: algos.Algorithm, algo_cfg, task) -> list[str]:
    """The columns of a run's metrics.csv, in order: the counters, the algorithm's, its events,
    the runner's timings."""
    columns = list(COLUMNS) + [c for c in algo.columns(algo_cfg, task) if c not in COLUMNS]
    if "events" not in columns:
        columns.append("events")
    return columns + [c for c in RUNNER_TIMINGS if c != "time/eval_s" or algo.evaluate is not None]


def check_same_run(cfg: TrainConfig, task=None) -> None:
    """Raises ConfigMismatchError unless the run in cfg.out has cfg's settings (its config.json
    as resuming compares them, `config_differences`), RunDirError when it has no readable
    config.json. `task`: cfg's task, when already made."""
    out = Path(cfg.out)
    saved = _read_config(out / "config.json", "resume from")
    task = preflight(cfg, memory=False)[1] if task is None else task
    diff = config_differences(cfg, saved, task)
    if diff:
        was, now = str(saved.get("task", "")), str(resolved_config(cfg, task).get("task", ""))
        if was != now and tasks.unversioned(was) == tasks.unversioned(now):  # a newer version of its task
            raise ConfigMismatchError(f"{out} holds a run of {was}, and --task {cfg.task} is now {now}; pass "
                                      f"--task {was} to resume it (or a new --out to start one on {now})")
        raise ConfigMismatchError(
            f"{out} holds a run with a different configuration ({'; '.join(diff)}); pass a new --out or "
            "--no-resume to start over in it"
        )


def _train_locked(cfg: TrainConfig, algo: algos.Algorithm, task, out: Path, console: Console) -> Path:
    algo_cfg = cfg.algo_config
    resolved = resolved_config(cfg, task)
    ckpt = out / "checkpoint"
    metrics_path = out / "metrics.csv"
    columns = metrics_columns(algo, algo_cfg, task)
    state, rows, wall = _start(cfg, algo, task, out, console)
    # metrics.csv first: a run killed between the two writes has no rows and no checkpoint,
    # which the next run may start over in (see _refuse_results_without_checkpoint).
    _write_metrics(metrics_path, columns, rows)
    rundir.write_text(out / "config.json", json.dumps(resolved, indent=2))
    console.print(_config_table(resolved))

    sampler = make_sampler(cfg.sampler)
    headline = algo.headline(algo_cfg, task)
    start = int(state.iteration)
    if start >= cfg.iterations:
        console.print(f"{out} has completed {start} iterations (--iterations {cfg.iterations}): nothing to run")
    progress = Progress(
        TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
        TextColumn("{task.fields[status]}"), TimeElapsedColumn(), console=console,
    )
    _ACTIVE.update(saved=start, target=cfg.iterations)  # iterations in the checkpoint, and to run
    try:
        with progress:
            bar = progress.add_task(f"{task.id} {cfg.algo}", total=cfg.iterations, completed=start, status="")
            for it in range(start, cfg.iterations):
                t0 = time.perf_counter()
                state, row = _iteration(algo, algo_cfg, task, state, sampler, it, ckpt)
                wall += time.perf_counter() - t0
                row["wall_s"] = round(wall, 4)
                rows.append(row)
                _save(ckpt, state, wall, task, metrics_path, columns, rows)
                status = "  ".join(f"{label} {_number(row.get(col))}" for label, col in headline)
                if row.get("events"):
                    status += f"  [yellow]{row['events']}[/]"
                progress.update(bar, advance=1, status=status)
    except KeyboardInterrupt:
        raise Interrupted(interrupt_message()) from None

    plot_learning_curve(rows, out / "learning_curve.png", title=f"{task.id} / {cfg.algo}",
                        curves=algo.curves(algo_cfg, task), x=algo.x_axis[0], x_label=algo.x_axis[1])
    num_conditions = sum(1 for c in columns if c.startswith("cond") and c.endswith("/metric"))
    console.print(_summary_table(rows, headline, num_conditions, task.metric_name, width=console.width))
    console.print(f"wrote {metrics_path}, {out / 'learning_curve.png'}, {out / 'config.json'}")
    return out


def _start(cfg: TrainConfig, algo: algos.Algorithm, task, out: Path, console: Console) -> tuple[Any, list, float]:
    """The state to train from, the metrics rows it has and its wall time: the checkpoint's with
    --resume where there is one (the same run's, checked), else a new state (the run directory's
    earlier checkpoint and plot removed)."""
    ckpt = out / "checkpoint"
    with _progress_logged(console):  # e.g. the walker's push-recovery plans take minutes
        state = algo.init(cfg.algo_config, task, _key(cfg.seed))
    _check_finite(state, "the initial state")
    if cfg.resume and checkpoint.exists(ckpt):
        check_same_run(cfg, task)
        state, meta = checkpoint.load(ckpt, state)
        rows = _resumable_rows(out, state, meta)  # checked before the run says it resumes
        console.print(f"[bold]resuming[/] {out} at iteration {int(state.iteration)}")
        return state, rows, float(meta["wall_s"])
    if cfg.resume:
        _refuse_results_without_checkpoint(out)
    for name in ("checkpoint.npz", "checkpoint.json", "learning_curve.png"):  # starting over
        rundir.remove(out / name)
    return state, [], 0.0


def _iteration(algo: algos.Algorithm, algo_cfg, task, state, sampler, it: int, ckpt: Path) -> tuple[Any, dict]:
    """Iteration it + 1: collect, step, evaluate. Returns (state, its metrics row), the row's
    wall_s left None in its place among the columns for the caller, which times the whole iteration."""
    t0 = time.perf_counter()
    key, collect_key = jax.random.split(state.key)
    state = state._replace(key=key)
    batch = algo.collect(algo_cfg, task, state, sampler, collect_key)
    t_sample = time.perf_counter() - t0
    try:
        state, metrics = algo.step(algo_cfg, task, state, batch)
    except algos.AlgorithmError as e:
        raise RunError(f"iteration {it + 1}: {e}; state of iteration {it} saved in {ckpt}.npz") from None
    if algo.evaluate is not None:
        t_eval = time.perf_counter()
        metrics = {**metrics, **algo.evaluate(algo_cfg, task, state, sampler)}
        metrics["time/eval_s"] = round(time.perf_counter() - t_eval, 4)
    return state, {"iteration": int(state.iteration), "samples": int(state.samples),
                   "env_steps": int(state.env_steps), "wall_s": None, "time/sample_s": round(t_sample, 4), **metrics}


def _save(ckpt: Path, state, wall: float, task, metrics_path: Path, columns: list[str], rows: list[dict]) -> None:
    """The rows to metrics.csv, then the state to the checkpoint. A kill between them leaves a row
    past the checkpoint, which the resumed run drops and recomputes identically; a failed
    checkpoint write (e.g. a full disk) takes the last row back, so the run resumes."""
    _write_metrics(metrics_path, columns, rows)
    with _interrupts_deferred():  # the checkpoint and the count that reports it change together
        try:
            checkpoint.save(ckpt, state, {"iteration": int(state.iteration), "wall_s": wall, "task": task.id})
        except rundir.RunDirError:
            rows.pop()
            with contextlib.suppress(rundir.RunDirError):
                _write_metrics(metrics_path, columns, rows)
            raise
        _ACTIVE["saved"] = int(state.iteration)


def available_memory() -> int | None:
    """Bytes of memory available to a new allocation (Linux: MemAvailable), None if unknown."""
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    try:
        import os

        return os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
    except (ValueError, OSError, AttributeError):
        return None


def _gb(n: float) -> str:
    return f"{n / 2**30:.3g} GB"


def preflight(cfg: TrainConfig, memory: bool = True):
    """(algorithm, task) of a run, checked as `train` checks them before anything is written:
    the task made, the algorithm's needs, its cost traced, its settings against the task, and
    (memory) an iteration's memory on this machine.

    Raises:
      InputError: one line naming what is wrong.
    """
    algo = algos.get(cfg.algo)
    task = tasks.make(cfg.task, cfg.task_options)
    _check_task(algo, task)
    if "cost" in algo.needs:
        tasks.check_cost(task)
    algo.check(cfg.algo_config, task)  # before the memory estimate, which grows with such settings
    if memory:
        _check_memory(algo, cfg, task)
    return algo, task


def _check_memory(algo: algos.Algorithm, cfg: TrainConfig, task) -> None:
    """Refuses a run whose iteration cannot fit in the memory available, before allocating."""
    if algo.memory_bytes is None:
        return
    need, have = algo.memory_bytes(cfg.algo_config, task), available_memory()
    if have is not None and need > 0.9 * have:
        sizes = ", ".join([f"T={task.T}", f"dX={task.dX}", f"dU={task.dU}", f"{len(task.train_conditions)} conditions",
                           *_sizes(cfg.algo_config)])
        raise InputError(f"an iteration of {cfg.algo} on {task.id} ({sizes}) needs about {_gb(need)} of memory, "
                         f"but {_gb(have)} is available; lower one of these sizes")


def _sizes(config) -> list[str]:
    """The sizes in an algorithm config that memory grows with, as ['samples=5', ...] (a nested
    section's as 'policy.width=64')."""
    names = ("samples", "eval_rollouts", "buffer_size", "max_clusters", "policy_buffer", "width", "depth",
             "batch_size", "iteration_steps", "vine_states")
    found = [f"{n}={getattr(config, n)}" for n in names if hasattr(config, n)]
    for section in ("traj", "policy"):
        sub = getattr(config, section, None)
        found += [f"{section}.{n}={getattr(sub, n)}" for n in names if sub is not None and hasattr(sub, n)]
    return found


SEED_RANGE = (0, 2**63 - 1)


def _key(seed: int) -> jax.Array:
    """The run's PRNG key from its seed (an integer in SEED_RANGE)."""
    lo, hi = SEED_RANGE
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or not lo <= seed <= hi:
        raise InputError(f"seed={seed!r} is out of range; allowed: an integer in [0, 2**63 - 1]")
    return jax.random.PRNGKey(int(seed))


def _check_finite(state, what: str) -> None:
    """Refuses a state with a NaN or infinite value (naming the first such leaf)."""
    names = checkpoint.leaf_names(state)
    for name, leaf in zip(names, jax.tree.leaves(state)):
        a = np.asarray(leaf)
        if np.issubdtype(a.dtype, np.inexact) and not np.all(np.isfinite(a)):
            raise InputError(f"{what} has non-finite values in {name} (check the settings it is made from: the "
                             "initial controller's or policy's, e.g. init_var, init_gain, init_log_std, and the "
                             "task's initial states)")


def _read_config(path: Path, purpose: str) -> dict:
    """A run's config.json as a dict; RunDirError naming the file and what to do otherwise
    (training can start over; evaluating or rendering cannot repair a run)."""
    hint = ("pass --no-resume to start over in the directory, or a new --out" if purpose == "resume from"
            else "the run directory is damaged; train the run again (policysearch train --out NEW_DIR)")
    if path.exists() and not path.is_file():
        raise rundir.RunDirError(f"cannot {purpose} {path.parent}: its {path.name} is not a regular file; {hint}")
    if not path.is_file():
        raise rundir.RunDirError(f"cannot {purpose} {path.parent}: it has a run's files but no {path.name}; {hint}")
    try:
        saved = json.loads(rundir.read_text(path, "the run's configuration"))
    except ValueError as e:
        raise rundir.RunDirError(f"{path} is not valid JSON ({e}); {hint}") from None
    if not isinstance(saved, dict):
        raise rundir.RunDirError(f"{path} holds a JSON {type(saved).__name__}, not a run configuration; {hint}")
    for key in ("task", "algo"):  # every run writes both; without them the defaults would be read
        if not isinstance(saved.get(key), str) or not saved[key]:
            raise rundir.RunDirError(f"{path} has no valid {key!r} (a name; got {saved.get(key)!r}); {hint}")
    options = saved.get("task_options", [])
    if not isinstance(options, list) or not all(isinstance(o, str) for o in options):
        raise rundir.RunDirError(f"{path}: task_options must be a list of KEY=VALUE strings, got {options!r}; {hint}")
    return saved


def _resumable_rows(out: Path, state, meta: dict) -> list[dict]:
    """The metrics rows up to the checkpoint's iteration, after checking that the checkpoint's
    counters agree with its metadata and with metrics.csv.

    Raises:
      RunDirError: a counter out of range, metadata without a finite wall_s, or a metrics.csv
        without the checkpoint's rows (the directory is damaged).
    """
    npz = out / "checkpoint.npz"
    hint = "the run directory is damaged; pass --no-resume to start over in it, or a new --out"
    done = int(state.iteration)
    counters = {k: int(getattr(state, k)) for k in ("iteration", "samples", "env_steps") if hasattr(state, k)}
    negative = {k: v for k, v in counters.items() if v < 0}
    if negative:
        raise rundir.RunDirError(f"{npz} has negative counters {negative}; {hint}")
    wall = meta.get("wall_s")
    if isinstance(wall, bool) or not isinstance(wall, (int, float)) or not math.isfinite(wall) or wall < 0:
        raise rundir.RunDirError(f"{npz} has no valid wall_s in its metadata (got {wall!r}); {hint}")
    if meta.get("iteration", done) != done:
        raise rundir.RunDirError(f"{npz} holds iteration {done} but its metadata says "
                                 f"{meta.get('iteration')!r}; {hint}")
    path = out / "metrics.csv"
    if not path.is_file():
        if done == 0:
            return []
        raise rundir.RunDirError(f"{npz} is at iteration {done} but {path} is missing; {hint}")
    rows = read_metrics(path)
    try:
        iterations = [int(r["iteration"]) for r in rows]
    except (KeyError, TypeError, ValueError):
        raise rundir.RunDirError(f"{path} has a row without an integer iteration; {hint}") from None
    kept = [r for r, i in zip(rows, iterations) if i <= done]
    for r in kept:  # csv fills the columns a cut row lacks with None (and puts extra cells under None)
        if None in r or any(v is None for v in r.values()):
            have, of = sum(v is not None for k, v in r.items() if k is not None), len(r) - (None in r)
            raise rundir.RunDirError(f"{path}: the row of iteration {r['iteration']} has {have} of its {of} columns "
                                     f"(a cut or edited line); {hint}")
    if [int(r["iteration"]) for r in kept] != list(range(1, done + 1)):
        raise rundir.RunDirError(f"{npz} is at iteration {done} but {path} has the rows of iterations "
                                 f"{_ranges(iterations)}; {hint}")
    if kept:
        for k in ("samples", "env_steps"):
            if k in counters and str(kept[-1].get(k)) != str(counters[k]):
                raise rundir.RunDirError(f"{npz} has {k}={counters[k]} at iteration {done}, but {path} says "
                                         f"{kept[-1].get(k)}; {hint}")
    return kept


def _ranges(values: list[int]) -> str:
    """1-3, 5 for [1, 2, 3, 5] ('none' when empty)."""
    if not values:
        return "none"
    out, lo = [], values[0]
    for a, b in zip(values, values[1:] + [None]):
        if b != a + 1:
            out.append(f"{lo}" if lo == a else f"{lo}-{a}")
            lo = b
    return ", ".join(out)


def _refuse_results_without_checkpoint(out: Path) -> None:
    """A directory whose metrics.csv has rows (or cannot be read) but no checkpoint holds
    results that a fresh run would overwrite: refuse, saying how to start over."""
    path = out / "metrics.csv"
    if not path.exists():
        return
    try:
        has_rows = bool(read_metrics(path))
    except rundir.RunDirError:
        has_rows = True
    if has_rows:
        raise rundir.RunDirError(
            f"{out} holds results of a run ({path.name} has rows) but no checkpoint to resume from; pass "
            "--no-resume to start over in it (replacing them), or a new --out"
        )


def _config_table(resolved: dict) -> Table:
    table = Table(title="configuration", show_header=False, box=None)

    def add(prefix, d):
        for k, v in d.items():
            if isinstance(v, dict):
                add(f"{prefix}{k}.", v)
            else:
                table.add_row(f"{prefix}{k}", str(v))

    add("", resolved)
    return table


def _number(x) -> str:
    """A metric in at most 7 characters ("-" when missing)."""
    if x in (None, "", "nan"):
        return "-"
    x = float(x)
    if np.isnan(x):
        return "-"
    return f"{x:.2e}".replace("e-0", "e-").replace("e+0", "e+") if x != 0 and abs(x) < 1e-2 else f"{x:.3g}"


def _summary_table(rows: list[dict], headline: list[tuple[str, str]], num_conditions: int, metric_name: str,
                   width: int = 100) -> Table:
    """Iteration, samples, the headline columns (with per-condition metrics when they fit), events."""
    if 60 + 10 * (num_conditions + len(headline) - 4) > width:  # per-condition columns stay in metrics.csv
        num_conditions = 0
    where = "; c0, c1, ...: per condition" if num_conditions else ""
    table = Table(title=f"learning progress ({metric_name}{where})", padding=(0, 1))
    cols = [("iter", "iteration"), ("samples", "samples")]
    for label, col in headline:
        cols.append((label, col))
        if col == "metric":
            cols += [(f"c{m}", f"cond{m}/metric") for m in range(num_conditions)]
    for label, _ in cols:
        table.add_column(label, justify="right", no_wrap=True)
    table.add_column("events", justify="right", no_wrap=True)
    for r in rows:
        table.add_row(str(r["iteration"]), str(r["samples"]), *(_number(r.get(col)) for _, col in cols[2:]),
                      str(r.get("events", "")))
    return table


def metric_columns_equal(a: list[dict], b: list[dict]) -> bool:
    """Whether two metrics tables agree in every non-timing column."""
    strip = lambda rows: [{k: v for k, v in r.items() if not k.startswith(TIMING_PREFIXES)} for r in rows]  # noqa: E731
    return strip(a) == strip(b)


# ----------------------------------------------------------------------------- eval and render


def _load_run(run_dir: Path, task_given: str | None, purpose: str):
    """(train config, task, algorithm, state, meta) of a finished or running run directory.

    Raises InputError (one line) for a directory that is not a run, a damaged or foreign one,
    or a task that imports code the command line did not name.
    """
    rundir.check_is_run(run_dir)
    saved = _read_config(run_dir / "config.json", purpose)
    try:
        train_cfg = config_from_dict(saved)
    except (TypeError, ValueError) as e:  # a config.json edited by hand: unknown values, wrong types
        raise rundir.RunDirError(f"{run_dir / 'config.json'} is not a valid run configuration: "
                                 f"{' '.join(str(e).split())}") from None
    if task_given is not None and tasks.resolve(task_given) != tasks.resolve(train_cfg.task):
        raise InputError(f"task={task_given!r} differs from the run's task {train_cfg.task!r}")
    if tasks.imports_code(train_cfg.task) and task_given is None:
        # A run directory may come from someone else: its config.json must not make us import code.
        raise InputError(f"the run's task {train_cfg.task!r} imports code (a module or file); name it on the "
                         f"command line to {purpose} it: --task {train_cfg.task}")
    task = tasks.make(train_cfg.task, train_cfg.task_options)
    algo = algos.get(train_cfg.algo)
    _check_task(algo, task)
    state = algo.init(train_cfg.algo_config, task, _key(train_cfg.seed))
    state, meta = checkpoint.load(run_dir / "checkpoint", state)
    return train_cfg, task, algo, state, meta


def _splits(algo: algos.Algorithm, task, which: str) -> tuple[str, ...]:
    """The condition splits ("train", "test") that `which` ("train", "test" or "all") names,
    among those the algorithm's policy acts on and the task has.

    Raises InputError for a split the policy cannot act on, or one the task does not have.
    """
    if which != "all" and which not in algo.eval_splits:
        raise InputError(f"--conditions {which}: algorithm {algo.name} has a policy for the "
                         f"{' and '.join(algo.eval_splits)} conditions only (one controller per training condition)")
    splits = tuple(sp for sp in (algo.eval_splits if which == "all" else (which,)) if task.conditions(sp))
    if not splits:
        raise InputError(f"--conditions {which}: task {task.id} has no {which} conditions; "
                         f"it has {len(task.train_conditions)} train and {len(task.test_conditions)} test")
    return splits


EVAL_CHUNK = 100  # episodes per condition sampled at once by `eval` (its memory stays that of 100)


def check_policy_finite(policy, where: Path) -> None:
    """Raises RunDirError naming the first array of a saved policy that holds NaN or inf.

    A run never saves such a policy (a numerical failure keeps the last good one), so it means
    a damaged or hand-made checkpoint. Policies without `parameters()` (a user's own) pass."""
    for name, a in (policy.parameters() if hasattr(policy, "parameters") else {}).items():
        a = np.asarray(a)
        if a.dtype.kind in "fc" and not np.all(np.isfinite(a)):
            raise rundir.RunDirError(f"{where}: the saved policy ({getattr(policy, 'kind', 'a user policy')}) has "
                                     f"{int(np.sum(~np.isfinite(a)))} NaN or inf value(s) of {a.size} in {name}; a "
                                     f"run never saves one, so the checkpoint is damaged")


def evaluate(cfg: EvalConfig, console: Console | None = None) -> dict:
    """Rolls a run's saved policy out and measures it per condition.

    Returns {"run", "task", "algo", "iteration", "policy" ("network" or "controllers"),
    "noise", "episodes", "conditions": [{"split", "index", "name", "metric", extras...}],
    "<split>_metric": mean over the split's conditions}. The network's mean action on the
    training conditions reproduces the run's last policy/train{m} metrics. Episodes are
    sampled EVAL_CHUNK at a time (the first chunk's noise from the key itself, as a single
    chunk's always was, the c-th's from fold_in(key, c)), with a
    progress bar on `console` (stderr by default) when there is more than one chunk.
    Raises RunDirError for a saved policy holding NaN or inf.
    """
    train_cfg, task, algo, state, meta = _load_run(Path(cfg.run), cfg.task, "evaluate")
    splits = _splits(algo, task, cfg.conditions)
    policy = algo.eval_policy(train_cfg.algo_config, state, task, noise=cfg.noise)
    check_policy_finite(policy, Path(cfg.run) / "checkpoint.npz")
    sampler = make_sampler(train_cfg.sampler)
    key = _key(cfg.seed)
    out = {"run": str(cfg.run), "task": task.id, "algo": algo.name, "iteration": int(meta.get("iteration", -1)),
           "policy": getattr(policy, "kind", type(policy).__name__), "noise": cfg.noise,
           "episodes": cfg.episodes, "metric_name": task.metric_name, "conditions": []}
    chunks = [min(EVAL_CHUNK, cfg.episodes - i) for i in range(0, cfg.episodes, EVAL_CHUNK)]
    progress = Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                        console=console or Console(stderr=True), transient=True, disable=len(chunks) == 1)
    with progress:
        for split in splits:
            conds = task.conditions(split)
            bar = progress.add_task(f"{split} conditions: episodes", total=cfg.episodes)
            metrics = [[] for _ in conds]  # per condition: each chunk's episode metrics
            extras = [{} for _ in conds]  # per condition: extra -> each chunk's per-episode values
            diverged = np.zeros(len(conds), dtype=int)
            for c, n in enumerate(chunks):
                noise = None if cfg.noise else np.zeros((len(conds), n, task.T, task.dU))
                traj = sampler.sample(task, policy, conds, n, key if c == 0 else jax.random.fold_in(key, c),
                                      noise=noise)
                for m, cond in enumerate(conds):
                    metrics[m].append(np.asarray(episode_metric(task, traj, m, cond), dtype=float))
                    for k, v in task.metric_extras(traj.X[m], traj.U[m], cond).items():
                        v = np.asarray(v, dtype=float)  # [N] per episode (a scalar counts for each episode)
                        extras[m].setdefault(k, []).append(np.full(n, v) if v.ndim == 0 else v.ravel())
                    diverged[m] += int(np.sum(traj.diverged[m]))
                progress.update(bar, advance=n)
            values = []
            for m, cond in enumerate(conds):
                row = {"split": split, "index": m, "name": cond.name, "metric": nanmean(np.concatenate(metrics[m]))}
                row.update({k: float(np.mean(np.concatenate(v))) for k, v in extras[m].items()})
                row["diverged"] = int(diverged[m])
                out["conditions"].append(row)
                values.append(row["metric"])
            out[f"{split}_metric"] = nanmean(values)
    return out


def eval_table(result: dict) -> Table:
    """The result of `evaluate` as a table: one row per condition."""
    extras = sorted({k for r in result["conditions"] for k in r} - {"split", "index", "name", "metric", "diverged"})
    noise = "with exploration noise" if result["noise"] else "mean actions"
    table = Table(title=f"{result['task']} / {result['algo']} at iteration {result['iteration']}: the "
                        f"{result['policy']}, {noise}, {result['episodes']} episode(s) per condition", padding=(0, 1))
    for col in ("split", "condition", result["metric_name"], *extras, "diverged"):
        table.add_column(col, justify="left" if col in ("split", "condition") else "right")
    for r in result["conditions"]:
        table.add_row(r["split"], r["name"], _number(r["metric"]), *(_number(r.get(e)) for e in extras),
                      str(r["diverged"]))
    for split in ("train", "test"):
        if f"{split}_metric" in result:
            table.add_row(f"[bold]{split}[/]", "[bold]mean[/]", f"[bold]{_number(result[f'{split}_metric'])}[/]",
                          *("" for _ in extras), "")
    return table


# ----------------------------------------------------------------------------- render


def render(cfg: RenderConfig, console: Console | None = None) -> Path:
    """Samples one recorded rollout per condition (training, or test with a network), with mean
    actions unless cfg.noise (as `evaluate`), and writes the video."""
    from policysearch import render as rendering

    rendering.check_gl()
    console = console or Console()
    label = "initial policy"
    if cfg.run is not None:
        if cfg.task_options:
            raise InputError("task_options come from the run's config.json when --run is given; drop --task-options")
        train_cfg, task, algo, state, meta = _load_run(Path(cfg.run), cfg.task, "render")
        label = f"iteration {meta.get('iteration')}"
    else:
        train_cfg = TrainConfig(task=cfg.task or "reacher2d", task_options=cfg.task_options)
        task = tasks.make(train_cfg.task, train_cfg.task_options)
        algo = algos.get(train_cfg.algo)
        if algo.needs - capabilities(task):
            raise InputError(f"render without --run shows the initial controllers of {algo.name}, which needs a task "
                             f"with a differentiable cost; {task.id} has none: render a trained run of it instead "
                             f"(--run DIR)")
        state = algo.init(train_cfg.algo_config, task, _key(train_cfg.seed))
    algo_cfg = train_cfg.algo_config
    conds = task.conditions(_splits(algo, task, cfg.conditions)[0])
    shown = algo.eval_policy(algo_cfg, state, task, noise=cfg.noise)
    if cfg.run is not None:
        check_policy_finite(shown, Path(cfg.run) / "checkpoint.npz")
    noise = None if cfg.noise else np.zeros((len(conds), 1, task.T, task.dU))  # mean actions, as `eval`
    traj = make_sampler(train_cfg.sampler).sample(task, shown, conds, 1, _key(cfg.seed), record=True, noise=noise)
    conds = conds[:cfg.max_conditions] if cfg.max_conditions else conds  # every condition sampled, these shown
    video = rendering.frames(task, traj, conds, width=cfg.width, height=cfg.height, steps=cfg.max_steps or None)
    path = rendering.write_video(cfg.out, video, fps=1.0 / task.dt)
    metric = np.mean([episode_metric(task, traj, m, c) for m, c in enumerate(conds)])
    console.print(f"wrote {path}: {task.id}, {label} ({algo.name}), {len(conds)} {cfg.conditions} conditions, "
                  f"{video.shape[0]} frames, {'with exploration noise' if cfg.noise else 'mean actions'}, "
                  f"{task.metric_name} {metric:.4g}")
    return path
