"""`policysearch bench`: the SPEC's checks, jobs equal to runs by hand (in-process and as Ray
tasks), a restarted sweep that redoes nothing, a failed job recorded, and the results page."""

import dataclasses
import os

import numpy as np
import pytest

from policysearch import bench
from policysearch.config import BenchConfig, LQRFLMConfig
from policysearch.errors import InputError, RunError
from policysearch.run import TrainConfig, metric_columns_equal, read_metrics, train

SPEC = {
    "name": "tiny", "tasks": ["reacher2d"], "seeds": [0], "budget": 20,
    "thresholds": {"reacher2d": {"value": 0.9, "below": True}},
    "variants": [{"label": "gmm", "algo": "lqr", "settings": {"samples": 5}},
                 {"label": "noprior", "algo": "lqr", "settings": {"samples": 5, "prior": "none"}, "paper": {"reacher2d": 30}}],
}


def _toml(tmp_path, text: str):
    path = tmp_path / "spec.toml"
    path.write_text(text)
    return path


@pytest.mark.parametrize("change, message", [
    ({"colour": 1}, "unknown key 'colour'"),
    ({"tasks": ["nope"]}, "unknown task 'nope'"),
    ({"seeds": [0, 0]}, "seeds must be a non-empty list of distinct integers"),
    ({"tasks": ["reacher2d", "reacher2d"]}, "tasks must be distinct"),
    ({"tasks": ["reacher2d", "reacher2d-v0"]}, "tasks 'reacher2d' and 'reacher2d-v0' are the same task "
                                               r"\(reacher2d-v0\); name each task once"),
    ({"seeds": [2**63]}, r"seeds must be a non-empty list of distinct integers in \[0, 2\*\*63 - 1\]"),
    ({"budget": 0}, "budget must be >= 1"),
    ({"x": "hours"}, "x='hours' is not valid; allowed: samples, env_steps"),
    ({"variants": [{"label": "a", "algo": "lqrr"}]}, "unknown algorithm 'lqrr'"),
    ({"variants": [{"label": "a", "algo": "lqr", "settings": {"kl_stepp": 1}}]}, "unknown setting 'kl_stepp'; allowed: "),
    ({"variants": [{"label": "a", "algo": "lqr", "settings": {"kl_step": -1}}]}, r"lqr.kl_step=-1 is out of range"),
    ({"variants": [{"label": "a", "algo": "mdgps", "settings": {"policy": {"widht": 3}}}]}, "policy: unknown setting 'widht'"),
    ({"variants": [{"label": "a", "algo": "lqr"}, {"label": "a", "algo": "lqr"}]}, "labels must be distinct"),
    ({"thresholds": {"peg2d": {"value": 1}}}, "thresholds.peg2d is not one of the SPEC's tasks"),
    ({"task_options": {"reacher2d": ["T=-4"]}}, "task_options.reacher2d"),
    ({"name": "../up"}, "must be letters, digits"),
    ({"variants": [{"label": "a", "algo": "ilqg", "iterations": 0}]}, r"iterations must be an integer in \[1, 10000000\]"),
    ({"variants": [{"label": "a", "algo": "lqr", "tasks": ["peg2d"]}]}, r"tasks must list some of the SPEC's tasks"),
    ({"variants": [{"label": "a", "algo": "lqr", "budget": 21}]}, r"budget must be an integer in \[1, 20\]"),
    ({"thresholds": 3}, "thresholds must be a table keyed by the SPEC's tasks, got 3"),
    ({"thresholds": {"reacher2d": {"value": float("nan")}}}, "thresholds.reacher2d must be .* with a finite NUMBER"),
    ({"thresholds": {"reacher2d": {"value": True}}}, "thresholds.reacher2d must be .* with a finite NUMBER"),
    ({"thresholds": {"reacher2d": {"value": 1, "below": "yes"}}}, "thresholds.reacher2d must be"),
    ({"task_options": {"reacher2d": "T=10"}}, r"task_options.reacher2d must be a list of KEY=VALUE strings .*got 'T=10'"),
    ({"task_options": {"reacher2d": 5}}, r"task_options.reacher2d must be a list of KEY=VALUE strings"),
    ({"variants": [{"label": "a", "algo": "lqr", "colour": "red"}]}, r"variants\[0\]: unknown key 'colour'; allowed: "),
    ({"variants": [{"label": "a", "algo": "lqr", "paper": {"peg2d": 80}}]}, "paper.peg2d is not one of the SPEC's tasks"),
    ({"variants": [{"label": "a", "algo": "lqr", "paper": {"reacher2d": float("inf")}}]}, "paper must be a table"),
    ({"variants": [{"label": "a", "algo": "lqr", "tasks": [["reacher2d"]]}]}, r"tasks must list some of the SPEC's"),
    ({"variants": [{"label": "a", "algo": "lqr", "tasks": [{}]}]}, r"tasks must list some of the SPEC's tasks"),
])
def test_a_bad_spec_is_refused_in_one_line_before_any_job(change, message):
    with pytest.raises(InputError, match=message) as e:
        bench.parse_spec({**SPEC, **change})
    assert "\n" not in str(e.value)


def test_a_spec_file_that_is_not_toml_or_missing_is_named(tmp_path):
    with pytest.raises(InputError, match="is not valid TOML"):
        bench.load_spec(_toml(tmp_path, "name = [unclosed"))
    with pytest.raises(InputError, match="no SPEC file at"):
        bench.load_spec(tmp_path / "missing.toml")


def test_spec_settings_become_the_algorithms_config_and_jobs_their_own_directories(tmp_path):
    spec = bench.parse_spec(SPEC)
    assert spec.variants[1].config == LQRFLMConfig(samples=5, prior="none")
    jobs = bench.jobs(spec, tmp_path)
    assert [j.key for j in jobs] == [("reacher2d", "gmm", 0), ("reacher2d", "noprior", 0)]
    assert jobs[1].out == tmp_path / "tiny" / "reacher2d" / "noprior" / "s0"
    assert bench._slug("gym:Hopper-v5") == "gym-Hopper-v5" and bench._slug("my/file.py:Task") == "my-file.py-Task"


def test_a_variant_may_run_on_some_tasks_to_its_own_budget(tmp_path):
    spec = bench.parse_spec({**SPEC, "tasks": ["reacher2d", "pointmass"], "thresholds": {},
                             "variants": [{"label": "all", "algo": "lqr"},
                                          {"label": "few", "algo": "cem", "tasks": ["pointmass"], "budget": 8}]})
    jobs = bench.jobs(spec, tmp_path)
    assert [(j.key, j.budget) for j in jobs] == [(("reacher2d", "all", 0), 20), (("pointmass", "all", 0), 20),
                                                 (("pointmass", "few", 0), 8)]
    # the page leaves the variant out of the tasks it does not run on
    results = [{"key": j.key, "status": "done", "rows": [{"samples": "8", "metric": "0.5"}]} for j in jobs]
    page = "\n".join(bench.page(spec, results, tmp_path / "img", "img"))
    assert page.count("| few |") == 1 and page.count("| all |") == 2
    assert ("3 jobs (2 task(s) x 2 variant(s) x 1 seed(s), some variants on some of the tasks only), 20 samples "
            "per job (but few 8);") in page
    # a job not run yet (a page made from the finished ones) is listed as such, not as failed
    results[-1] = {"key": jobs[-1].key, "status": "not run", "rows": [], "error": None}
    page = "\n".join(bench.page(spec, results, tmp_path / "img", "img"))
    assert "## Not run yet" in page and "pointmass / few / seed 0" in page and "Failed jobs" not in page
    assert "| few | 0 of 1 |" in page


def test_part_of_a_sweep_runs_and_shows_only_the_named_tasks_and_variants(tmp_path):
    spec = bench.parse_spec({**SPEC, "tasks": ["reacher2d", "pointmass"], "thresholds": {},
                             "variants": [{"label": "a", "algo": "lqr"}, {"label": "b", "algo": "cem"},
                                          {"label": "c", "algo": "rwr", "tasks": ["reacher2d"]}]})
    part = bench.select(spec, tasks=("pointmass",), variants=("c", "a"))
    assert part.tasks == ("pointmass",) and [v.label for v in part.variants] == ["a", "c"]  # the SPEC's order
    assert [j.key for j in bench.jobs(part, tmp_path)] == [("pointmass", "a", 0)]  # c runs on reacher2d only
    assert bench.select(spec) == spec
    by_seed = bench.select(dataclasses.replace(spec, seeds=(0, 1, 2)), variants=("a",), seeds=(2, 0))
    assert [j.key for j in bench.jobs(by_seed, tmp_path)] == [("reacher2d", "a", 0), ("reacher2d", "a", 2),
                                                              ("pointmass", "a", 0), ("pointmass", "a", 2)]
    with pytest.raises(bench.SpecError, match=r"^--seeds 5: not a seed of the SPEC tiny \(it has: 0\)$"):
        bench.select(spec, seeds=(5,))
    with pytest.raises(bench.SpecError, match=r"^--variants d: not a variant of the SPEC tiny \(it has: a, b, c\)$"):
        bench.select(spec, variants=("a", "d"))
    with pytest.raises(bench.SpecError, match=r"^--tasks peg2d: not a task of the SPEC tiny \(it has: reacher2d, pointmass\)$"):
        bench.select(spec, tasks=("peg2d",))
    # a selection with no job is refused before anything runs
    path = _toml(tmp_path, 'name = "tiny"\ntasks = ["reacher2d", "pointmass"]\nseeds = [0]\nbudget = 5\n'
                           '[[variants]]\nlabel = "c"\nalgo = "rwr"\ntasks = ["reacher2d"]\n')
    with pytest.raises(bench.SpecError, match="runs none of the variants c on the tasks pointmass"):
        bench.sweep(BenchConfig(spec=path, out=tmp_path / "runs", serial=True, tasks=("pointmass",), variants=("c",)))
    assert not (tmp_path / "runs").exists()


def _by_hand(job, out):
    """The job's run made directly with train, to the iterations the sweep needed."""
    rows = read_metrics(job.out / "metrics.csv")
    cfg = TrainConfig(task=job.task, algo=job.config.algo, iterations=len(rows), seed=job.seed, out=out,
                      algo_config=job.config.algo_config)
    train(cfg)
    return read_metrics(out / "metrics.csv")


@pytest.mark.parametrize("serial", [True, False], ids=["in-process", "ray"])
def test_a_two_job_sweep_gives_the_metrics_of_the_same_runs_made_by_hand(tmp_path, serial):
    if not serial:
        pytest.importorskip("ray")
    spec = bench.parse_spec(SPEC)
    jobs = bench.jobs(spec, tmp_path / "sweep")
    results = bench.execute(jobs, serial=serial)
    assert [r["status"] for r in results] == ["done", "done"], [r["error"] for r in results]
    for job, result in zip(jobs, results):
        assert int(result["rows"][-1]["samples"]) >= spec.budget
        assert int(result["rows"][-2]["samples"]) < spec.budget  # grown to the budget, not past it
        assert metric_columns_equal(result["rows"], _by_hand(job, tmp_path / f"hand-{job.label}"))


def test_a_restarted_sweep_redoes_nothing_and_a_failed_job_is_reported_at_the_end(tmp_path):
    spec_path = _toml(tmp_path, """
name = "tiny"
tasks = ["reacher2d"]
seeds = [0]
budget = 10
[thresholds]
reacher2d = { value = 0.9 }
[[variants]]
label = "gmm"
algo = "lqr"
settings = { samples = 5 }
[[variants]]
label = "broken"
algo = "lqr"
settings = { samples = 5 }
""")
    out = tmp_path / "runs"
    broken = out / "tiny" / "reacher2d" / "broken" / "s0"
    broken.mkdir(parents=True)
    (broken / "metrics.csv").write_text("iteration,samples\n1,5\n")  # another run's results, no checkpoint
    cfg = BenchConfig(spec=spec_path, out=out, serial=True, write=tmp_path / "page" / "results.md")
    with pytest.raises(RunError, match="1 of 2 jobs failed"):
        bench.sweep(cfg)
    log = (out / "tiny" / "sweep.log").read_text()
    assert "broken seed 0: FAILED" in log and "gmm seed 0: done" in log
    page = (tmp_path / "page" / "results.md").read_text()
    assert "## Failed jobs" in page and "| gmm | 1 of 1 |" in page
    assert (tmp_path / "page" / "img" / "tiny-reacher2d.png").stat().st_size > 0
    good = out / "tiny" / "reacher2d" / "gmm" / "s0" / "metrics.csv"
    stamp = os.stat(good).st_mtime_ns
    (broken / "metrics.csv").unlink()  # mended: the restart runs only that job
    results = bench.sweep(cfg)
    assert os.stat(good).st_mtime_ns == stamp
    assert [r["status"] for r in results] == ["done", "done"]


def test_a_budget_beyond_the_iterations_allowed_fails_the_job_naming_the_budget(tmp_path, monkeypatch):
    """A typing-error budget is named as the budget (not as an iteration count the user never
    gave), before any training, and the sweep's record has the message without a class name."""
    import json

    from policysearch.run import preflight, resolved_config

    out = tmp_path / "run"
    out.mkdir()
    (out / "metrics.csv").write_text("iteration,samples\n1,20\n2,40\n")
    calls = []
    monkeypatch.setattr("policysearch.run.train", lambda *a, **k: calls.append(a))
    config = TrainConfig(task="reacher2d", iterations=2, out=out)
    (out / "config.json").write_text(json.dumps(resolved_config(config, preflight(config, memory=False)[1])))
    with pytest.raises(bench.SpecError, match=r"a budget of 1,000,000,000,000 samples needs about 50,000,000,000 "
                                              r"iterations at 20 samples per iteration; at most 10,000,000"):
        bench.grow(config, 10**12)
    assert calls == []
    job = bench.Job("reacher2d", "gmm", 0, out, config, 10**12, "samples", None, None)
    result = bench.run_job(job)
    assert result["status"] == "failed" and result["error"].startswith("a budget of 1,000,000,000,000 samples")


def test_kept_data_stands_for_a_finished_job_whose_run_is_gone_and_only_then(tmp_path, monkeypatch):
    spec = bench.parse_spec(dict(SPEC, budget=10))
    keep = tmp_path / "kept"
    first = bench.execute(bench.jobs(spec, tmp_path / "a", keep), serial=True)
    assert [r["kept"] for r in first] == [False, False]
    kept = keep / "tiny" / "reacher2d" / "gmm" / "s0"
    assert sorted(p.name for p in kept.iterdir()) == ["config.json", "metrics.csv"]  # no checkpoint kept
    calls = []
    monkeypatch.setattr(bench, "grow", lambda *a, **k: calls.append(a) or [])  # any training is seen
    again = bench.execute(bench.jobs(spec, tmp_path / "b", keep), serial=True)  # another machine: no runs
    assert calls == [] and [r["kept"] for r in again] == [True, True]
    assert [r["rows"] for r in again] == [r["rows"] for r in first]
    more = bench.execute(bench.jobs(dataclasses.replace(spec, budget=15), tmp_path / "c", keep), serial=True)
    assert len(calls) == 2 and not any(r["kept"] for r in more)  # a larger budget than kept: trained
    calls.clear()
    other = dataclasses.replace(spec.variants[0], config=dataclasses.replace(spec.variants[0].config, kl_step=0.5))
    bench.execute(bench.jobs(dataclasses.replace(spec, variants=(other,)), tmp_path / "d", keep), serial=True)
    assert len(calls) == 1  # other settings: trained
    good = (kept / "metrics.csv").read_text()
    (kept / "metrics.csv").write_text("iteration,samples\n1,abc\n")  # damaged: it fails its own job, not the sweep
    job_list = bench.jobs(spec, tmp_path / "e", keep)
    bench.check_jobs(job_list, "spec")
    damaged = bench.execute(job_list, serial=True)
    assert damaged[0]["status"] == "failed" and "metrics.csv" in damaged[0]["error"], damaged[0]
    assert damaged[1]["status"] == "done" and damaged[1]["kept"]
    header, first_row, *rest = good.splitlines()
    at = header.split(",").index("samples")
    cells = first_row.split(",")
    cells[at] = ""
    # a row without samples before the last (which reaches the budget): the kept file is damaged
    (kept / "metrics.csv").write_text("\n".join([header, ",".join(cells), first_row, *rest]) + "\n")
    cut = bench.execute(bench.jobs(spec, tmp_path / "f", keep), serial=True)  # a kept row without samples
    assert cut[0]["status"] == "failed" and "has rows without a value of samples" in cut[0]["error"], cut[0]


def test_an_address_without_ray_says_how_to_install_it(tmp_path, monkeypatch):
    monkeypatch.setattr(bench, "_ray", lambda: None)
    with pytest.raises(InputError, match=r"needs Ray\. Ray is not installed; install it with: pip install "):
        bench.sweep(BenchConfig(spec=_toml(tmp_path, "name = 'x'"), address="auto"))


def test_sweep_options_are_checked_before_any_job(tmp_path):
    spec = _toml(tmp_path, 'name = "tiny"\ntasks = ["reacher2d"]\nseeds = [0]\nbudget = 10\n'
                           '[[variants]]\nlabel = "a"\nalgo = "lqr"\n')
    with pytest.raises(InputError, match=r"^--serial runs the jobs in this process and --address auto .*give one"):
        bench.sweep(BenchConfig(spec=spec, serial=True, address="auto"))
    afile = tmp_path / "afile"
    afile.write_text("")
    with pytest.raises(InputError, match=r"^--out .*afile: cannot make the directory"):
        bench.sweep(BenchConfig(spec=spec, serial=True, out=afile))
    with pytest.raises(InputError, match=r"^--write .* is a directory; give the page's file"):
        bench.sweep(BenchConfig(spec=spec, serial=True, out=tmp_path / "runs", write=tmp_path))
    with pytest.raises(InputError, match=r"^--write .*afile.*: cannot make the directory"):
        bench.sweep(BenchConfig(spec=spec, serial=True, out=tmp_path / "runs", write=afile / "page.md"))
    assert not (tmp_path / "runs" / "tiny" / "reacher2d").exists()  # no job ran


def test_a_metric_no_job_writes_is_named_before_any_job(tmp_path):
    spec = _toml(tmp_path, 'name = "tiny"\ntasks = ["reacher2d"]\nseeds = [0]\nbudget = 10\nmetric = "nosuch"\n'
                           '[[variants]]\nlabel = "a"\nalgo = "lqr"\nsettings = { samples = 5 }\n')
    with pytest.raises(bench.SpecError, match=r"metric='nosuch' is not a column any job writes; allowed: "
                                              r".*\bmetric\b"):
        bench.sweep(BenchConfig(spec=spec, serial=True, out=tmp_path / "runs"))
    assert not (tmp_path / "runs" / "tiny" / "reacher2d").exists()  # no job ran


@pytest.mark.parametrize("tasks, variant, message", [
    ('["gym:Bogus-v9"]', 'algo = "trpo"', r"task gym:Bogus-v9, variant a: .*Bogus-v9"),
    ('["gym:Hopper-v5"]', 'algo = "lqr"', r"task gym:Hopper-v5, variant a: algorithm 'lqr' needs a task with a "
                                          r"differentiable cost"),
    ('["reacher2d"]', 'algo = "lqr"\nsettings = { samples = 1000000000 }', r"task reacher2d, variant a: an iteration "
                                                                           r"of lqr .* needs about"),
])
def test_a_job_that_train_would_refuse_is_named_before_any_job(tmp_path, tasks, variant, message):
    spec = _toml(tmp_path, f'name = "tiny"\ntasks = {tasks}\nseeds = [0, 1]\nbudget = 10\n'
                           f'[[variants]]\nlabel = "a"\n{variant}\n')
    with pytest.raises(bench.SpecError, match=message) as e:
        bench.sweep(BenchConfig(spec=spec, serial=True, out=tmp_path / "runs"))
    assert str(e.value).startswith(str(spec)) and "\n" not in str(e.value)
    assert not (tmp_path / "runs" / "tiny").exists() or not any((tmp_path / "runs" / "tiny").rglob("metrics.csv"))


def test_threshold_and_grid_helpers():
    rows = [{"samples": "10", "metric": "0.5"}, {"samples": "20", "metric": ""}, {"samples": "30", "metric": "0.08"}]
    th = bench.Threshold(0.1, below=True)
    assert bench.to_threshold(rows, "samples", "metric", th) == 30.0
    assert np.isnan(bench.to_threshold(rows, "samples", "metric", bench.Threshold(0.01)))
    assert bench.to_threshold(rows, "samples", "metric", bench.Threshold(0.4, below=False)) == 10.0
    xs, ys = bench.curve(rows, "samples", "metric")
    np.testing.assert_array_equal(xs, [10, 30])
    np.testing.assert_array_equal(bench.on_grid(xs, ys, np.array([5.0, 10, 25, 40])), [np.nan, 0.5, 0.5, 0.08])


def test_the_readme_spec_and_the_module_docs_spec_are_valid():
    import re
    import tomllib
    from pathlib import Path

    readme = (Path(__file__).resolve().parent.parent / "README.md").read_text()
    spec = bench.parse_spec(tomllib.loads(re.search(r"```toml\n(.*?)```", readme, re.S).group(1)))
    assert [v.label for v in spec.variants] == ["gmm-5", "linear-20"]
    doc = bench.__doc__.split("A SPEC is a TOML file:\n\n", 1)[1].split("\n\n", 1)[0]
    spec = bench.parse_spec(tomllib.loads("\n".join(line[4:] for line in doc.splitlines())))
    assert spec.variants[0].paper == {"peg2d": 80.0} and spec.task_options == {"peg2d": ("T=150",)}


def test_a_planner_variant_runs_its_iterations_and_is_drawn_as_a_line(tmp_path):
    spec = bench.parse_spec({**SPEC, "tasks": ["pointmass"], "thresholds": {"pointmass": {"value": 0.05}},
                             "variants": [{"label": "ilqg", "algo": "ilqg", "iterations": 3},
                                          {"label": "cem", "algo": "cem", "settings": {"samples": 4}}]})
    results = bench.execute(bench.jobs(spec, tmp_path / "sweep"), serial=True)
    assert [r["status"] for r in results] == ["done", "done"], [r["error"] for r in results]
    planner = results[0]["rows"]
    assert len(planner) == 3 and all(int(r["samples"]) == 0 for r in planner)  # no budget of samples to grow to
    assert int(results[1]["rows"][-1]["samples"]) >= spec.budget
    page = "\n".join(bench.page(spec, results, tmp_path / "img", "img"))
    assert "| ilqg | 1 of 1 |" in page and "planner, no samples: reached (1 of 1)" in page


@pytest.mark.parametrize("name", ["paper3-figure1", "paper3-figure2"])
def test_the_shipped_paper_specs_are_valid(name):
    from pathlib import Path

    spec = bench.load_spec(Path(__file__).resolve().parent.parent / "benchmarks" / "specs" / f"{name}.toml")
    assert len(spec.seeds) == 3 and spec.x == "samples"
    algos_used = {v.algo for v in spec.variants}
    assert algos_used >= ({"lqr", "reps", "reps-pseudo", "cem", "rwr", "pilco", "ilqg"} if name.endswith("1")
                          else {"mdgps", "gps", "cem-net", "rwr-net"})


def test_samples_to_the_threshold_count_a_seed_that_never_reached_it_as_beyond_the_others(tmp_path):
    nan = float("nan")
    assert bench.median_hit([20.0, 30.0, nan]) == 30.0  # 2 of 3 reached: the median is theirs and the miss
    assert bench.median_hit([20.0, nan, nan]) == float("inf") and bench.median_hit([]) == float("inf")
    assert bench.median_hit([20.0, 40.0, 30.0]) == 30.0
    spec = bench.parse_spec({**SPEC, "seeds": [0, 1, 2], "variants": SPEC["variants"][:1]})
    rows = {0: [("10", "0.95"), ("20", "0.5")], 1: [("10", "0.8")], 2: [("10", "0.99"), ("20", "0.97")]}
    results = [{"key": ("reacher2d", "gmm", seed), "status": "done", "error": "", "kept": False,
                "rows": [{"samples": x, "metric": m} for x, m in r]} for seed, r in rows.items()]
    page = "\n".join(bench.page(spec, results, tmp_path / "img", "img"))
    assert "| 20 (2 of 3) |" in page, page


def test_a_run_already_there_counts_only_with_the_jobs_settings_and_budget(tmp_path):
    spec = bench.parse_spec(dict(SPEC, budget=20, variants=SPEC["variants"][:1]))
    (job,) = bench.jobs(spec, tmp_path / "sweep")
    first = bench.run_job(job)
    assert first["status"] == "done" and [int(r["samples"]) for r in first["rows"]] == [10, 20]
    smaller = dataclasses.replace(job, budget=10)  # a finished run of a larger budget: its first rows
    assert [int(r["samples"]) for r in bench.run_job(smaller)["rows"]] == [10]
    other = dataclasses.replace(job, config=dataclasses.replace(
        job.config, algo_config=dataclasses.replace(job.config.algo_config, kl_step=0.5)))
    result = bench.run_job(other)  # the SPEC's settings changed, the directory is the same: not read as done
    assert result["status"] == "failed" and "different configuration (lqr.kl_step: 1.0 -> 0.5" in result["error"]
    (job.out / "metrics.csv").write_text("iteration,env_steps\n1,500\n2,1000\n")  # no samples column
    result = bench.run_job(job)
    assert result["status"] == "failed" and "has rows without a value of samples" in result["error"]


def test_a_planner_without_iterations_fails_its_job_saying_so(tmp_path):
    spec = bench.parse_spec({**SPEC, "tasks": ["pointmass"], "thresholds": {},
                             "variants": [{"label": "ilqg", "algo": "ilqg"}]})
    (job,) = bench.jobs(spec, tmp_path / "sweep")
    result = bench.run_job(job)
    assert result["status"] == "failed" and "drew no samples in its iteration 1" in result["error"], result["error"]
    assert "give its variant `iterations`" in result["error"]
