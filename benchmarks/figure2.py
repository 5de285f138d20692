"""Paper 3's Figure 2 reproduced: the sweep of `benchmarks/specs/paper3-figure2.toml` (network
policies: guided policy search, `gps` and `mdgps`, against CEM and RWR optimizing the network
directly at 20 and 100 samples per iteration), its page, and the paper's sec. 5.2 claims about
the baselines judged on it.

    python benchmarks/figure2.py [--runs runs/bench] [--write PAGE] [--finished-only]
    python benchmarks/figure2.py --finished-only --into docs/results.md   # only this part of the results page

It runs (or reuses: a finished job is read) the SPEC's jobs through `policysearch.bench`, in
this process; `policysearch bench benchmarks/specs/paper3-figure2.toml --out runs/bench` makes
the same runs on Ray (`--tasks`/`--variants` pick a part). `make results` puts this part into
docs/results.md. The network's own targets (issue 9's) are judged on the page's first part,
from `benchmarks/results.py`'s runs.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
from rich.console import Console

from _page import emit, replace_section
from figure1 import sweep_results

from policysearch import bench, tasks

ROOT = Path(__file__).resolve().parent.parent
SPEC = ROOT / "benchmarks" / "specs" / "paper3-figure2.toml"
HEADING = "# Paper 3, Figure 2: network policies against CEM and RWR on the network"
NETWORK_BASELINES = ("cem-net", "rwr-net")
# why a job of the SPEC is left unrun on the page (said after the list of jobs not finished)
NOT_RUN = {("walker", "mdgps-5-walker"): "its setting is the results page's mdgps on the walker, with which every "
                                         "rollout fell (benchmarks/results.py, WALKER_MDGPS); about 95 minutes per "
                                         "seed, so not run in this sweep."}


def _done(results, task, label) -> list[list[dict]]:
    return [r["rows"] for r in results
            if r["key"][0] == task and r["key"][1] == label and r["status"] == "done" and r["rows"]]


def _within(rows: list[dict], x: str, budget: float) -> list[dict]:
    return [r for r in rows if float(r[x]) <= budget] or rows[:1]


def best_distance(rows: list[dict], x: str, metric: str, budget: float) -> float:
    """The longest swim (the metric's largest value) of a run within `budget` of x."""
    ys = bench.curve(_within(rows, x, budget), x, metric)[1]
    ys = ys[np.isfinite(ys)]
    return float(ys.max()) if ys.size else float("nan")


def slots(rows: list[dict], split: str, within: float = 0.1) -> int:
    """The most conditions of the split ("train" or "test") whose network rollout ended within
    `within` of the slot in any one iteration of the run (the peg inserted)."""
    best = 0
    for r in rows:
        keys = [k for k in r if k.startswith(f"policy/{split}") and k[len(f"policy/{split}"):].isdigit()]
        vals = [float(r[k]) for k in keys if r[k] not in (None, "")]
        best = max(best, sum(v < within for v in vals))
    return best


def _row_fell(row: dict) -> float:
    """The fraction of the network's rollouts (train and test) that fell in one metrics row."""
    vals = [float(row[f"policy/{s}_fell"]) for s in ("train", "test") if row.get(f"policy/{s}_fell") not in (None, "")]
    return float(np.mean(vals)) if vals else float("nan")


def fell(rows: list[dict]) -> float:
    """The fraction of the network's rollouts (train and test) that fell at the last iteration."""
    return _row_fell(rows[-1])


def _walker_falls(results, variants) -> list[tuple[str, list[float]]]:
    """(label, `fell` per finished seed) of the variants with a finished walker run."""
    found = [(v.label, [fell(r) for r in _done(results, "walker", v.label)]) for v in variants]
    return [(label, f) for label, f in found if f]


def walker_falls_figure(spec, results, path: Path) -> bool:
    """The fraction of the network's mean-action rollouts (train and test) that fell, against
    samples: median over the finished seeds per variant, the range shaded. False: no run."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.6))
    drawn = False
    for v in spec.variants:
        runs = _done(results, "walker", v.label)
        if not runs:
            continue
        n = min(len(r) for r in runs)
        x = np.array([float(row[spec.x]) for row in runs[0][:n]])
        y = np.array([[_row_fell(row) for row in r[:n]] for r in runs])
        line, = ax.plot(x, np.nanmedian(y, 0), label=v.label)
        ax.fill_between(x, np.nanmin(y, 0), np.nanmax(y, 0), color=line.get_color(), alpha=0.15)
        drawn = True
    if drawn:
        ax.set_xlabel(spec.x)
        ax.set_ylabel("network rollouts that fell")
        ax.set_ylim(-0.05, 1.05)
        ax.set_title("walker: falls of the network alone")
        ax.legend(fontsize=8)
        fig.tight_layout()
        path.parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path, dpi=100)
    plt.close(fig)
    return drawn


def walker_table(spec, results) -> list[str]:
    """The walker's own table: its metric (the distance of the network's rollouts that stood) is
    nan whenever every rollout fell, so the falls are given beside it, per seed, at the last
    iteration; and the demonstration's distance (the first iteration's samples) for scale."""
    lines = ["| variant | seeds done | network rollouts that fell (train and test), per seed | distance of those "
             "that stood (m), per seed | sampled rollouts that fell, per seed |", "|---|---|---|---|---|"]
    demo = []
    for v in spec.variants:
        runs = _done(results, "walker", v.label)
        if not runs:
            continue
        demo += [float(r[0]["metric"]) for r in runs if r[0].get("metric") not in (None, "")]
        stood = []
        for r in runs:
            d = [float(r[-1][f"policy/{s}_metric"]) for s in ("train", "test")
                 if r[-1].get(f"policy/{s}_metric") not in (None, "")]
            d = [x for x in d if np.isfinite(x)]
            stood.append(f"{max(d):.2f}" if d else "all fell")
        sampled = [float(r[-1].get("extra/fell") or "nan") for r in runs]
        lines.append(f"| {v.label} | {len(runs)} of {len(spec.seeds)} | {', '.join(f'{fell(r):.0%}' for r in runs)} | "
                     f"{', '.join(stood)} | {', '.join(f'{x:.0%}' for x in sampled)} |")
    if len(lines) == 2:
        return []
    return lines + ["", f"The demonstration's controller, sampled at the first iteration, walks {np.median(demo):.2f} m "
                        f"(median over the runs) in the episode.", ""]


def _fmt_hit(h: float) -> str:
    return "never" if not np.isfinite(h) else f"{h:,.0f}"


def claims(spec, results) -> list[str]:
    """The table of paper 3's sec. 5.2 statements about the network baselines, each judged on the
    sweep's finished runs (a claim none of whose runs is finished is left out)."""
    baselines = [v for v in spec.variants if v.algo in NETWORK_BASELINES]
    rows = []
    if "swimmer" in spec.tasks:
        for algo, paper_m, paper_n in (("cem-net", 2.1, 3000), ("rwr-net", 0.5, 4000)):
            for v in baselines:
                runs = _done(results, "swimmer", v.label)
                if v.algo != algo or not runs:
                    continue
                best = [best_distance(r, spec.x, spec.metric, paper_n) for r in runs]
                hits = [bench.to_threshold(r, spec.x, spec.metric, bench.Threshold(paper_m, below=False)) for r in runs]
                reached = [h for h in hits if np.isfinite(h)]
                hit = bench.median_hit(hits)
                rows.append((f"swimmer: {algo.split('-')[0].upper()} on the network with 100 samples per iteration "
                             f"reaches {paper_m:g} m after {paper_n:,} samples" if v.label.endswith("-100") else
                             f"swimmer: {v.label} (the paper reports the 100-sample variant only)",
                             f"{v.label}: best {np.median(best):.2f} m within {paper_n:,} samples (median of "
                             f"{len(best)} seeds; per seed {', '.join(f'{b:.2f}' for b in best)}); "
                             f"{paper_m:g} m reached after: {_fmt_hit(hit)} ({len(reached)} of {len(hits)} seeds)",
                             "reported"))
    peg2d = next((t for t in spec.tasks if tasks.unversioned(t) == "peg2d"), None)  # peg2d-v1: its jobs ran there

    def peg_slots(variants):
        out = []
        for v in variants:
            if runs := _done(results, peg2d, v.label):
                out.append((v.label, [slots(r, "train") for r in runs], [slots(r, "test") for r in runs]))
        return out

    if peg2d is not None and (found := peg_slots(baselines)):
        both = [label for label, tr, te in found if any(a >= 3 and b >= 3 for a, b in zip(tr, te))]
        rwr = [max(tr) for label, tr, te in found if label.startswith("rwr")]
        rwr_note = f"; RWR's most training slots in any seed: {max(rwr)} (paper: 1)" if rwr else ""
        guided = peg_slots([v for v in spec.variants if v.algo in ("gps", "mdgps")])
        finds = [label for label, tr, te in guided if all(a >= 3 and b >= 3 for a, b in zip(tr, te))]
        if both:
            verdict = f"does not hold ({', '.join(both)})"
        elif not guided:
            verdict = "the baselines' half holds (no baseline finds 3 of 4 of both); GPS's own jobs of this sweep are not finished"
        elif finds:
            verdict = f"holds ({', '.join(finds)} find 3 of 4 of both in every seed; no baseline in any)"
        else:
            verdict = "does not hold: no baseline finds 3 of 4 of both, and neither does GPS in every seed"
        rows.append((f"{peg2d}: only GPS finds both the training and the test slots; RWR eventually inserted into "
                     "one of the four training slots",
                     "; ".join(f"{label}: training slots {', '.join(map(str, tr))}, test slots "
                               f"{', '.join(map(str, te))}" for label, tr, te in found + guided)
                     + " (the most inserted in any one iteration, per seed)", verdict + rwr_note))
    if "walker" in spec.tasks:
        found = _walker_falls(results, baselines)
        if found:
            steady = [label for label, f in found if np.median(f) <= 0.2]
            guided = _walker_falls(results, [v for v in spec.variants if v.algo in ("gps", "mdgps")])
            walks = [label for label, f in guided if np.median(f) <= 0.2]
            if steady:
                verdict = f"does not hold ({', '.join(steady)} stand)"
            elif not guided:
                verdict = ("the baselines' half holds (every one falls in more than 20%); GPS's own walker jobs of "
                           "this sweep are not finished")
            elif walks:
                verdict = f"holds ({', '.join(walks)} stand; every baseline falls in more than 20%)"
            else:
                verdict = ("does not hold: every baseline falls in more than 20%, and so does GPS ("
                           + ", ".join(f"{label} {np.median(f):.0%}" for label, f in guided) + ")")
            rows.append(("walker: only GPS learns walking policies that succeed consistently",
                         "; ".join(f"{label}: {np.median(f):.0%} of the network's rollouts fell at the end (median "
                                   f"of {len(f)} seeds)" for label, f in found), verdict))
    if not rows:
        return []
    lines = ["### Paper 3's statements about the network baselines, judged on this sweep", "",
             "| claim | ours | verdict |", "|---|---|---|"]
    return lines + [f"| {a} | {b} | {c} |" for a, b, c in rows] + [""]


def _not_run(results) -> dict[str, list[str]]:
    """task -> the variant labels with a seed not finished, in the SPEC's order."""
    out: dict[str, list[str]] = {}
    for r in results:
        if r["status"] != "done" and r["key"][1] not in out.setdefault(r["key"][0], []):
            out[r["key"][0]].append(r["key"][1])
    return {task: labels for task, labels in out.items() if labels}


def part(runs: Path, img_dir: Path, console: Console, finished_only: bool = False) -> list[str]:
    """The page's markdown: the sweep's figures and tables, then the claims. With
    finished_only, the jobs not finished are left out (not run) instead of run."""
    spec = bench.load_spec(SPEC)
    results = sweep_results(spec, runs, console, finished_only)
    done = [r for r in results if r["status"] == "done"]
    if finished_only and done:  # the page shows what ran; the rest is named in one sentence
        spec = bench.select(spec, tuple(dict.fromkeys(r["key"][0] for r in done)),
                            tuple(dict.fromkeys(r["key"][1] for r in done)))
    not_run = _not_run(results)
    missing = [f"{task}: " + ", ".join(labels) for task, labels in not_run.items()]
    page = bench.page(spec, [r for r in results if r["key"][0] in spec.tasks], img_dir, "img")
    page = page[:next((i for i, line in enumerate(page) if line == "## Not run yet"), len(page))]
    page[0] = HEADING
    page[2:2] = ["`policysearch bench benchmarks/specs/paper3-figure2.toml` (or `python benchmarks/figure2.py`). "
                 "The metric is the network's mean action alone on the training conditions; `samples` counts the "
                 "rollouts of every training condition together. The thresholds are the SPEC's (peg within 0.1 on "
                 "average over the slots, octopus within 0.05, swimmer 2.1 m, the paper's CEM figure). CEM and RWR "
                 "start, as in the paper, from samples of the initial controllers (the walker's: the "
                 "demonstration's)."
                 + (f" Made from the finished jobs only; not finished yet (any seed): {'; '.join(missing)}."
                    if missing else "")
                 + "".join(f" {label} on the {task}: {why}" for (task, label), why in NOT_RUN.items()
                           if label in not_run.get(task, ())),
                 ""]
    if "walker" in spec.tasks:  # its own table after the harness's, before the next section
        at = page.index("## walker")
        end = next((i for i in range(at + 1, len(page)) if page[i].startswith("## ")), len(page))
        falls = img_dir / "paper3-figure2-walker-falls.png"
        page[end:end] = ((["![walker falls](img/paper3-figure2-walker-falls.png)", ""]
                          if walker_falls_figure(spec, results, falls) else []) + walker_table(spec, results))
    judged = claims(spec, results)
    if "swimmer" in spec.tasks and judged:
        from results import swimmer_reference

        judged += [swimmer_reference(), ""]
    return page + judged


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--runs", type=Path, default=ROOT / "runs" / "bench")
    p.add_argument("--write", metavar="PAGE", help="write the part alone as this page")
    p.add_argument("--into", metavar="PAGE", help="put the part in place of its own in this page (docs/results.md)")
    p.add_argument("--finished-only", action="store_true", help="leave out the jobs not finished instead of running them")
    args = p.parse_args(argv)
    console = Console()
    target = args.into or args.write
    img = (Path(target).parent if target else ROOT / "runs" / "bench") / "img"
    lines = part(args.runs, img, console, args.finished_only)
    if args.into:
        replace_section(Path(args.into), lines, HEADING, before="# Paper 1")
        console.print(f"wrote its part of {args.into}")
    else:
        emit(lines, args.write, console)


if __name__ == "__main__":
    main()
