"""Timing of one iteration of `policysearch`'s KL-constrained LQR, part by part.

For T = 100 and (dX, dU) in {(10, 3), (26, 7), (40, 10)} this times, for one condition with
N = 5 samples and after compilation (one warm-up call, then the median of --repeats calls, JAX
outputs blocked on):

- sampling: 5 rollouts of a linear-Gaussian controller with `LockstepSampler` on a planar
  chain of dX/2 hinge joints (dU motors on the first dU joints), threads=1 and threads=2;
- the GMM over a full buffer of 20 trajectories (20 (T-1) transitions) and the NIW prior it
  gives, through trajopt._prior as trajopt.step calls it: warm-started from the previous
  buffer's mixture (and from scratch beside it);
- fit_dynamics with that prior; "dynamics fit with the GMM prior" = GMM + prior + fit;
- the cost expansion (costs.expand over the 5 samples);
- the step adaptation (the three lqr.estimate_cost calls trajopt.step makes);
- the trajectory update (lqr.kl_constrained_update with its dual search) on the dynamics
  fitted to the rollouts and the cost expanded there, previous controller = the sampled one,
  epsilon = 1.0 T, eta0 = 1;
- the whole iteration (the sum, sampling with threads=1).

Then full `policysearch.algos.trajopt` iterations (sampling + step, default LQRConfig) on the
registered reacher2d task (2 conditions) and on a 4-dimensional point mass with 2 conditions.

    python benchmarks/iteration_timing.py                              # print the tables
    python benchmarks/iteration_timing.py --write docs/benchmarks.md   # and write the doc
    python benchmarks/iteration_timing.py --quick                      # smoke run (~1.5 min)
"""

from __future__ import annotations

import argparse
from pathlib import Path
import collections
import dataclasses
import datetime
import os
import platform
import statistics
import time
from typing import Callable, Sequence

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from rich.console import Console
from rich.table import Table

import policysearch  # noqa: F401  (enables float64)
from policysearch import costs, gmm, lqr
from policysearch.algos import trajopt
from policysearch.dynamics import fit_dynamics
from policysearch.sampler import LinearGaussianPolicy, LockstepSampler, SamplerConfig
from policysearch.tasks import make
from policysearch.tasks.base import Condition, Task

T = 100  # control steps per episode
N = 5  # samples per condition per iteration (LQRConfig.samples)
BUFFER = 20  # trajectories the GMM is fitted to (LQRConfig.buffer_size)
FRAME_SKIP = 5
SIZES = ((10, 3), (26, 7), (40, 10))
TARGET_SIZE = (26, 7)
TARGETS_MS = {"dynamics fit with the GMM prior": 100.0, "trajectory update": 50.0}
REFERENCE_POINT_MASS_S = 0.5  # the public Python-2 reference code, per iteration (their figure)


# --------------------------------------------------------------------------------------
# Benchmark tasks: a MuJoCo model from an MJCF string, state [qpos, qvel], quadratic cost.
# --------------------------------------------------------------------------------------

_DEFAULTS = """
  <option timestep="0.01" integrator="implicitfast" gravity="0 0 -9.81"/>
  <default>
    <joint damping="{damping}" armature="0.002"/>
    <geom type="capsule" size="0.02" density="1000" contype="0" conaffinity="0"/>
    <motor gear="{gear}" ctrllimited="false"/>
  </default>
"""


def chain_xml(n_joints: int, n_motors: int, link: float = 0.1) -> str:
    """A planar chain of n_joints hinges (axis z, so gravity does no work), motors on the first n_motors."""
    bodies = "".join(
        f'<body name="link{i}" pos="{0.0 if i == 0 else link} 0 0">'
        f'<joint name="j{i}" type="hinge" axis="0 0 1"/><geom fromto="0 0 0 {link} 0 0"/>'
        for i in range(n_joints)
    )
    motors = "".join(f'<motor joint="j{i}"/>' for i in range(n_motors))
    return (
        f'<mujoco model="chain{n_joints}">{_DEFAULTS.format(damping=0.05, gear=0.05)}'
        f"<worldbody>{bodies}{'</body>' * n_joints}</worldbody>"
        f"<actuator>{motors}</actuator></mujoco>"
    )


def point_mass_xml() -> str:
    """A point mass sliding in the horizontal plane, one motor per axis (dX = 4, dU = 2)."""
    return (
        f'<mujoco model="point_mass">{_DEFAULTS.format(damping=0.5, gear=1.0)}'
        '<worldbody><body name="mass">'
        '<joint name="x" type="slide" axis="1 0 0"/><joint name="y" type="slide" axis="0 1 0"/>'
        '<geom type="sphere" size="0.05" mass="1"/>'
        "</body></worldbody>"
        '<actuator><motor joint="x"/><motor joint="y"/></actuator></mujoco>'
    )


class QuadraticTask(Task):
    """State x = [qpos, qvel]; cost wq |q - goal|^2 + wv |qd|^2 + wu |u|^2 (10x wq at the end).

    The actuated joints are the first dU ones. Metric: final |q - goal|.
    """

    name = "bench-quadratic"
    version = 0
    metric_name = "final joint-space distance to goal"

    def __init__(self, xml: str, T: int, goal: Sequence[float], starts: Sequence[Sequence[float]],
                 wq: float = 1.0, wv: float = 0.1, wu: float = 1e-3):
        self.xml = xml
        self.T = T
        self.frame_skip = FRAME_SKIP
        model = mujoco.MjModel.from_xml_string(xml)
        nq, nu = model.nq, model.nu
        self.state_labels = tuple(f"q{i}" for i in range(nq)) + tuple(f"qd{i}" for i in range(nq))
        self.obs_idx = np.arange(2 * nq)
        self.pos_idx = np.arange(nu)
        self.vel_idx = nq + np.arange(nu)
        self.goal = np.asarray(goal, dtype=np.float64)
        self.weights = (wq, wv, wu)
        conds = tuple(Condition(f"start{i}", tuple(q), (0.0,) * nq) for i, q in enumerate(starts))
        self.train_conditions = self.test_conditions = conds

    def make_model(self, condition: Condition) -> mujoco.MjModel:
        return mujoco.MjModel.from_xml_string(self.xml)

    def state(self, phys, condition):
        return np.concatenate([phys.qpos, phys.qvel], axis=1)

    def cost_terms(self, x, u, t):
        wq, wv, wu = self.weights
        nq = self.goal.shape[0]
        final = jnp.where(t == self.T - 1, 10.0, 1.0)
        return {
            "position": wq * final * jnp.sum((x[:nq] - self.goal) ** 2),
            "velocity": wv * jnp.sum(x[nq:] ** 2),
            "action": wu * jnp.sum(u**2),
        }

    def metric(self, X, U, condition):
        return np.linalg.norm(X[:, -1, : self.goal.shape[0]] - self.goal, axis=-1)


def chain_task(dX: int, dU: int) -> QuadraticTask:
    """Chain of dX/2 joints, straight at the start; goal: every joint bent by 0.3 rad."""
    n = dX // 2
    return QuadraticTask(chain_xml(n, dU), T, goal=[0.3] * n, starts=[[0.0] * n])


def point_mass_task() -> QuadraticTask:
    """Point mass from two starts to the origin (2 conditions)."""
    return QuadraticTask(point_mass_xml(), T, goal=[0.0, 0.0], starts=[[0.5, 0.3], [-0.4, 0.5]])


# --------------------------------------------------------------------------------------
# Timing
# --------------------------------------------------------------------------------------


@dataclasses.dataclass
class Timing:
    first_s: float  # the first call: compilation (tracing, XLA) plus one run
    runs_s: list[float]  # the timed calls after it
    median: float | None = None  # set for sums of parts (the sum of their medians)

    @property
    def median_s(self) -> float:
        return statistics.median(self.runs_s) if self.median is None else self.median

    @property
    def min_s(self) -> float:
        return min(self.runs_s)

    @property
    def ms(self) -> float:
        return 1e3 * self.median_s


def measure(fn: Callable[[], object], repeats: int) -> tuple[Timing, object]:
    """Calls fn once (warm-up, compiles) and then `repeats` times; returns the timing and the result."""

    def timed():
        t0 = time.perf_counter()
        out = jax.block_until_ready(fn())
        return time.perf_counter() - t0, out

    first, out = timed()
    runs = [timed()[0] for _ in range(repeats)]
    return Timing(first, runs), out


def add(*timings: Timing) -> Timing:
    """Timing of running several parts one after another (medians, minima and first calls add up)."""
    return Timing(sum(t.first_s for t in timings), [sum(t.median_s for t in timings), sum(t.min_s for t in timings)],
                  median=sum(t.median_s for t in timings))


# --------------------------------------------------------------------------------------
# The parts of one iteration, one condition
# --------------------------------------------------------------------------------------


def single(ctrl):
    """A controller as a one-condition stack (the sampler's policies are [M, ...])."""
    return jax.tree.map(lambda a: a[None], ctrl)


def bench_sampling(task, policy, cond, key, repeats, threads):
    sampler = LockstepSampler(SamplerConfig(threads=threads))
    timing, traj = measure(lambda: sampler.sample(task, policy, [cond], N, key), repeats)
    assert not traj.diverged.any(), "benchmark rollouts diverged"
    return timing, traj


def mujoco_only(task, cond, repeats) -> Timing:
    """The MuJoCo work inside `bench_sampling` alone (mj_step + mj_forward per control step)."""
    model = task.model(cond)
    datas = [mujoco.MjData(model) for _ in range(N)]

    def run():
        for d in datas:
            task.reset(model, d, cond)
        for _ in range(task.T - 1):
            for d in datas:
                mujoco.mj_step(model, d, nstep=task.frame_skip)
                mujoco.mj_forward(model, d)

    return measure(run, repeats)[0]


def em_iterations(prior_fn, config, field: str) -> int:
    """EM iterations gmm.fit runs inside prior_fn(config): the smallest cap `field`
    (gmm_iters or gmm_warm_iters) that gives the same mixture as config's cap (a bisection;
    EM is deterministic)."""
    final = np.asarray(prior_fn(config)[1].mu)
    lo, hi = 0, getattr(config, field)
    while lo < hi:
        mid = (lo + hi) // 2
        capped = np.asarray(prior_fn(dataclasses.replace(config, **{field: mid}))[1].mu)
        lo, hi = (lo, mid) if np.array_equal(capped, final) else (mid + 1, hi)
    return lo


def bench_gmm(task, buffer, prev_buffer, X, U, key, repeats):
    """GMM over the full buffer and the NIW prior of the current samples, through
    `trajopt._prior` exactly as `trajopt.step` calls it.

    Warm start: the last mixture is the one fitted to prev_buffer (as in training once the
    buffer is full and K no longer changes); from scratch: no last mixture (random init, as
    while the buffer fills).
    """
    cfg = trajopt.LQRConfig()
    state = trajopt.init(cfg, task, key)
    none = (jax.tree.map(lambda a: a[0], state.gmm), int(state.gmm_k[0]))  # "no GMM yet"
    count = jnp.asarray(cfg.buffer_size)

    def prior(config=cfg, buf=buffer, last=none):
        return trajopt._prior(config, key, *buf, count, X, U, *last)

    t0 = time.perf_counter()
    _, prev_mix, prev_k = jax.block_until_ready(prior(buf=prev_buffer))  # compiles
    first_s = time.perf_counter() - t0
    warm = lambda config=cfg: prior(config, last=(prev_mix, prev_k))  # noqa: E731
    t_warm, (prior_warm, mix, K) = measure(warm, repeats)
    t_warm.first_s = first_s  # the compiling call was the one on the previous buffer
    t_scratch, _ = measure(prior, repeats)
    n_points = cfg.buffer_size * (task.T - 1)
    t_niw, _ = measure(lambda: gmm.niw_prior(mix, X, U, n_points, cfg.prior_strength), repeats)
    t_no_em, _ = measure(lambda: warm(dataclasses.replace(cfg, gmm_warm_iters=0)), repeats)
    converge = dataclasses.replace(cfg, gmm_warm_iters=cfg.gmm_iters)  # the reference code's rule
    t_converged, _ = measure(lambda: warm(converge), repeats)
    em_warm, em_scratch = em_iterations(warm, cfg, "gmm_warm_iters"), em_iterations(prior, cfg, "gmm_iters")
    em_converged = em_iterations(warm, converge, "gmm_warm_iters")
    info = dict(
        K=K, points=n_points, scratch=t_scratch, niw=t_niw, em_warm=em_warm, em_scratch=em_scratch,
        to_convergence=t_converged, em_converged=em_converged,
        em_iter_ms=(t_converged.ms - t_no_em.ms) / max(em_converged, 1),
    )
    return t_warm, prior_warm, info


def bench_size(dX: int, dU: int, repeats: int, key) -> dict:
    """All parts of one iteration for the chain with state dX and action dU."""
    task = chain_task(dX, dU)
    cond = task.train_conditions[0]
    ctrl = trajopt.initial_controller(trajopt.LQRConfig(), task, cond)
    policy = LinearGaussianPolicy(single(ctrl))
    k_sample, k_buffer, k_gmm = jax.random.split(key, 3)

    t_sample1, traj = bench_sampling(task, policy, cond, k_sample, repeats, threads=1)
    t_sample2, _ = bench_sampling(task, policy, cond, k_sample, repeats, threads=2)
    t_mujoco = mujoco_only(task, cond, repeats)
    X, U = jnp.asarray(traj.X[0]), jnp.asarray(traj.U[0])
    # The buffer: the newest 15 of 20 older trajectories of the same controller and the 5
    # current ones; the 20 older ones are the previous iteration's buffer (warm-start check).
    older = LockstepSampler().sample(task, policy, [cond], BUFFER, k_buffer)
    oX, oU = jnp.asarray(older.X[0]), jnp.asarray(older.U[0])
    bX, bU = jnp.concatenate([oX[N:], X]), jnp.concatenate([oU[N:], U])

    t_prior, prior, gmm_info = bench_gmm(task, (bX, bU), (oX, oU), X, U, k_gmm, repeats)
    reg = trajopt.LQRConfig.dynamics_reg
    t_dyn, dyn = measure(lambda: fit_dynamics(X, U, prior, reg), repeats)
    t_cost, cost = measure(lambda: costs.expand(task.cost, X, U), repeats)

    def adaptation():  # what trajopt.step does from the second iteration on
        return [lqr.estimate_cost(ctrl, dyn, cost) for _ in range(3)]

    t_adapt, _ = measure(adaptation, repeats)
    eps = jnp.asarray(1.0 * T)
    t_upd, upd = measure(lambda: lqr.kl_constrained_update(cost, dyn, ctrl, jnp.asarray(1.0), eps), repeats)

    parts = {
        "sampling (threads=1)": t_sample1,
        "sampling (threads=2)": t_sample2,
        "GMM fit + NIW prior (trajopt._prior, warm start)": t_prior,
        "dynamics fit": t_dyn,
        "dynamics fit with the GMM prior": add(t_prior, t_dyn),
        "cost expansion": t_cost,
        "step adaptation (3x estimate_cost)": t_adapt,
        "trajectory update": t_upd,
        "whole iteration (sum)": add(t_sample1, t_prior, t_dyn, t_cost, t_adapt, t_upd),
    }
    kl = float(upd.kl)
    info = dict(
        gmm_info,
        dual_iters=int(upd.iterations),
        kl_rel_err=abs(kl - float(eps)) / float(eps),
        converged=bool(upd.converged),
        mujoco=t_mujoco,
        upd_ms_per_dual_iter=t_upd.ms / max(int(upd.iterations), 1),
    )
    return dict(parts=parts, info=info)


# --------------------------------------------------------------------------------------
# Full trajopt iterations
# --------------------------------------------------------------------------------------


class CompileCounter:
    """Counts XLA compilations (and their seconds) through jax.monitoring."""

    def __init__(self):
        self.count, self.seconds, self.names = 0, 0.0, []
        jax.monitoring.register_event_duration_secs_listener(self._on_event)

    def _on_event(self, event, duration, fun_name="?", **kwargs):
        if event == "/jax/core/compile/backend_compile_duration":
            self.count += 1
            self.seconds += duration
            self.names.append((fun_name, duration))


COMPILES = CompileCounter()


def trajopt_iteration(config, task, sampler, state):
    """One iteration as `policysearch.run.train` runs it; returns the state and a record."""
    c0, s0, n0 = COMPILES.count, COMPILES.seconds, len(COMPILES.names)
    t0 = time.perf_counter()
    key, sample_key = jax.random.split(state.key)
    state = state._replace(key=key)
    traj = sampler.sample(task, trajopt.policy(state), task.train_conditions, config.samples, sample_key)
    t1 = time.perf_counter()
    state, metrics = trajopt.step(config, task, state, traj)
    jax.block_until_ready(state)
    t2 = time.perf_counter()
    inner = metrics["time/gmm_s"] + metrics["time/dynamics_s"] + metrics["time/traj_s"]
    record = dict(sample=t1 - t0, step=t2 - t1, total=t2 - t0, inner=inner, cost=metrics["cost"],
                  events=metrics["events"], compiles=COMPILES.count - c0, compile_s=COMPILES.seconds - s0,
                  compiled=COMPILES.names[n0:])
    return state, record


def bench_trajopt(task: Task, repeats: int, max_warmup: int = 10, seed: int = 0) -> dict:
    """Iterations until one compiles nothing (the GMM buffer fills, K and the warm start settle),
    then `repeats` timed ones."""
    config = trajopt.LQRConfig()
    sampler = LockstepSampler(SamplerConfig())
    state = trajopt.init(config, task, jax.random.PRNGKey(seed))
    warm = []
    while len(warm) < max_warmup and (not warm or warm[-1]["compiles"] > 0):
        state, record = trajopt_iteration(config, task, sampler, state)
        warm.append(record)
    timed = []
    for _ in range(repeats):
        state, record = trajopt_iteration(config, task, sampler, state)
        timed.append(record)
    med = lambda k: statistics.median(r[k] for r in timed)  # noqa: E731
    return dict(
        task=task, conditions=len(task.train_conditions), sample=med("sample"), step=med("step"),
        total=med("total"), overhead=med("step") - med("inner"), warmup=warm,
        timed_compiles=sum(r["compiles"] for r in timed),
        costs=[r["cost"] for r in warm + timed], events=[r["events"] for r in warm + timed if r["events"]],
    )


# --------------------------------------------------------------------------------------
# Report
# --------------------------------------------------------------------------------------


def machine() -> dict:
    cpu = "unknown"
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    return dict(
        nproc=os.cpu_count(), cpu=cpu, python=platform.python_version(), jax=jax.__version__,
        jaxlib=jax.lib.__version__ if hasattr(jax.lib, "__version__") else "", mujoco=mujoco.__version__,
        numpy=np.__version__, backend=jax.default_backend(),
        load=" ".join(f"{x:.2f}" for x in os.getloadavg()),
        date=datetime.datetime.now().astimezone().strftime("%Y-%m-%d %H:%M %Z"),
    )


def fmt_ms(t: Timing) -> str:
    """The median in ms, and the fastest call too where it is 25% faster (a sign of a busy machine)."""
    text = f"{t.ms:.1f}"
    if t.min_s < 0.8 * t.median_s:
        text += f" (min {1e3 * t.min_s:.1f})"
    return text


def part_rows(results: dict) -> tuple[list[str], list[list[str]]]:
    """Header and rows of the per-part table: one column per (dX, dU)."""
    header = ["part (ms, median)"] + [f"dX={dX}, dU={dU}" for dX, dU in results]
    names = list(next(iter(results.values()))["parts"])
    rows = [[name] + [fmt_ms(r["parts"][name]) for r in results.values()] for name in names]
    info = [r["info"] for r in results.values()]
    rows += [
        ["  sampling: MuJoCo stepping alone"] + [fmt_ms(i["mujoco"]) for i in info],
        ["  GMM: K / points"] + [f"{i['K']} / {i['points']}" for i in info],
        ["  GMM: of which NIW prior"] + [fmt_ms(i["niw"]) for i in info],
        ["  GMM: EM iterations (warm start, capped by gmm_warm_iters)"] + [str(i["em_warm"]) for i in info],
        ["  GMM: ms per EM iteration"] + [f"{i['em_iter_ms']:.1f}" for i in info],
        ["  GMM + NIW prior, warm start run to convergence (reference rule)"] + [fmt_ms(i["to_convergence"]) for i in info],
        ["  GMM: EM iterations to convergence from the warm start"] + [str(i["em_converged"]) for i in info],
        ["  GMM + NIW prior from scratch (random init)"] + [fmt_ms(i["scratch"]) for i in info],
        ["  GMM: EM iterations from scratch"] + [str(i["em_scratch"]) for i in info],
        ["  trajectory update: dual iterations"] + [str(i["dual_iters"]) for i in info],
        ["  trajectory update: ms per dual iteration"] + [f"{i['upd_ms_per_dual_iter']:.1f}" for i in info],
        ["  trajectory update: abs(KL - eps) / eps"] + [f"{i['kl_rel_err']:.3f}" for i in info],
    ]
    return header, rows


def compile_rows(results: dict) -> tuple[list[str], list[list[str]]]:
    header = ["first call (s): compile + run"] + [f"dX={dX}, dU={dU}" for dX, dU in results]
    names = ["sampling (threads=1)", "GMM fit + NIW prior (trajopt._prior, warm start)", "dynamics fit", "cost expansion",
             "step adaptation (3x estimate_cost)", "trajectory update"]
    rows = [[name] + [f"{r['parts'][name].first_s:.2f}" for r in results.values()] for name in names]
    return header, rows


def task_label(task: Task) -> str:
    return "point mass (this script)" if isinstance(task, QuadraticTask) else task.id


def trajopt_rows(runs: list[dict]) -> tuple[list[str], list[list[str]]]:
    header = ["task", "dX, dU, T", "conditions", "sampling (ms)", "trajopt.step (ms)", "iteration (ms)",
              "step outside its timed parts (ms)", "compilations in timed iterations",
              "warm-up iterations: s (XLA compilations)"]
    rows = []
    for r in runs:
        task = r["task"]
        rows.append([
            task_label(task), f"{task.dX}, {task.dU}, {task.T}", str(r["conditions"]), f"{1e3 * r['sample']:.0f}",
            f"{1e3 * r['step']:.0f}", f"{1e3 * r['total']:.0f}", f"{1e3 * r['overhead']:.0f}", str(r["timed_compiles"]),
            ", ".join(f"{w['total']:.1f} ({w['compiles']})" for w in r["warmup"]),
        ])
    return header, rows


def task_targets_section() -> list[str]:
    """The task suite's learning targets, copied from docs/tasks.md (measured by `pytest -m slow`)."""
    path = Path(__file__).resolve().parent.parent / "docs" / "tasks.md"
    if not path.is_file():
        return []
    text = path.read_text()
    start = text.find("## Targets")
    if start < 0:
        return []
    body = text[start:].split("\n", 1)[1]
    return ["## Task targets (from docs/tasks.md; `make benchmark` runs the slow tests that check them)",
            "", body.strip(), ""]


def target_lines(results: dict) -> list[tuple[str, bool | None]]:
    """(sentence, met) per target; met is None when the size was not measured."""
    lines = []
    r = results.get(TARGET_SIZE)
    where = f"dX={TARGET_SIZE[0]}, dU={TARGET_SIZE[1]}"
    for name, target in TARGETS_MS.items():
        if r is None:
            lines.append((f"{name}: target <= {target:.0f} ms at {where}: not measured (--quick)", None))
            continue
        ms = r["parts"][name].ms
        met = ms <= target
        lines.append((f"{name}: {ms:.1f} ms (median), target <= {target:.0f} ms at {where}: "
                      f"**{'met' if met else 'missed'}** ({ms / target:.1f}x the target)", met))
    return lines


def rich_table(title: str, header: list[str], rows: list[list[str]]) -> Table:
    table = Table(title=title)
    for i, h in enumerate(header):
        table.add_column(h, justify="left" if i == 0 else "right")
    for row in rows:
        table.add_row(*row)
    return table


def markdown_table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join(["---"] + ["---:"] * (len(header) - 1)) + "|"]
    # Markdown drops leading spaces: indent the detail rows with em spaces.
    lines += ["| " + " | ".join([row[0].replace("  ", "&emsp;", 1) if row[0].startswith("  ") else row[0]] + row[1:]) + " |"
              for row in rows]
    return "\n".join(lines)


def observations(results: dict, runs: list[dict]) -> list[str]:
    """Sentences computed from the numbers (so they stay true when the tables are regenerated)."""
    lines = []
    gmm_row = "GMM fit + NIW prior (trajopt._prior, warm start)"
    for (dX, dU), r in results.items():
        parts, i = r["parts"], r["info"]
        share = parts[gmm_row].median_s / parts["whole iteration (sum)"].median_s
        lines.append(
            f"dX={dX}, dU={dU}: the GMM is {100 * share:.0f}% of the iteration: {i['em_warm']} EM "
            f"iteration{'' if i['em_warm'] == 1 else 's'} "
            f"(warm start, capped; {i['em_converged']} to converge from it, {i['em_scratch']} from scratch) of "
            f"about {i['em_iter_ms']:.1f} ms each, for K = {i['K']} clusters over {i['points']} points of "
            f"dimension {2 * dX + dU}."
        )
    r = results.get(TARGET_SIZE)
    if r is not None:
        i = r["info"]
        fixed = r["parts"]["dynamics fit"].median_s + (r["parts"][gmm_row].median_s - 1e-3 * i["em_iter_ms"] * i["em_warm"])
        budget = (TARGETS_MS["dynamics fit with the GMM prior"] / 1e3 - fixed) / (1e-3 * max(i["em_iter_ms"], 1e-6))
        lines.append(
            f"At dX={TARGET_SIZE[0]}, dU={TARGET_SIZE[1]} the {TARGETS_MS['dynamics fit with the GMM prior']:.0f} ms "
            f"budget of the dynamics fit with the GMM prior leaves room for about {max(budget, 0):.0f} EM iterations "
            "at this cost per iteration."
        )
    slower = [r for r in results.values() if r["parts"]["sampling (threads=2)"].median_s > r["parts"]["sampling (threads=1)"].median_s]
    lines.append(
        f"Sampling with threads=2 is slower than with threads=1 at {len(slower)} of {len(results)} sizes; MuJoCo's own "
        "work is the *MuJoCo stepping alone* row, the rest of the sampling time is the sampler's Python."
    )
    def longest(records, n=3):
        count, secs = collections.Counter(), collections.Counter()
        for name, duration in (c for w in records for c in w["compiled"]):
            count[name] += 1
            secs[name] += duration
        return ", ".join(f"{name} x{count[name]} ({secs[name]:.1f} s)" for name, _ in secs.most_common(n)) or "none"

    for run in runs:
        warm = run["warmup"]
        lines.append(
            f"{task_label(run['task'])}: the first {len(warm)} iterations take {sum(w['total'] for w in warm):.1f} s "
            f"together ({sum(w['compiles'] for w in warm)} XLA compilations, {sum(w['compile_s'] for w in warm):.1f} s "
            f"of XLA compile time) against {1e3 * run['total']:.0f} ms per iteration later. Longest compilations in "
            f"the first iteration: {longest(warm[:1])}; after it: {longest(warm[1:])}."
        )
    return lines


def write_markdown(path: str, tables: list[tuple[str, list[str], list[list[str]]]], info: dict,
                   targets: list[str], notes: list[str], runs: list[dict], args) -> None:
    m = info
    flags = f"--repeats {args.repeats}" + (" --quick" if args.quick else "")
    parts = [
        "# Benchmarks: time per iteration",
        "",
        "Generated by `benchmarks/iteration_timing.py` (do not edit by hand). `make benchmark` regenerates it:",
        "",
        "    python benchmarks/iteration_timing.py --write docs/benchmarks.md",
        "",
        f"(this file came from a run with `{flags}`).",
        "",
        "## What is measured",
        "",
        f"The parts of one iteration of the KL-constrained LQR for **one condition with N = {N} samples**,",
        f"T = {T}, on a planar chain of dX/2 hinge joints in a horizontal plane with motors on the first",
        f"dU joints (MJCF generated by the script, timestep 0.01 s, frame_skip {FRAME_SKIP}, state",
        "[qpos, qvel], quadratic cost on x and u). Each part is called once to compile (that first call",
        f"is in the second table) and then timed {args.repeats} times; the tables give the median, with",
        "`jax.block_until_ready` on JAX outputs. Where the fastest call was more than 20% faster than",
        "the median, it is shown as well (`min`), usually a sign that the machine was busy.",
        "",
        f"- *sampling*: {N} rollouts of the initial linear-Gaussian controller (`init_lqr`, action",
        "  variance 1) with `LockstepSampler`, 1 and 2 MuJoCo threads; *MuJoCo stepping alone* is the",
        "  same mj_step/mj_forward calls without the sampler;",
        f"- *GMM fit + NIW prior*: `trajopt._prior` as `trajopt.step` calls it: `gmm.fit` on a full",
        f"  buffer of {BUFFER} trajectories ({BUFFER} (T-1) transitions, default LQRConfig), then",
        "  `gmm.niw_prior` for the 5 current samples. *Warm start*: EM starts from the mixture fitted",
        "  to the previous buffer, as in training once the buffer is full. Here the previous buffer is",
        f"  {BUFFER} other rollouts of the same controller and the current one the newest {BUFFER - N} of",
        f"  those plus the {N} current samples (in training the controller also changes between",
        "  iterations). The warm start runs at most `gmm_warm_iters` EM iterations (the default cap;",
        "  docs/design.md gives the measurements behind it); *run to convergence* lifts the cap to",
        "  `gmm_iters`, i.e. the reference code's stopping rule. *From scratch* is the random-assignment",
        "  start used while the buffer fills. EM iterations are counted by bisecting on the cap (EM is",
        "  deterministic); *ms per EM iteration* is (time to convergence - time with no EM iteration)",
        "  / iterations;",
        "- *dynamics fit*: `fit_dynamics` with that prior; *dynamics fit with the GMM prior* is",
        "  GMM fit + NIW prior + dynamics fit;",
        "- *cost expansion*: `costs.expand` over the 5 samples;",
        "- *step adaptation*: the three `lqr.estimate_cost` calls `trajopt.step` makes from its",
        "  second iteration on;",
        "- *trajectory update*: `lqr.kl_constrained_update` with its dual search on the dynamics",
        "  fitted to the rollouts and the cost expanded there, previous controller = the sampled one,",
        "  eps = 1.0 T, eta0 = 1;",
        "- *whole iteration*: the sum of the rows above (sampling with threads=1).",
        "",
        "The last table times full `policysearch.algos.trajopt` iterations as `policysearch.run.train`",
        "runs them (`sampler.sample` + `trajopt.step`, default `LQRConfig`, 5 samples per condition,",
        "sampler threads=1) on the registered `reacher2d` task (2 conditions, T = 50) and on a",
        "4-dimensional point mass with 2 conditions built in the script (T = 100). Iterations run until",
        "one compiles nothing (the GMM buffer fills, so K and the warm start settle); those warm-up",
        "iterations are listed with their XLA compilation counts, and the median of the following ones",
        "is reported. *step outside its timed parts* is `trajopt.step`'s time minus its own",
        "`time/gmm_s`, `time/dynamics_s` and `time/traj_s` (cost evaluation, metrics, bookkeeping).",
        "",
        "## Machine",
        "",
        f"- {m['nproc']} CPU cores (`nproc`), {m['cpu']}; JAX backend: {m['backend']}",
        f"- Python {m['python']}, jax {m['jax']}, mujoco {m['mujoco']}, numpy {m['numpy']}",
        f"- run on {m['date']}; load average (1, 5, 15 min) {m['load']} at the start and",
        f"  {m['load_end']} at the end (the machine is shared, so numbers can be noisy); the whole",
        f"  benchmark took {m['elapsed_s']:.0f} s",
        "",
    ]
    for title, header, rows in tables:
        parts += [f"## {title}", "", markdown_table(header, rows), ""]
    parts += ["## Targets", ""] + [f"- {line}" for line in targets] + [""]
    parts += ["## Where the time goes", ""] + [f"- {line}" for line in notes] + [""]
    parts += task_targets_section()
    point = next((r for r in runs if isinstance(r["task"], QuadraticTask)), None)
    if point is not None:
        parts += [
            "## Comparison with the reference implementation",
            "",
            "The public Python-2 reference code of the paper's authors is reported to take about",
            f"{REFERENCE_POINT_MASS_S} s per iteration on a point mass with 2 conditions. **That is their",
            "published/observed figure, not something we ran or checked**; their task, machine and",
            "settings differ from ours. Our point mass with 2 conditions (this script's, T = 100,",
            f"5 samples per condition, default LQRConfig): {1e3 * point['total']:.0f} ms per iteration",
            "(median after warm-up, last table).",
            "",
        ]
    with open(path, "w") as f:
        f.write("\n".join(parts))


# --------------------------------------------------------------------------------------


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--write", metavar="PATH", help="write the markdown report (docs/benchmarks.md)")
    p.add_argument("--repeats", type=int, default=5, help="timed calls per part after the warm-up (default 5)")
    p.add_argument("--quick", action="store_true",
                   help="smoke run: smallest size only, at most 2 repeats, at most 2 trajopt warm-up iterations")
    args = p.parse_args(argv)
    if args.quick:
        args.repeats = min(args.repeats, 2)
    console = Console()
    if not console.is_terminal:
        console = Console(width=150)
    info = machine()
    console.print(f"[bold]policysearch iteration timing[/] on {info['nproc']} x {info['cpu']}, "
                  f"jax {info['jax']}, mujoco {info['mujoco']}, load {info['load']}")
    t_start = time.perf_counter()

    results = {}
    for i, (dX, dU) in enumerate(SIZES[:1] if args.quick else SIZES):
        console.print(f"parts of one iteration: dX={dX}, dU={dU} ...")
        results[(dX, dU)] = bench_size(dX, dU, args.repeats, jax.random.PRNGKey(i))

    runs = []
    for task in (make("reacher2d"), point_mass_task()):
        console.print(f"trajopt iterations: {task_label(task)} ...")
        runs.append(bench_trajopt(task, args.repeats, max_warmup=2 if args.quick else 10))

    tables = [
        (f"One iteration, one condition, N = {N}, T = {T}", *part_rows(results)),
        ("Compilation: first call of each part", *compile_rows(results)),
        ("Full trajopt iterations (all conditions)", *trajopt_rows(runs)),
    ]
    for title, header, rows in tables:
        console.print(rich_table(title, header, rows))
    targets = target_lines(results)
    for line, met in targets:
        console.print({True: "[green]", False: "[red]", None: "[yellow]"}[met] + line.replace("**", ""))
    notes = observations(results, runs)
    for line in notes:
        console.print("- " + line)
    for r in runs:
        if r["events"]:
            console.print(f"[yellow]{task_label(r['task'])} events: {r['events']}")
    info["elapsed_s"] = time.perf_counter() - t_start
    info["load_end"] = " ".join(f"{x:.2f}" for x in os.getloadavg())
    console.print(f"total benchmark time {info['elapsed_s']:.0f} s")
    if args.write:
        write_markdown(args.write, tables, info, [line for line, _ in targets], notes, runs, args)
        console.print(f"wrote {args.write}")


if __name__ == "__main__":
    main()
