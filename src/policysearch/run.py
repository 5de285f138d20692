"""The training loop: sampling, algorithm steps, logging, checkpoints, plots.

A run directory holds
- `config.json`: the resolved configuration;
- `metrics.csv`: one row per iteration (the first columns are fixed, see COLUMNS);
- `checkpoint.npz` + `checkpoint.json`: the algorithm state after the last
  completed iteration (a killed run resumes from it and loses nothing);
- `learning_curve.png`.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import time
from pathlib import Path

import jax
import numpy as np
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from policysearch import algos, checkpoint, tasks
from policysearch.algos.gps import MDGPSConfig
from policysearch.algos.trajopt import LQRConfig, NumericalError
from policysearch.plotting import plot_learning_curve
from policysearch.sampler import SamplerConfig, make_sampler

COLUMNS = ("iteration", "samples", "env_steps", "wall_s", "cost", "metric", "eta", "step_mult", "kl", "events")
"""The fixed leading columns of metrics.csv; per-condition and timing columns follow."""

TIMING_PREFIXES = ("wall_s", "time/")
"""Columns that measure time and so differ between otherwise identical runs."""


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Train a controller on a task; the run's files go to --out."""

    task: str = "reacher2d"  # task id (see `policysearch tasks`)
    task_options: tuple[str, ...] = ()  # task settings as KEY=VALUE, e.g. T=80 wu=0.01 (`policysearch tasks NAME` lists them)
    algo: str = "lqr"  # algorithm (see `policysearch algos`)
    iterations: int = 10  # iterations to run in total (a resumed run continues up to this)
    seed: int = 0  # seeds sampling noise and every random choice of the algorithm
    out: Path = Path("runs/reacher2d-lqr")  # run directory
    resume: bool = True  # continue from out/checkpoint when it exists
    lqr: LQRConfig = LQRConfig()  # settings of --algo lqr
    mdgps: MDGPSConfig = MDGPSConfig()  # settings of --algo mdgps
    sampler: SamplerConfig = SamplerConfig()

    def __post_init__(self):
        if self.iterations < 1:
            raise ValueError(f"iterations={self.iterations} is out of range; allowed: >= 1")


def config_from_dict(d: dict) -> TrainConfig:
    """Rebuilds a TrainConfig from its config.json (keys that are not fields are ignored)."""
    return _dataclass_from_dict(TrainConfig, d)


def _dataclass_from_dict(cls, d: dict):
    """cls(**d) with nested config dataclasses rebuilt too, paths as Path and JSON lists as tuples."""
    kwargs = {}
    for f in dataclasses.fields(cls):
        if f.name not in d:
            continue
        value = d[f.name]
        if dataclasses.is_dataclass(f.default):
            value = _dataclass_from_dict(type(f.default), value)
        elif isinstance(f.default, Path):
            value = Path(value)
        elif isinstance(value, list):
            value = tuple(value)
        kwargs[f.name] = value
    return cls(**kwargs)


@dataclasses.dataclass(frozen=True)
class RenderConfig:
    """Render one rollout per condition of a run's controllers (or of the initial ones) to a video."""

    out: Path  # video file, .mp4 or .gif
    task: str | None = None  # task id; default: the run's task, else reacher2d
    task_options: tuple[str, ...] = ()  # task settings as KEY=VALUE (without --run; a run brings its own)
    run: Path | None = None  # run directory whose last checkpoint to render; None: the initial controllers
    seed: int = 0  # seeds the rollouts' noise
    width: int = 320  # pixels per condition
    height: int = 240

    def __post_init__(self):
        if Path(self.out).suffix not in (".mp4", ".gif"):
            raise ValueError(f"out={str(self.out)!r} has an unsupported format; allowed: .mp4, .gif")
        if not (16 <= self.width <= 4096 and 16 <= self.height <= 4096):
            raise ValueError(f"width x height = {self.width} x {self.height} is out of range; allowed: 16 .. 4096")


def render(cfg: RenderConfig, console: Console | None = None) -> Path:
    """Samples one recorded rollout per training condition and writes the video."""
    from policysearch import render as rendering

    console = console or Console()
    if cfg.run is not None:
        run_dir = Path(cfg.run)
        if not (run_dir / "config.json").is_file() or not checkpoint.exists(run_dir / "checkpoint"):
            raise ValueError(f"run={str(run_dir)!r} is not a run directory (needs config.json and checkpoint.npz)")
        train_cfg = config_from_dict(json.loads((run_dir / "config.json").read_text()))
        if cfg.task is not None and tasks.resolve(cfg.task) != tasks.resolve(train_cfg.task):
            raise ValueError(f"task={cfg.task!r} differs from the run's task {train_cfg.task!r}")
        if cfg.task_options:
            raise ValueError("task_options come from the run's config.json when --run is given; drop --task-options")
    else:
        train_cfg = TrainConfig(task=cfg.task or "reacher2d", task_options=cfg.task_options)
    task = tasks.make(train_cfg.task, train_cfg.task_options)
    algo = algos.get(train_cfg.algo)
    algo_cfg = getattr(train_cfg, train_cfg.algo)
    state = algo.init(algo_cfg, task, jax.random.PRNGKey(train_cfg.seed))
    label = "initial controllers"
    if cfg.run is not None:
        state, meta = checkpoint.load(Path(cfg.run) / "checkpoint", state)
        label = f"iteration {meta['iteration']}" + (" (the learned policy)" if algo.eval_policy is not None else "")
    conds = task.train_conditions
    shown = algo.policy(state) if algo.eval_policy is None else algo.eval_policy(algo_cfg, state, task)
    traj = make_sampler(train_cfg.sampler).sample(task, shown, conds, 1, jax.random.PRNGKey(cfg.seed), record=True)
    video = rendering.frames(task, traj, conds, width=cfg.width, height=cfg.height)
    path = rendering.write_video(cfg.out, video, fps=1.0 / task.dt)
    metric = np.mean([task.metric(traj.X[m], traj.U[m], c) for m, c in enumerate(conds)])
    console.print(f"wrote {path}: {task.id}, {label}, {len(conds)} conditions, {video.shape[0]} frames, "
                  f"{task.metric_name} {metric:.4g}")
    return path


class RunError(RuntimeError):
    """A run stopped on an error that was logged; the state is saved."""


def resolved_config(cfg: TrainConfig, task: tasks.Task | None = None) -> dict:
    """The run's config as JSON data: the task id resolved to its version and, under
    "task_config", every setting of the task as built (defaults and --task-options)."""
    d = _jsonable(dataclasses.asdict(cfg))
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


def _same_run(a: dict, b: dict) -> bool:
    """Whether two resolved configs describe the same run (length and paths may differ; the
    task's settings compare as built, so T=80 and T=80.0 are the same option)."""
    ignore = {"iterations", "out", "resume", "task_options"}
    return {k: v for k, v in a.items() if k not in ignore} == {k: v for k, v in b.items() if k not in ignore}


def _columns(task: tasks.Task) -> list[str]:
    per_cond = ("cost", "metric", "eta", "step_mult", "kl", "dual_iters")
    timing = ("time/sample_s", "time/gmm_s", "time/dynamics_s", "time/traj_s")
    extras = [f"extra/{k}" for k in task.extra_metric_names]
    conds = [f"cond{m}/{k}" for m in range(len(task.train_conditions)) for k in per_cond]
    return list(COLUMNS) + extras + list(timing) + conds


def read_metrics(path: Path) -> list[dict]:
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def _write_metrics(path: Path, columns: list[str], rows: list[dict]) -> None:
    with open(path, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=columns, extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)


def _append_metrics(path: Path, columns: list[str], row: dict) -> None:
    with open(path, "a", newline="") as fh:
        csv.DictWriter(fh, fieldnames=columns, extrasaction="ignore").writerow(row)


def train(cfg: TrainConfig, console: Console | None = None) -> Path:
    """Runs (or resumes) training; returns the run directory."""
    console = console or Console()
    task = tasks.make(cfg.task, cfg.task_options)
    algo = algos.get(cfg.algo)
    if not isinstance(task, tasks.Task):
        raise ValueError(
            f"algorithm {cfg.algo!r} needs a task with a differentiable cost l(x, u, t); {task.id} gives rewards "
            f"only; valid tasks for it: {', '.join(tasks.names())}"
        )
    algo_cfg = getattr(cfg, cfg.algo)
    out = Path(cfg.out)
    out.mkdir(parents=True, exist_ok=True)
    resolved = resolved_config(cfg, task)
    ckpt = out / "checkpoint"
    metrics_path = out / "metrics.csv"
    conditions = task.train_conditions
    columns = _columns(task) + algo.columns(task)

    state = algo.init(algo_cfg, task, jax.random.PRNGKey(cfg.seed))
    wall = 0.0
    if cfg.resume and checkpoint.exists(ckpt):
        saved = json.loads((out / "config.json").read_text())
        if not _same_run(saved, resolved):
            raise ValueError(
                f"{out} holds a run with a different configuration; pass a new --out or --no-resume"
            )
        state, meta = checkpoint.load(ckpt, state)
        wall = float(meta["wall_s"])
        done = int(state.iteration)
        rows = [r for r in read_metrics(metrics_path) if int(r["iteration"]) <= done] if metrics_path.exists() else []
        _write_metrics(metrics_path, columns, rows)
        console.print(f"[bold]resuming[/] {out} at iteration {done}")
    else:
        _write_metrics(metrics_path, columns, [])
    (out / "config.json").write_text(json.dumps(resolved, indent=2))
    console.print(_config_table(resolved))

    sampler = make_sampler(cfg.sampler)
    start = int(state.iteration)
    progress = Progress(
        TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
        TextColumn("{task.fields[status]}"), TimeElapsedColumn(), console=console,
    )
    with progress:
        bar = progress.add_task(f"{task.id} {cfg.algo}", total=cfg.iterations, completed=start, status="")
        for it in range(start, cfg.iterations):
            t0 = time.perf_counter()
            key, sample_key = jax.random.split(state.key)
            state = state._replace(key=key)
            traj = sampler.sample(task, algo.policy(state), conditions, algo_cfg.samples, sample_key)
            t_sample = time.perf_counter() - t0
            try:
                state, metrics = algo.step(algo_cfg, task, state, traj)
            except NumericalError as e:
                raise RunError(f"iteration {it + 1}: {e}; state of iteration {it} saved in {ckpt}.npz") from None
            if algo.evaluate is not None:
                t_eval = time.perf_counter()
                metrics = {**metrics, **algo.evaluate(algo_cfg, task, state, sampler)}
                metrics["time/eval_s"] = round(time.perf_counter() - t_eval, 4)
            wall += time.perf_counter() - t0
            row = {
                "iteration": int(state.iteration),
                "samples": int(state.samples),
                "env_steps": int(state.env_steps),
                "wall_s": round(wall, 4),
                "time/sample_s": round(t_sample, 4),
                **metrics,
            }
            _append_metrics(metrics_path, columns, row)
            checkpoint.save(ckpt, state, {"iteration": int(state.iteration), "wall_s": wall, "task": task.id})
            status = f"cost {row['cost']:.3g}  {task.metric_name} {row['metric']:.4f}"
            if "policy/train_metric" in row:
                status += f"  policy: train {row['policy/train_metric']:.4f} test {row.get('policy/test_metric', np.nan):.4f}"
            if row["events"]:
                status += f"  [yellow]{row['events']}[/]"
            progress.update(bar, advance=1, status=status)

    rows = read_metrics(metrics_path)
    plot_learning_curve(rows, out / "learning_curve.png", title=f"{task.id} / {cfg.algo}", metric_name=task.metric_name)
    console.print(_summary_table(rows, len(conditions), task.metric_name, width=console.width))
    console.print(f"wrote {metrics_path}, {out / 'learning_curve.png'}, {out / 'config.json'}")
    return out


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


def _summary_table(rows: list[dict], num_conditions: int, metric_name: str, width: int = 100) -> Table:
    policy = bool(rows) and rows[0].get("policy/train_metric") not in (None, "")
    extra = ("pol train", "pol test") if policy else ()
    if 60 + 10 * (num_conditions + len(extra)) > width:  # per-condition columns stay in metrics.csv
        num_conditions = 0
    where = "; c0, c1, ...: per condition" if num_conditions else ""
    table = Table(title=f"learning progress ({metric_name}{where})", padding=(0, 1))
    for col in ("iter", "samples", "cost", "metric", *(f"c{m}" for m in range(num_conditions)), *extra, "kl", "step",
                "events"):
        table.add_column(col, justify="right", no_wrap=True)

    def number(x: float) -> str:  # at most 7 characters
        return f"{x:.2e}".replace("e-0", "e-").replace("e+0", "e+") if x != 0 and abs(x) < 1e-2 else f"{x:.3g}"

    for r in rows:
        fmt = lambda k: number(float(r[k])) if r.get(k) not in (None, "", "nan") else "-"  # noqa: E731
        table.add_row(
            r["iteration"], r["samples"], fmt("cost"), fmt("metric"),
            *(fmt(f"cond{m}/metric") for m in range(num_conditions)),
            *((fmt("policy/train_metric"), fmt("policy/test_metric")) if policy else ()),
            fmt("kl"), fmt("step_mult"), r["events"],
        )
    return table


def metric_columns_equal(a: list[dict], b: list[dict]) -> bool:
    """Whether two metrics tables agree in every non-timing column."""
    strip = lambda rows: [{k: v for k, v in r.items() if not k.startswith(TIMING_PREFIXES)} for r in rows]  # noqa: E731
    return strip(a) == strip(b)


