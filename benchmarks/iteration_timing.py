"""Timing of the `lqr` algorithm's iterations (`policysearch.algos.lqr_flm` on the LQR core
`policysearch.local_lqr`), part by part and whole, and of a cold start.

1. Headline: one lqr iteration at dX=26, dU=7, T=50, 2 conditions x 5 samples on the
   benchmark chain (13 hinge joints, 7 motors; starts straight and at 0.1 rad), through
   `lqr_flm.init/policy/step` and `LockstepSampler`: sampling, `local_lqr.update` alone and
   `lqr_flm.step` (update + metrics), median over the steady iterations (GMM buffer full).
2. Parts of one iteration for ONE condition with N = 5 samples, T = 100, (dX, dU) in
   {(10, 3), (26, 7), (40, 10)} (one warm-up call, then the median of --repeats calls, JAX
   outputs blocked on): sampling (threads=1 and 2); the GMM + NIW prior through
   `local_lqr._gmm_prior` (warm start with the default gmm_warm_iters, run to convergence,
   from scratch); `fit_dynamics` with that prior; `costs.expand`; the step adaptation (the
   one `lqr.estimate_cost` `local_lqr._improve_one` makes);
   `lqr.kl_constrained_update`; and the whole `local_lqr.update` for that one condition.
   A second table gives every part's first call (compilation + one run).
3. Full iterations (`lqr_flm.init/policy/step`, `LockstepSampler`) on the registered task
   suite (SUITE; --quick: reacher2d) and a point mass built here (2 conditions, T = 100),
   with the XLA compilations of every warm-up iteration.
4. Cold start: benchmarks/cold_start.py's measurement (`policysearch train` on reacher2d with
   an empty and then a warm XLA cache; `--help`, `train --help`, `tasks`, `algos`).

    python benchmarks/iteration_timing.py                              # print the tables
    python benchmarks/iteration_timing.py --write docs/benchmarks.md   # and write the doc
    python benchmarks/iteration_timing.py --quick                      # smoke run
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import datetime
import math
import os
import platform
import statistics
import sys
import tempfile
import time
import types
from pathlib import Path
from typing import Callable

HERE = Path(__file__).resolve().parent
if str(HERE) not in sys.path:
    sys.path.insert(0, str(HERE))

import policysearch  # noqa: E402  (enables float64, OPENBLAS_NUM_THREADS=1)
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import mujoco  # noqa: E402
import numpy as np  # noqa: E402
from rich.console import Console  # noqa: E402
from rich.table import Table  # noqa: E402

from policysearch import costs, gmm, local_lqr, lqr  # noqa: E402
from policysearch.algos import lqr_flm  # noqa: E402
from policysearch.dynamics import fit_dynamics  # noqa: E402
from policysearch.sampler import LinearGaussianPolicy, LockstepSampler, SamplerConfig  # noqa: E402
from policysearch.tasks import make  # noqa: E402
from policysearch.tasks.base import Task  # noqa: E402

import cold_start  # noqa: E402  (benchmarks/cold_start.py)
from _page import section_of  # noqa: E402
from _tasks import FRAME_SKIP, QuadraticTask, chain_task, headline_chain_task, point_mass_task  # noqa: E402

T = 100  # control steps per episode of the per-part table
N = 5  # samples per condition per iteration (lqr.samples)
SIZES = ((10, 3), (26, 7), (40, 10))
TARGET_SIZE = (26, 7)
TARGETS_MS = {"dynamics fit with the GMM prior": 100.0, "trajectory update": 50.0}  # per part, T = 100
HEADLINE_T = 50
HEADLINE_TARGET_MS = 60.0  # steady state: one lqr iteration, sampling excluded
REFERENCE_HEADLINE_S = "0.56-0.9"  # the authors' NumPy code on the headline chain, measured in an earlier session
COLD_TASK, COLD_ALGO, COLD_ITERATIONS = "reacher2d", "lqr", 10
SUITE = ("reacher2d", "peg2d", "peg3d", "octopus", "swimmer", "hopper", "walker")
"""The registered tasks whose full lqr iterations are timed (--quick: reacher2d only)."""
COLD_RATIO_TARGET, FIRST_ROW_TARGET_S, LISTING_TARGET_S = 2.0, 5.0, 0.5
LISTINGS = (["--help"], ["train", "--help"], ["tasks"], ["algos"])  # as cold_start.main times them
OTHER_SECTIONS = ("## Baselines: one update", "## iLQR: one iteration on the humanoid")
"""Sections of docs/benchmarks.md written by benchmarks/baseline_timing.py and ilqr_timing.py
(each replaces its own): --write carries them over from the file it replaces."""

CONFIG = lqr_flm.Config()  # the lqr defaults (samples = 5, buffer_size = 20, gmm_warm_iters = 1)
BUFFER = CONFIG.buffer_size
GMM_ROW = "GMM fit + NIW prior (local_lqr._gmm_prior, warm start)"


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
    med = sum(t.median_s for t in timings)
    return Timing(sum(t.first_s for t in timings), [med, sum(t.min_s for t in timings)], median=med)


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

    def mark(self):
        return self.count, self.seconds, len(self.names)

    def since(self, mark) -> dict:
        c0, s0, n0 = mark
        return dict(compiles=self.count - c0, compile_s=self.seconds - s0, compiled=self.names[n0:])


COMPILES = CompileCounter()


# --------------------------------------------------------------------------------------
# The parts of one iteration, one condition
# --------------------------------------------------------------------------------------


def single(tree):
    """A pytree as a one-condition stack (leading axis M = 1)."""
    return jax.tree.map(lambda a: jnp.asarray(a)[None], tree)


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


# `_gmm_prior` as `local_lqr._local_model_one` calls it (the config static, as in `update`).
gmm_prior = jax.jit(local_lqr._gmm_prior, static_argnums=0)


def _gmm_prior_capped(config, warm_iters, iters, key, bX, bU, count, X, U, last, last_k):
    """`_gmm_prior` with its EM caps traced (one compilation for every cap): config's other
    fields, read from a stand-in object."""
    fields = {f.name: getattr(config, f.name) for f in dataclasses.fields(config)}
    cfg = types.SimpleNamespace(**{**fields, "gmm_warm_iters": warm_iters, "gmm_iters": iters})
    return local_lqr._gmm_prior(cfg, key, bX, bU, count, X, U, last, last_k)


gmm_prior_capped = jax.jit(_gmm_prior_capped, static_argnums=0)


def em_iterations(run: Callable[[int], object], cap: int) -> int:
    """EM iterations the fit run(cap) takes: the smallest cap that gives the same mixture as
    `cap` (a bisection; EM is deterministic)."""
    final = np.asarray(run(cap)[1].mu)
    lo, hi = 0, cap
    while lo < hi:
        mid = (lo + hi) // 2
        lo, hi = (lo, mid) if np.array_equal(np.asarray(run(mid)[1].mu), final) else (mid + 1, hi)
    return lo


def bench_gmm(config, task, buffer, prev_buffer, X, U, key, repeats):
    """GMM over the full buffer and the NIW prior of the current samples through
    `local_lqr._gmm_prior`.

    Warm start: the last mixture is the one fitted to prev_buffer (as in training once the
    buffer is full and K no longer changes); from scratch: no last mixture (K = 0: a random
    assignment, as while the buffer fills).
    """
    Kmax, Dp = config.max_clusters, 2 * task.dX + task.dU
    none = (gmm.GMM(jnp.zeros(Kmax), jnp.zeros((Kmax, Dp)), jnp.zeros((Kmax, Dp, Dp))), jnp.asarray(0, jnp.int32))
    count = jnp.asarray(config.buffer_size, jnp.int32)

    def prior(cfg=config, buf=buffer, last=none):
        return gmm_prior(cfg, key, *buf, count, X, U, last[0], last[1])

    t0 = time.perf_counter()
    _, prev_mix, prev_k = jax.block_until_ready(prior(buf=prev_buffer))  # compiles
    first_s = time.perf_counter() - t0
    warm_last = (prev_mix, prev_k)
    t_warm, (prior_warm, mix, K) = measure(lambda: prior(last=warm_last), repeats)
    t_warm.first_s = first_s  # the compiling call was the one on the previous buffer
    t_scratch, _ = measure(prior, repeats)
    converge = dataclasses.replace(config, gmm_warm_iters=config.gmm_iters)  # the reference code's rule
    t_converged, _ = measure(lambda: prior(converge, last=warm_last), repeats)

    def capped(warm_iters, iters, last):
        return gmm_prior_capped(config, jnp.asarray(warm_iters), jnp.asarray(iters), key, *buffer, count, X, U,
                                last[0], last[1])

    em_warm = em_iterations(lambda c: capped(c, config.gmm_iters, warm_last), config.gmm_warm_iters)
    em_converged = em_iterations(lambda c: capped(c, config.gmm_iters, warm_last), config.gmm_iters)
    em_scratch = em_iterations(lambda c: capped(config.gmm_warm_iters, c, none), config.gmm_iters)
    t_no_em, _ = measure(lambda: capped(0, config.gmm_iters, warm_last), repeats)
    t_capped, _ = measure(lambda: capped(em_converged, config.gmm_iters, warm_last), repeats)

    n_points = config.buffer_size * (task.T - 1)
    xi = gmm.transitions(X, U)
    log_resp = gmm.responsibilities(mix, xi).reshape(X.shape[0], task.T - 1, -1)
    niw = jax.jit(gmm.niw_prior_from_responsibilities)
    t_niw, _ = measure(lambda: niw(mix, log_resp, n_points, config.prior_strength), repeats)
    info = dict(
        K=int(K), points=n_points, scratch=t_scratch, niw=t_niw, em_warm=em_warm, em_scratch=em_scratch,
        to_convergence=t_converged, em_converged=em_converged,
        em_iter_ms=(t_capped.ms - t_no_em.ms) / max(em_converged, 1),
    )
    return t_warm, prior_warm, (prev_mix, prev_k), info


# The step adaptation as `local_lqr._improve_one` computes it (default anchor): "previous"
# and "predicted" are stored in the state (TrajState.J_prev, J_pred) by the last accepted
# iteration, so it is one Laplace estimate, "actual" = J(ctrl, new model).
STEP_ROW = "step adaptation (1x lqr.estimate_cost; previous, predicted stored)"
step_adaptation = lqr.estimate_cost  # jitted


def bench_size(dX: int, dU: int, repeats: int, key) -> dict:
    """All parts of one iteration for the chain with state dX and action dU, one condition."""
    config = CONFIG
    task = chain_task(dX, dU, T)
    cond = task.train_conditions[0]
    goal = jnp.asarray(task.condition_goal(cond))
    base = local_lqr.init(config, task)  # one condition: its initial controller and an empty history
    ctrl = jax.tree.map(lambda a: a[0], base.ctrl)
    policy = LinearGaussianPolicy(base.ctrl)
    k_sample, k_buffer, k_gmm, k_update = jax.random.split(key, 4)

    t_sample1, traj = bench_sampling(task, policy, cond, k_sample, repeats, threads=1)
    t_sample2, _ = bench_sampling(task, policy, cond, k_sample, repeats, threads=2)
    t_mujoco = mujoco_only(task, cond, repeats)
    X, U = jnp.asarray(traj.X[0]), jnp.asarray(traj.U[0])
    # The buffer: the newest 15 of 20 older trajectories of the same controller and the 5
    # current ones; the 20 older ones are the previous iteration's buffer (warm-start check).
    older = LockstepSampler().sample(task, policy, [cond], BUFFER, k_buffer)
    oX, oU = jnp.asarray(older.X[0]), jnp.asarray(older.U[0])
    bX, bU = jnp.concatenate([oX[N:], X]), jnp.concatenate([oU[N:], U])

    t_prior, prior, (prev_mix, prev_k), gmm_info = bench_gmm(config, task, (bX, bU), (oX, oU), X, U, k_gmm, repeats)
    t_dyn, dyn = measure(lambda: fit_dynamics(X, U, prior, config.dynamics_reg), repeats)
    t_cost, cost = measure(lambda: costs.expand(task.cost, X, U, goal), repeats)
    t_adapt, _ = measure(lambda: step_adaptation(ctrl, dyn, cost), repeats)
    eps = jnp.asarray(config.kl_step * T)
    dual = lqr.DualConfig(max_iters=config.dual_iters)
    t_upd, upd = measure(lambda: lqr.kl_constrained_update(cost, dyn, ctrl, jnp.asarray(1.0), eps, dual), repeats)

    # The whole core for this condition: the state holds the 20 older trajectories and the
    # mixture fitted to them (update pushes the 5 samples: the buffer above, a warm start);
    # no accepted iteration yet, so step_mult stays 1 and eps = kl_step T as in the update
    # row (the step adaptation is computed all the same: the program selects its result).
    state = base._replace(
        buf_X=oX[None], buf_U=oU[None], buf_count=jnp.asarray([BUFFER], jnp.int32),
        gmm=single(prev_mix), gmm_k=jnp.asarray([prev_k], jnp.int32),
    )
    goals = jnp.asarray(task.condition_goals(task.train_conditions))
    t_core, (_, core_info) = measure(
        lambda: local_lqr.update(config, task.cost, state, traj.X, traj.U, traj.diverged, goals, k_update), repeats)

    parts_sum = add(t_prior, t_dyn, t_cost, t_adapt, t_upd)
    parts = {
        "sampling (threads=1)": t_sample1,
        "sampling (threads=2)": t_sample2,
        GMM_ROW: t_prior,
        "dynamics fit (fit_dynamics with that prior)": t_dyn,
        "dynamics fit with the GMM prior": add(t_prior, t_dyn),
        "cost expansion (costs.expand)": t_cost,
        STEP_ROW: t_adapt,
        "trajectory update": t_upd,
        "sum of the parts above (no sampling)": parts_sum,
        "local_lqr.update, this condition (whole core)": t_core,
        "whole iteration (sampling threads=1 + local_lqr.update)": add(t_sample1, t_core),
    }
    kl = float(upd.kl)
    status = int(np.asarray(core_info.status)[0])
    info = dict(
        gmm_info,
        dual_iters=int(upd.iterations),
        kl_rel_err=abs(kl - float(eps)) / float(eps),
        converged=bool(upd.converged),
        mujoco=t_mujoco,
        upd_ms_per_dual_iter=t_upd.ms / max(int(upd.iterations), 1),
        core_status=local_lqr.EVENTS.get(status, "ok"),
        core_dual_iters=int(np.asarray(core_info.dual_iters)[0]),
        core_beyond_ms=t_core.ms - parts_sum.ms,
    )
    return dict(parts=parts, info=info)


# --------------------------------------------------------------------------------------
# Full lqr iterations
# --------------------------------------------------------------------------------------


def lqr_iteration(config, task, sampler, state, time_update: bool = False):
    """One iteration as `policysearch.run.train` runs it (split the key, sample, step);
    returns the new state and a record. With time_update, `local_lqr.update` is then run
    (and timed) alone on the step's inputs, outside the iteration's time."""
    mark = COMPILES.mark()
    t0 = time.perf_counter()
    key, sample_key = jax.random.split(state.key)
    state = state._replace(key=key)
    traj = sampler.sample(task, lqr_flm.policy(config, state, task), task.train_conditions, config.samples,
                          sample_key)
    t1 = time.perf_counter()
    new_state, metrics = lqr_flm.step(config, task, state, traj)
    jax.block_until_ready(new_state)
    t2 = time.perf_counter()
    record = dict(sample=t1 - t0, step=t2 - t1, total=t2 - t0, update=math.nan, cost=metrics["cost"],
                  events=metrics["events"], **COMPILES.since(mark))
    if time_update:
        _, sub = jax.random.split(state.key)  # the key lqr_flm.step gave update
        t3 = time.perf_counter()
        jax.block_until_ready(local_lqr.update(config, task.cost, state.traj, traj.X, traj.U, traj.diverged,
                                               task.condition_goals(task.train_conditions), sub))
        record["update"] = time.perf_counter() - t3
    return new_state, record


def bench_lqr(task: Task, warmup: int, repeats: int, seed: int = 0, time_update: bool = False) -> dict:
    """`warmup` iterations (compilations counted), then `repeats` timed ones (medians)."""
    config = CONFIG
    sampler = LockstepSampler(SamplerConfig())
    state = lqr_flm.init(config, task, jax.random.PRNGKey(seed))
    warm, timed = [], []
    for i in range(warmup + repeats):
        state, record = lqr_iteration(config, task, sampler, state, time_update)
        (warm if i < warmup else timed).append(record)
    med = lambda k: statistics.median(r[k] for r in timed)  # noqa: E731
    return dict(
        task=task, conditions=len(task.train_conditions), sample=med("sample"), update=med("update"),
        step=med("step"), total=med("total"), warmup=warm, timed=timed,
        timed_compiles=[r["compiles"] for r in timed],
        events=[r["events"] for r in warm + timed if r["events"]],
    )


def steady_warmup() -> int:
    """Iterations until the GMM buffer is full: from the next one on K no longer changes and
    the GMM warm-starts (steady state)."""
    return math.ceil(CONFIG.buffer_size / CONFIG.samples)


# --------------------------------------------------------------------------------------
# Cold start (benchmarks/cold_start.py)
# --------------------------------------------------------------------------------------


def bench_cold_start(iterations: int, repeats: int) -> dict:
    """cold_start.main's measurement: `policysearch train` with an empty, then the warm XLA
    cache (each into a fresh run directory), and the CLI listings' answer times (median)."""
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        cold = cold_start.train_once(COLD_TASK, COLD_ALGO, iterations, tmp / "xla", tmp / "cold")
        warm = cold_start.train_once(COLD_TASK, COLD_ALGO, iterations, tmp / "xla", tmp / "warm")
        env = dict(os.environ, POLICYSEARCH_COMPILATION_CACHE=str(tmp / "xla"))
        listing = {" ".join(c): statistics.median(cold_start.timed(cold_start.CLI + c, env) for _ in range(repeats))
                   for c in LISTINGS}
    return dict(iterations=iterations, repeats=repeats, cold=cold, warm=warm, listing=listing)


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
        mujoco=mujoco.__version__, numpy=np.__version__, backend=jax.default_backend(),
        load=" ".join(f"{x:.2f}" for x in os.getloadavg()),
        date=datetime.datetime.now().astimezone().strftime("%Y-%m-%d %H:%M %Z"),
    )


def fmt_ms(t: Timing) -> str:
    """The median in ms, and the fastest call too where it is 20% faster (a sign of a busy machine)."""
    text = f"{t.ms:.1f}"
    if t.min_s < 0.8 * t.median_s:
        text += f" (min {1e3 * t.min_s:.1f})"
    return text


def task_label(task: Task) -> str:
    return task.label if isinstance(task, QuadraticTask) else task.id


def warmup_text(run: dict) -> str:
    return ", ".join(f"{w['total']:.1f} ({w['compiles']})" for w in run["warmup"])


def headline_rows(run: dict) -> tuple[list[str], list[list[str]]]:
    header = ["one lqr iteration (ms, median of the steady iterations)", "ms"]
    rows = [
        ["sampling (LockstepSampler, threads=1, 2 x 5 rollouts)", f"{1e3 * run['sample']:.1f}"],
        ["local_lqr.update (one program, both conditions)", f"{1e3 * run['update']:.1f}"],
        ["lqr_flm.step (update + metrics): the iteration without sampling", f"{1e3 * run['step']:.1f}"],
        ["iteration (sampling + lqr_flm.step)", f"{1e3 * run['total']:.1f}"],
        ["  steady iterations timed", str(len(run["timed"]))],
        ["  warm-up iterations (buffer filling): s (XLA compilations)", warmup_text(run)],
        ["  XLA compilations in the timed iterations", ", ".join(map(str, run["timed_compiles"]))],
    ]
    return header, rows


def part_rows(results: dict) -> tuple[list[str], list[list[str]]]:
    """Header and rows of the per-part table: one column per (dX, dU)."""
    header = ["part (ms, median)"] + [f"dX={dX}, dU={dU}" for dX, dU in results]
    names = list(next(iter(results.values()))["parts"])
    rows = [[name] + [fmt_ms(r["parts"][name]) for r in results.values()] for name in names]
    info = [r["info"] for r in results.values()]
    rows += [
        ["  sampling: MuJoCo stepping alone"] + [fmt_ms(i["mujoco"]) for i in info],
        ["  GMM: K / points"] + [f"{i['K']} / {i['points']}" for i in info],
        ["  GMM: of which NIW prior (from the fit's responsibilities)"] + [fmt_ms(i["niw"]) for i in info],
        ["  GMM: EM iterations (warm start, capped by gmm_warm_iters)"] + [str(i["em_warm"]) for i in info],
        ["  GMM: ms per EM iteration"] + [f"{i['em_iter_ms']:.1f}" for i in info],
        ["  GMM + NIW prior, warm start run to convergence (reference rule)"] + [fmt_ms(i["to_convergence"]) for i in info],
        ["  GMM: EM iterations to convergence from the warm start"] + [str(i["em_converged"]) for i in info],
        ["  GMM + NIW prior from scratch (random assignment)"] + [fmt_ms(i["scratch"]) for i in info],
        ["  GMM: EM iterations from scratch"] + [str(i["em_scratch"]) for i in info],
        ["  trajectory update: dual iterations"] + [str(i["dual_iters"]) for i in info],
        ["  trajectory update: ms per dual iteration"] + [f"{i['upd_ms_per_dual_iter']:.1f}" for i in info],
        ["  trajectory update: abs(KL - eps) / eps"] + [f"{i['kl_rel_err']:.3f}" for i in info],
        ["  local_lqr.update minus the sum of the parts (ms)"] + [f"{i['core_beyond_ms']:+.1f}" for i in info],
        ["  local_lqr.update: status / dual iterations"] + [f"{i['core_status']} / {i['core_dual_iters']}" for i in info],
    ]
    return header, rows


COMPILE_PARTS = ["sampling (threads=1)", GMM_ROW, "dynamics fit (fit_dynamics with that prior)",
                 "cost expansion (costs.expand)", STEP_ROW, "trajectory update",
                 "local_lqr.update, this condition (whole core)"]


def compile_rows(results: dict) -> tuple[list[str], list[list[str]]]:
    header = ["first call (s): compile + run"] + [f"dX={dX}, dU={dU}" for dX, dU in results]
    rows = [[name] + [f"{r['parts'][name].first_s:.2f}" for r in results.values()] for name in COMPILE_PARTS]
    return header, rows


def lqr_rows(runs: list[dict]) -> tuple[list[str], list[list[str]]]:
    header = ["task", "dX, dU, T", "conditions", "sampling (ms)", "lqr_flm.step (ms)", "iteration (ms)",
              "XLA compilations in the timed iterations", "warm-up iterations: s (XLA compilations)"]
    rows = []
    for r in runs:
        task = r["task"]
        rows.append([
            task_label(task), f"{task.dX}, {task.dU}, {task.T}", str(r["conditions"]), f"{1e3 * r['sample']:.0f}",
            f"{1e3 * r['step']:.0f}", f"{1e3 * r['total']:.0f}", ", ".join(map(str, r["timed_compiles"])),
            warmup_text(r),
        ])
    return header, rows


def cold_rows(cold: dict) -> list[tuple[str, list[str], list[list[str]]]]:
    run_header = ["XLA cache", "whole command (s)", "first row wall_s", "last row wall_s"]
    run_rows = [[name, f"{r['total_s']:.1f}", f"{r['first_row_s']:.2f}", f"{r['last_row_s']:.2f}"]
                for name, r in (("empty (cold)", cold["cold"]), ("warm", cold["warm"]))]
    list_header = ["command", "answer (s, median)"]
    list_rows = [[f"policysearch {c}", f"{t:.2f}"] for c, t in cold["listing"].items()]
    it = cold["iterations"]
    return [
        (f"Cold start: `policysearch train --task {COLD_TASK} --algo {COLD_ALGO} --iterations {it}`", run_header,
         run_rows),
        (f"Cold start: command-line listings (median of {cold['repeats']})", list_header, list_rows),
    ]


def task_targets_section() -> list[str]:
    """The task suite's learning targets, copied from docs/tasks.md (measured by `pytest -m slow`)."""
    path = HERE.parent / "docs" / "tasks.md"
    if not path.is_file():
        return []
    text = path.read_text()
    start = text.find("## Targets")
    if start < 0:
        return []
    body = text[start:].split("\n", 1)[1]
    return ["## Task targets (from docs/tasks.md; `make benchmark` runs the slow tests that check them)",
            "", body.strip(), ""]


def verdict(value: float, target: float, unit: str, what: str) -> tuple[str, bool]:
    met = value <= target
    return (f"{what}: {value:.{1 if unit == 'ms' else 2}f} {unit}, target <= {target:g} {unit}: "
            f"**{'met' if met else 'not met'}** ({value / target:.2f}x the target)", met)


def target_lines(headline: dict | None, results: dict, cold: dict | None) -> list[tuple[str, bool | None]]:
    """(sentence, met) per target; met is None when it was not measured."""
    lines = []
    if headline is not None:
        line, met = verdict(1e3 * headline["step"], HEADLINE_TARGET_MS, "ms",
                            "steady state: one lqr iteration (sampling excluded; lqr_flm.step, median) at "
                            f"dX=26, dU=7, T={HEADLINE_T}, 2 conditions x {N} samples")
        lines.append((line + f"; local_lqr.update alone: {1e3 * headline['update']:.1f} ms", met))
    r = results.get(TARGET_SIZE)
    where = f"dX={TARGET_SIZE[0]}, dU={TARGET_SIZE[1]}, T={T}, one condition"
    for name, target in TARGETS_MS.items():
        if r is None:
            lines.append((f"{name}: target <= {target:.0f} ms at {where}: not measured (--quick)", None))
        else:
            lines.append(verdict(r["parts"][name].ms, target, "ms", f"{name} (median) at {where}"))
    if cold is None:
        lines.append(("cold start targets: not measured (--no-cold-start)", None))
        return lines
    ratio = cold["cold"]["total_s"] / cold["warm"]["total_s"]
    what = f"cold {COLD_ITERATIONS}-iteration {COLD_TASK} run / the warm run (whole command)"
    if cold["iterations"] == COLD_ITERATIONS:
        lines.append(verdict(ratio, COLD_RATIO_TARGET, "x", what))
    else:
        lines.append((f"{what}: target <= {COLD_RATIO_TARGET:g}x: not measured (--quick ran {cold['iterations']} "
                      f"iterations: {ratio:.2f}x)", None))
    for name in ("cold", "warm"):
        lines.append(verdict(cold[name]["first_row_s"], FIRST_ROW_TARGET_S, "s",
                             f"first metrics row wall_s, {name} cache"))
    for c, t in cold["listing"].items():
        lines.append(verdict(t, LISTING_TARGET_S, "s", f"`policysearch {c}` answers"))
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


def longest(records: list[dict], n: int = 3) -> str:
    count, secs = collections.Counter(), collections.Counter()
    for name, duration in (c for w in records for c in w["compiled"]):
        count[name] += 1
        secs[name] += duration
    return ", ".join(f"{name} x{count[name]} ({secs[name]:.1f} s)" for name, _ in secs.most_common(n)) or "none"


def plural(n: int, word: str) -> str:
    return f"{n} {word}{'' if n == 1 else 's'}"


def compile_note(run: dict) -> str:
    warm, timed = run["warmup"], run["timed"]
    later = [w["compiles"] for w in warm[1:]] + run["timed_compiles"]
    return (
        f"{task_label(run['task'])}: iteration 1 compiles {plural(warm[0]['compiles'], 'XLA program')} "
        f"({warm[0]['compile_s']:.1f} s of XLA compile time; longest: {longest(warm[:1])}); iterations 2-"
        f"{len(warm) + len(timed)} compile {sum(later)} ({', '.join(map(str, later))} per iteration"
        + (f"; {longest(warm[1:] + timed)}" if sum(later) else "") + ")."
    )


def observations(headline: dict | None, results: dict, runs: list[dict]) -> list[str]:
    """Sentences computed from the numbers (so they stay true when the tables are regenerated)."""
    lines = []
    if headline is not None:
        lines.append(
            f"Headline chain: sampling is {1e3 * headline['sample']:.0f} ms of the {1e3 * headline['total']:.0f} ms "
            f"iteration; lqr_flm.step minus local_lqr.update alone (the no_pd check and the metrics on the host; "
            f"a difference of medians, so noisy): {1e3 * (headline['step'] - headline['update']):+.1f} ms."
        )
        lines.append(compile_note(headline))
    for (dX, dU), r in results.items():
        parts, i = r["parts"], r["info"]
        share = parts[GMM_ROW].median_s / parts["local_lqr.update, this condition (whole core)"].median_s
        lines.append(
            f"dX={dX}, dU={dU}, T={T}: the GMM + NIW prior (measured alone) is {100 * share:.0f}% of "
            f"local_lqr.update's time: {i['em_warm']} EM iteration{'' if i['em_warm'] == 1 else 's'} "
            f"(warm start, capped; {i['em_converged']} to converge from it, {i['em_scratch']} from scratch) of "
            f"about {i['em_iter_ms']:.1f} ms each, for K = {i['K']} clusters over {i['points']} points of "
            f"dimension {2 * dX + dU}."
        )
    r = results.get(TARGET_SIZE)
    if r is not None:
        i = r["info"]
        fixed = (r["parts"]["dynamics fit (fit_dynamics with that prior)"].median_s
                 + r["parts"][GMM_ROW].median_s - 1e-3 * i["em_iter_ms"] * i["em_warm"])
        budget = (TARGETS_MS["dynamics fit with the GMM prior"] / 1e3 - fixed) / (1e-3 * max(i["em_iter_ms"], 1e-6))
        lines.append(
            f"At dX={TARGET_SIZE[0]}, dU={TARGET_SIZE[1]} the {TARGETS_MS['dynamics fit with the GMM prior']:.0f} ms "
            f"budget of the dynamics fit with the GMM prior leaves room for about {max(budget, 0):.0f} EM iterations "
            "at this cost per iteration."
        )
    if results:
        slower = [r for r in results.values()
                  if r["parts"]["sampling (threads=2)"].median_s > r["parts"]["sampling (threads=1)"].median_s]
        lines.append(
            f"Sampling with threads=2 is slower than with threads=1 at {len(slower)} of {len(results)} sizes; MuJoCo's "
            "own work is the *MuJoCo stepping alone* row, the rest of the sampling time is the sampler's Python."
        )
    for run in runs:
        lines.append(compile_note(run))
    return lines


def write_markdown(path: str, tables: list[tuple[str, list[str], list[list[str]]]], info: dict,
                   targets: list[str], notes: list[str], args) -> None:
    m = info
    flags = f"--repeats {args.repeats}" + (" --quick" if args.quick else "") + (
        " --no-cold-start" if args.no_cold_start else "")
    warmup = steady_warmup()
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
        "All timings run in one process without the persistent XLA compilation cache (the command",
        "line enables it; this script does not), so a first call includes its XLA compilation. JAX",
        "outputs are blocked on (`jax.block_until_ready`). Where the fastest call was more than 20%",
        "faster than the median it is shown as well (`min`), usually a sign that the machine was busy.",
        "",
        f"**Headline.** One iteration of the `lqr` algorithm (default `lqr` config: {N} samples per",
        f"condition, buffer of {BUFFER} trajectories, `gmm_warm_iters` = {CONFIG.gmm_warm_iters}) at dX = 26, dU = 7,",
        f"T = {HEADLINE_T}, on the benchmark chain: 13 hinge joints in a horizontal plane, motors on the",
        f"first 7 (MJCF generated by `benchmarks/_tasks.py`, timestep 0.01 s, frame_skip {FRAME_SKIP},",
        "state [qpos, qvel], quadratic cost toward every joint at 0.3 rad), two conditions: straight",
        "and every joint at 0.1 rad. It runs as `policysearch.run.train` runs it (`lqr_flm.policy`,",
        f"`LockstepSampler` with threads=1, `lqr_flm.step`). The first {warmup} iterations fill the GMM",
        "buffer (K grows and the GMM starts from scratch); from the next one on K is fixed and EM",
        "warm-starts: the steady state. The table gives the medians over the steady iterations of",
        "the sampling, of `lqr_flm.step` (`local_lqr.update`, the no_pd check and the metrics) and",
        "of `local_lqr.update` alone (run again on the step's inputs right after it, and timed;",
        "sampling excluded). The warm-up iterations' seconds are sampling + step.",
        "",
        "The authors' reference implementation (their NumPy code) was measured in an earlier session",
        f"at {REFERENCE_HEADLINE_S} s per iteration on this chain with the same samples. This script does not",
        "rerun that measurement; the figure is quoted, not regenerated.",
        "",
        f"**Parts of one iteration** for **one condition with N = {N} samples**, T = {T}, on chains of",
        "dX/2 hinge joints with motors on the first dU joints (the same MJCF generator), through the",
        "functions `local_lqr.update` is built from. Each part is called once (that first call is in",
        f"the compilation table) and then timed {args.repeats} times; the table gives the median.",
        "",
        f"- *sampling*: {N} rollouts of the initial linear-Gaussian controller (`local_lqr.init`: LQR",
        "  holding x0, action variance 1) with `LockstepSampler`, 1 and 2 MuJoCo threads; *MuJoCo",
        "  stepping alone* is the same mj_step/mj_forward calls without the sampler;",
        "- *GMM fit + NIW prior*: `local_lqr._gmm_prior` (jitted, config static, as",
        f"  `local_lqr.update` runs it): `gmm.fit_from` on a full buffer of {BUFFER} trajectories",
        f"  ({BUFFER} (T-1) transitions, K of {CONFIG.max_clusters} slots active), then the NIW prior of the",
        f"  {N} current samples from the fit's responsibilities. *Warm start*: EM starts from the mixture",
        "  fitted to the previous buffer, as in training once the buffer is full. Here the previous",
        f"  buffer is {BUFFER} other rollouts of the same controller and the current one the newest",
        f"  {BUFFER - N} of those plus the {N} current samples (in training the controller also changes",
        "  between iterations). The warm start runs at most `gmm_warm_iters` EM iterations (the",
        "  default cap; docs/design.md gives the measurements behind it); *run to convergence* lifts",
        "  the cap to `gmm_iters`, the reference code's stopping rule. *From scratch* is the",
        "  random-assignment start used while the buffer fills. EM iterations are counted by",
        "  bisecting on the cap (EM is deterministic); *ms per EM iteration* is (time to convergence",
        "  - time with no EM iteration) / iterations, both with the caps traced;",
        "- *dynamics fit*: `fit_dynamics` with that prior; *dynamics fit with the GMM prior* is",
        "  GMM fit + NIW prior + dynamics fit;",
        f"- *cost expansion*: `costs.expand` over the {N} samples (the condition's goal passed);",
        "- *step adaptation*: one `lqr.estimate_cost` (the \"actual\" expected cost of the sampled",
        "  controller under the new model), what `local_lqr._improve_one` computes: \"previous\" and",
        "  \"predicted\" are stored in the state by the last accepted iteration;",
        "- *trajectory update*: `lqr.kl_constrained_update` with its dual search on the dynamics",
        "  fitted to the rollouts and the cost expanded there, previous controller = the sampled one,",
        f"  eps = kl_step T (kl_step = {CONFIG.kl_step:g}), eta0 = 1;",
        "- *local_lqr.update, this condition*: the whole core (one compiled program: cost of the",
        "  samples, buffer push, GMM, dynamics fit, cost expansion, step adaptation, the update in",
        "  its accept/fallback loop, accept/reject bookkeeping) for this one condition, the state",
        f"  holding the {BUFFER} older trajectories and their mixture (so it sees the same buffer and",
        "  warm start as the parts) and no accepted iteration yet (step_mult stays 1, so eps is the",
        "  update row's; the step adaptation is computed all the same). A rejected update would run",
        "  the solve a second time (the fallback); the status row says whether it was accepted;",
        "- *whole iteration*: sampling (threads=1) + local_lqr.update.",
        "",
        "**Full iterations** of `lqr` (the same loop as the headline) on the registered task suite",
        f"({', '.join(SUITE)}; their conditions and T as registered) and on a 4-dimensional point mass",
        f"with 2 conditions built in `benchmarks/_tasks.py` (T = 100): the {warmup} warm-up iterations that fill the GMM buffer, with",
        "their XLA compilation counts (`jax.monitoring`'s backend-compile events), then the medians",
        "of the following (steady) iterations and their compilation counts, iteration by iteration.",
        "",
        f"**Cold start**: `benchmarks/cold_start.py`'s measurement: `policysearch train --task {COLD_TASK}",
        f"--algo {COLD_ALGO}` as a subprocess, first with an empty XLA compilation cache (a fresh",
        "`POLICYSEARCH_COMPILATION_CACHE` directory), then again with the cache that run filled, each",
        "into a fresh run directory: the whole command's wall time and the first and last metrics",
        "rows' `wall_s`; then the answer times of `policysearch --help`, `train --help`, `tasks` and",
        "`algos`.",
        "",
        "## Machine",
        "",
        f"- {m['nproc']} CPU cores (`os.cpu_count()`), {m['cpu']}; JAX backend: {m['backend']}",
        f"- Python {m['python']}, jax {m['jax']}, mujoco {m['mujoco']}, numpy {m['numpy']}",
        f"- run on {m['date']}; load average (1, 5, 15 min) {m['load']} at the start and",
        f"  {m['load_end']} at the end (the machine is shared, so numbers can be noisy); the whole",
        f"  benchmark took {m['elapsed_s']:.0f} s",
        "",
        "## Targets",
        "",
    ]
    parts += [f"- {line}" for line in targets] + [""]
    for title, header, rows in tables:
        parts += [f"## {title}", "", markdown_table(header, rows), ""]
    parts += ["## Where the time goes", ""] + [f"- {line}" for line in notes] + [""]
    parts += task_targets_section()
    import trpo_sampling

    parts += trpo_sampling.markdown_section()
    for heading in OTHER_SECTIONS:  # the sections other scripts write into the file stay as they are
        section = section_of(Path(path), heading)
        if section:
            parts += section + [""]
    with open(path, "w") as f:
        f.write("\n".join(parts))


# --------------------------------------------------------------------------------------


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--write", metavar="PATH", help="write the markdown report (docs/benchmarks.md)")
    p.add_argument("--repeats", type=int, default=5,
                   help="timed calls per part and timed steady iterations (default 5)")
    p.add_argument("--quick", action="store_true",
                   help="smoke run: smallest size of the parts only, at most 2 repeats, 3 steady headline "
                        "iterations, a 2-iteration cold start with one timing per listing")
    p.add_argument("--no-cold-start", action="store_true", help="skip the cold-start section (two training runs)")
    args = p.parse_args(argv)
    if args.quick:
        args.repeats = min(args.repeats, 2)
    console = Console()
    if not console.is_terminal:
        console = Console(width=160)
    info = machine()
    console.print(f"[bold]policysearch iteration timing[/] on {info['nproc']} x {info['cpu']}, "
                  f"jax {info['jax']}, mujoco {info['mujoco']}, load {info['load']}")
    t_start = time.perf_counter()

    console.print(f"headline: lqr iterations on the chain dX=26, dU=7, T={HEADLINE_T}, 2 conditions ...")
    headline = bench_lqr(headline_chain_task(HEADLINE_T), steady_warmup(), 3 if args.quick else 10, time_update=True)

    results = {}
    for i, (dX, dU) in enumerate(SIZES[:1] if args.quick else SIZES):
        console.print(f"parts of one iteration: dX={dX}, dU={dU} ...")
        results[(dX, dU)] = bench_size(dX, dU, args.repeats, jax.random.PRNGKey(i))

    runs = []
    suite = ("reacher2d",) if args.quick else SUITE
    for task in (*(make(name) for name in suite), point_mass_task(T)):
        console.print(f"lqr iterations: {task_label(task)} ...")
        runs.append(bench_lqr(task, steady_warmup(), args.repeats))

    cold = None
    if not args.no_cold_start:
        iterations, repeats = (2, 1) if args.quick else (COLD_ITERATIONS, 5)
        console.print(f"cold start: policysearch train --task {COLD_TASK} --iterations {iterations}, empty and warm "
                      "XLA cache ...")
        cold = bench_cold_start(iterations, repeats)

    tables = [
        (f"Headline: one lqr iteration at dX=26, dU=7, T={HEADLINE_T}, 2 conditions x {N} samples",
         *headline_rows(headline)),
        (f"Parts of one iteration, one condition, N = {N}, T = {T}", *part_rows(results)),
        ("Compilation: first call of each part", *compile_rows(results)),
        ("Full lqr iterations (all conditions)", *lqr_rows(runs)),
    ]
    if cold is not None:
        tables += cold_rows(cold)
    for title, header, rows in tables:
        console.print(rich_table(title, header, rows))
    targets = target_lines(headline, results, cold)
    for line, met in targets:
        console.print({True: "[green]", False: "[red]", None: "[yellow]"}[met] + line.replace("**", ""))
    notes = observations(headline, results, runs)
    for line in notes:
        console.print("- " + line)
    for r in [headline] + runs:
        if r["events"]:
            console.print(f"[yellow]{task_label(r['task'])} events: {r['events']}")
    info["elapsed_s"] = time.perf_counter() - t_start
    info["load_end"] = " ".join(f"{x:.2f}" for x in os.getloadavg())
    console.print(f"total benchmark time {info['elapsed_s']:.0f} s")
    if args.write:
        write_markdown(args.write, tables, info, [line for line, _ in targets], notes, args)
        console.print(f"wrote {args.write}")


if __name__ == "__main__":
    main()
