"""Paper 3's Figure 1 reproduced: the sweep of `benchmarks/specs/paper3-figure1.toml` (lqr
with and without the GMM prior against REPS, REPS 20+500, CEM, RWR, PILCO and iLQG with the
known model, on linear-Gaussian controllers), its page, and the paper's claims judged on it.

    python benchmarks/figure1.py [--runs runs/bench] [--write docs/figure1.md] [--finished-only]

It runs (or reuses: a finished job is read) the SPEC's jobs through `policysearch.bench`, in
this process, and keeps each job's config.json and metrics.csv in docs/data/bench: a job whose
run directory is gone (a fresh checkout) is read from there. `policysearch bench
benchmarks/specs/paper3-figure1.toml --out runs/bench --keep docs/data/bench` makes the same
runs on Ray. `make results` puts this part into docs/results.md.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from rich.console import Console

from _page import emit

from policysearch import archive, bench
from policysearch.run import read_metrics

ROOT = Path(__file__).resolve().parent.parent
SPEC = ROOT / "benchmarks" / "specs" / "paper3-figure1.toml"
KEEP = ROOT / "docs" / "data" / "bench"  # the sweeps' kept data (config.json, metrics.csv per job)
OURS = "lqr-gmm-5"
BASELINES = ("reps", "reps-pseudo", "cem", "rwr")  # the model-free comparison methods (algorithm names)
MODEL_BASED = ("pilco",)


def _median_hit(spec, results, task, label) -> float:
    """The median over seeds of the samples to the task's threshold (inf when most seeds never reach it)."""
    th = spec.thresholds[task]
    hits = [bench.to_threshold(r["rows"], spec.x, spec.metric, th) for r in results
            if r["key"][0] == task and r["key"][1] == label and r["status"] == "done"]
    return bench.median_hit(hits)


def _finals(results, task, label) -> list[float]:
    return [float(r["rows"][-1]["metric"]) for r in results
            if r["key"][0] == task and r["key"][1] == label and r["status"] == "done" and r["rows"]]


def _best(spec, results, task, label) -> list[float]:
    """Each seed's best metric over its run (the lowest distance, or the longest swim)."""
    th = spec.thresholds[task]
    out = []
    for r in results:
        if r["key"][0] == task and r["key"][1] == label and r["status"] == "done":
            ys = bench.curve(r["rows"], spec.x, spec.metric)[1]
            ys = ys[np.isfinite(ys)]
            if ys.size:
                out.append(float(ys.min() if th.below else ys.max()))
    return out


def claims(spec, results) -> list[str]:
    """The table of paper 3's Figure 1 claims, each judged on the sweep."""
    baselines = [v.label for v in spec.variants if v.algo in BASELINES]
    rows = []
    samplers = [v.label for v in spec.variants if v.iterations is None and v.label != OURS]  # lqr-20 too
    for task in spec.tasks:
        ours = _median_hit(spec, results, task, OURS)
        others = {label: _median_hit(spec, results, task, label) for label in samplers}
        beaten = [label for label, h in others.items() if h <= ours]
        fmt = lambda h: "never" if not np.isfinite(h) else f"{h:,.0f}"  # noqa: E731
        holds = np.isfinite(ours) and not beaten
        rows.append((f"{task}: {OURS} (the GMM prior) reaches the threshold with the fewest samples",
                     f"{OURS}: {fmt(ours)}; the fastest other: "
                     + (f"{min(others, key=others.get)} {fmt(min(others.values()))}" if others else "-"),
                     "holds" if holds else "does not hold" + (f" ({', '.join(beaten)} as fast or faster)" if beaten else "")))
    if "peg3d" in spec.tasks:
        th = spec.thresholds["peg3d"]
        ran = [v.label for v in spec.variants if v.algo in BASELINES + MODEL_BASED
               and (v.tasks is None or "peg3d" in v.tasks)]
        inserted = [label for label in ran if any(th.reached(b) for b in _best(spec, results, "peg3d", label))]
        rows.append(("peg3d: no baseline inserts the peg (no seed of any baseline ever within the threshold)",
                     ", ".join(f"{label} {min(_best(spec, results, 'peg3d', label), default=float('nan')):.3f}"
                               for label in ran),
                     "holds" if not inserted else f"does not hold ({', '.join(inserted)})"))
        # against the strongest planner variant (the SPEC may hold several regularizations)
        ours = _finals(results, "peg3d", OURS)
        planners = {v.label: float(np.median(f)) for v in spec.variants if v.iterations is not None
                    and (f := _finals(results, "peg3d", v.label))}
        if ours and planners:
            a, (label, b) = float(np.median(ours)), min(planners.items(), key=lambda kv: kv[1])
            rows.append(("peg3d: lqr beats iLQG with the known model (final distance, median over seeds; the best "
                         "iLQG variant)", f"{OURS} {a:.3g}, {label} {b:.3g}", "holds" if a < b else "does not hold"))
    if "swimmer" in spec.tasks:
        th_s = spec.thresholds["swimmer"]
        best = {label: _best(spec, results, "swimmer", label) for label in baselines if "cem" in label or "rwr" in label}
        rows.append(("swimmer: the model-free methods cannot initiate forward motion (sec. 5.1); with networks "
                     "and 100 samples RWR reached 0.5 m after 4000 samples and CEM 2.1 m after 3000 (sec. 5.2)",
                     "; ".join(f"{label} {np.median(v):.2f} m" for label, v in best.items() if v)
                     + f" (best distance within {spec.budget:,} samples, median)", "reported"))
        for v in spec.variants:
            if v.algo != "pilco" or (v.tasks is not None and "swimmer" not in v.tasks):
                continue
            done = [r for r in results if r["key"][:2] == ("swimmer", v.label) and r["status"] == "done" and r["rows"]]
            best = _best(spec, results, "swimmer", v.label)
            secs = [float(row["time/update_s"]) for r in done for row in r["rows"]
                    if row.get("time/update_s") not in (None, "")]
            hit = _median_hit(spec, results, "swimmer", v.label)
            rows.append(("swimmer: PILCO learns it, at about 50 minutes per iteration (sec. 5.1)",
                         f"{v.label}: best {np.median(best):.2f} m within {v.budget or spec.budget:,} samples "
                         f"(median of {len(best)} seeds), past {th_s.value:g} m: "
                         f"{'never' if not np.isfinite(hit) else f'{hit:,.0f} samples'}; "
                         f"{np.median(secs) / 60:.1f} min per iteration (median, update only)" if best and secs
                         else f"{v.label}: no finished run", "reported"))
    lines = ["### Paper 3's claims on Figure 1, judged on this sweep", "",
             "| claim | ours | verdict |", "|---|---|---|"]
    lines += [f"| {a} | {b} | {c} |" for a, b, c in rows] + [""]
    return lines + contradictions(spec, results)


def contradictions(spec, results) -> list[str]:
    """Sentences for where the sweep disagrees with the paper's text (none: an empty list)."""
    out = []
    if "swimmer" in spec.tasks:
        th = spec.thresholds["swimmer"]
        moving = [v.label for v in spec.variants if v.algo in BASELINES
                  and np.isfinite(_median_hit(spec, results, "swimmer", v.label))]
        if moving:
            hits = {label: _median_hit(spec, results, "swimmer", label) for label in moving}
            fastest = min(hits, key=hits.get)
            out.append(f"- Paper 3 (sec. 5.1) says the model-free methods could not initiate forward motion on the "
                       f"swimmer; here {', '.join(moving)} swim past {th.value:g} m within {spec.budget:,} samples "
                       f"(the fastest, {fastest}, after {hits[fastest]:,.0f}; {OURS} after "
                       f"{_median_hit(spec, results, 'swimmer', OURS):,.0f}).")
    for task in spec.tasks:
        no_prior = [v.label for v in spec.variants if v.algo == "lqr" and v.label != OURS]
        for label in no_prior:
            if not np.isfinite(_median_hit(spec, results, task, label)) and np.isfinite(
                    _median_hit(spec, results, task, OURS)):
                out.append(f"- On {task}, `{label}` (lqr without the GMM prior) never reaches the threshold, where "
                           "paper 3 reports its method without the GMM (20 samples) learning effective controllers too, "
                           "only with more samples (sec. 5.1).")
    return (["Where this sweep contradicts the paper:", ""] + out + [""]) if out else []


def finished(job: bench.Job) -> dict:
    """The job's result when its run has its budget (or a planner its iterations), or else
    its kept data does (`job.kept`, with the job's settings), read and not trained, up to the
    budget as `bench.run_job` reads it; else a result with status "not run" and no rows."""
    path = job.out / "metrics.csv"
    rows = read_metrics(path) if path.exists() else []
    kept = False
    if not job.finished(rows) and job.kept is not None:
        rows, kept = archive.kept_rows(job.config, job.kept, job.finished) or [], True
    done = job.finished(rows)
    return {"key": job.key, "status": "done" if done else "not run", "rows": job.trim(rows) if done else [],
            "error": None, "seconds": 0.0, "kept": kept and done}


def sweep_results(spec, runs: Path, console: Console, finished_only: bool, keep: Path | None = KEEP) -> list[dict]:
    """The results of the SPEC's jobs under runs: each job run (or read, when finished) in
    this process, or with finished_only only read (the unfinished ones "not run"). A job
    whose run is gone is read from its data kept under `keep` (the repository's docs/data/bench
    by default) when that is finished with its settings, and a job run here is kept there."""
    job_list = bench.jobs(spec, runs, keep)
    if finished_only:
        return [finished(job) for job in job_list]
    def progress(r):
        console.print(f"{r['key']}: {r['status']}{' (kept)' if r.get('kept') else ''} ({r['seconds']:.0f} s)")

    return bench.execute(job_list, serial=True, progress=progress)


def part(runs: Path, img_dir: Path, console: Console, finished_only: bool = False) -> list[str]:
    """The page's markdown: the sweep's figures and tables, then the claims. With
    finished_only, the jobs not finished are left out (not run) instead of run."""
    spec = bench.load_spec(SPEC)
    results = sweep_results(spec, runs, console, finished_only)
    missing = sorted({f"{k[0]}/{k[1]}" for r in results if r["status"] != "done" for k in [r["key"]]})
    page = bench.page(spec, results, img_dir, "img")
    page[0] = "# Paper 3, Figure 1: linear-Gaussian controllers against the baselines"
    page[2:2] = ["`policysearch bench benchmarks/specs/paper3-figure1.toml` (or `python benchmarks/figure1.py`). "
                 "`samples` counts the rollouts of every training condition together; the thresholds are the SPEC's "
                 "(peg inserted within 0.1, octopus within 0.05, swimmer past 0.5 m). iLQG draws no samples: its "
                 "line is its final plan. PILCO runs on the swimmer and the 2D pegs only, to its own smaller budget (an "
                 "iteration takes minutes; the paper did not run it on the octopus either)."
                 + (f" Made from the finished jobs only; not finished yet: {', '.join(missing)} (its seeds done are "
                    "in each table)." if missing else ""), ""]
    return page + claims(spec, results)


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--runs", type=Path, default=ROOT / "runs" / "bench")
    p.add_argument("--write", metavar="PATH")
    p.add_argument("--finished-only", action="store_true", help="leave out the jobs not finished instead of running them")
    args = p.parse_args(argv)
    console = Console()
    img = (Path(args.write).parent if args.write else ROOT / "runs" / "bench") / "img"
    emit(part(args.runs, img, console, args.finished_only), args.write, console)


if __name__ == "__main__":
    main()
