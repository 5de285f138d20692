"""benchmarks/results.py's judgement of the targets: met or missed from metrics rows, and the
settings it trains with (the page is only as honest as these)."""

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "benchmarks"))
import results  # noqa: E402


def peg_rows(per_iteration: list[tuple[list[float], list[float]]]) -> list[dict]:
    """metrics rows of a peg run: (train distances [4], test distances [4]) per iteration, 20 samples each."""
    rows = []
    for i, (train, test) in enumerate(per_iteration):
        row = {"iteration": str(i + 1), "samples": str(20 * (i + 1))}
        row.update({f"policy/train{m}": str(v) for m, v in enumerate(train)})
        row.update({f"policy/test{m}": str(v) for m, v in enumerate(test)})
        rows.append(row)
    return rows


IN, OUT = 0.05, 0.35  # inserted, not inserted


def test_peg_lines_need_every_seed_to_hold_three_slots_in_each_of_the_last_five():
    good = peg_rows([([OUT] * 4, [OUT] * 4)] * 5 + [([IN, IN, IN, OUT], [IN] * 4)] * 5)
    dip = peg_rows([([OUT] * 4, [OUT] * 4)] * 5 + [([IN, IN, IN, OUT], [IN] * 4)] * 4 + [([IN, IN, OUT, OUT], [IN] * 4)])
    spec = results.TaskSpec(10, 400, "")
    lines = {what: (values, met) for what, values, met in results.target_lines("peg2d", [good, good, good], spec)}
    held = next(k for k in lines if k.startswith("train") and "last 5" in k)
    assert lines[held] == ([3, 3, 3], True)
    lines = {what: (values, met) for what, values, met in results.target_lines("peg2d", [good, dip, good], spec)}
    assert lines[held] == ([3, 2, 3], False)  # one iteration with 2 slots in one seed misses the line
    best = next(k for k in lines if k.startswith("test") and "best" in k)
    assert lines[best] == ([4, 4, 4], True)


def test_peg_best_iteration_counts_only_within_the_sample_budget():
    late = peg_rows([([OUT] * 4, [OUT] * 4)] * 5 + [([IN] * 4, [IN] * 4)] * 5)  # inserts from 120 samples on
    lines = results.target_lines("peg2d", [late], results.TaskSpec(10, 100, ""))
    assert [(v, met) for what, v, met in lines if what.startswith("train") and "best" in what] == [([0], False)]


def test_octopus_is_measured_against_the_tip_s_initial_distance():
    start = results.initial_distances("octopus", "train")
    assert len(start) == 8 and all(0.4 < d < 1.0 for d in start)  # the arm starts straight, 0.5-1 from each target
    row = {f"policy/train{m}": str(0.09 * d) for m, d in enumerate(start)}
    row.update({f"policy/test{m}": str(0.5) for m in range(4)})
    lines = {what: (values, met) for what, values, met in results.target_lines("octopus", [[row]], results.SPECS["octopus"])}
    train, test = (lines[k] for k in sorted(lines, key=lambda k: not k.startswith("train")))
    assert train[1] and train[0][0] == pytest.approx(0.09)
    assert not test[1]


def test_walker_needs_four_fifths_standing_and_farther_than_the_demonstration_on_the_same_conditions():
    """The distance line divides each split's network distance by the demonstration's own
    mean-action distance on that split (both splits stand: 4.75 and 4.68 m) and takes the worse."""
    train, test = results.demo_distance("walker", "train"), results.demo_distance("walker", "test")
    assert 4.5 < test < train < 5.0
    first = {"metric": "4.5"}
    walks = {"policy/train_fell": "0", "policy/test_fell": "0", "policy/train_metric": str(train * 1.02),
             "policy/test_metric": str(test * 1.01)}
    falls = dict(walks, **{"policy/test_fell": "1", "policy/test_metric": "nan"})
    slow = dict(walks, **{"policy/test_metric": str(test * 0.99)})
    lines = results.target_lines("walker", [[first, walks]], results.SPECS["walker"])
    assert [met for _, _, met in lines] == [True, True] and lines[1][1] == [pytest.approx(1.01)]
    lines = results.target_lines("walker", [[first, falls]], results.SPECS["walker"])
    assert [(v, met) for _, v, met in lines] == [([0.5], False), ([pytest.approx(1.02)], True)]
    lines = results.target_lines("walker", [[first, slow]], results.SPECS["walker"])
    assert lines[1][1:] == ([pytest.approx(0.99)], False)  # one split behind its demonstration: missed


def test_the_contact_setting_reaches_the_peg_runs_only():
    peg = results.algo_config("peg2d", "mdgps")
    assert (peg.traj.kl_step, peg.traj.min_step_mult, peg.traj.max_step_mult) == (2.0, 0.5, 1.0)
    gps3d = results.algo_config("peg3d", "gps")
    assert (gps3d.traj.kl_step, gps3d.nu, gps3d.policy_buffer, gps3d.policy.average) == (2.0, 0.01, 3, 0.5)
    assert results.algo_config("peg2d", "gps").policy_buffer == 1  # peg3d's fit settings stay peg3d's
    octopus = results.algo_config("octopus", "mdgps")
    assert (octopus.traj.kl_step, octopus.traj.max_step_mult) == (1.0, 10.0)
    assert results.algo_config("swimmer", "lqr") is not None  # lqr's config has no traj section to edit


def test_a_task_s_settings_per_algorithm_reach_that_algorithm_and_name_their_flags(monkeypatch):
    spec = results.TaskSpec(1, 10, "", {"kl_step": 0.2},
                            {"gps": {"nu": 0.0, "policy.width": 256, "policy.weighting": "uniform"}})
    monkeypatch.setitem(results.SPECS, "walker", spec)
    gps = results.algo_config("walker", "gps")
    assert (gps.nu, gps.policy.width, gps.policy.weighting, gps.traj.kl_step) == (0.0, 256, "uniform", 0.2)
    assert gps.policy.depth == 2  # the rest stays the default
    mdgps = results.algo_config("walker", "mdgps")
    assert (mdgps.policy.width, mdgps.traj.kl_step) == (64, 0.2)
    assert results.settings_flags(spec, "gps") == ("--gps.traj.kl-step 0.2 --gps.nu 0 --gps.policy.width 256 "
                                                   "--gps.policy.weighting uniform")
    monkeypatch.setitem(results.SPECS, "walker", results.TaskSpec(1, 10, "", {}, {"gps": {"policy.widht": 3}}))
    with pytest.raises(KeyError, match="PolicyConfig has no field 'widht'"):
        results.algo_config("walker", "gps")


def test_a_run_made_with_other_settings_is_refused_not_reused(tmp_path):
    from rich.console import Console

    from policysearch.config import MDGPSConfig, PolicyConfig
    from policysearch.run import TrainConfig, train

    out = results.run_dir(tmp_path, "pointmass", "mdgps", 0)
    assert out.name == "pointmass-v0-mdgps-s0"  # named by the task's version: a new version starts its own runs
    other = MDGPSConfig(sample="controllers", policy=PolicyConfig(steps=20))  # not what the page would run
    train(TrainConfig(task="pointmass", algo="mdgps", iterations=1, seed=0, out=out, algo_config=other),
          console=Console(quiet=True))
    with pytest.raises(SystemExit, match="different configuration.*delete"):
        results.run_job(tmp_path, "pointmass", "mdgps", 0, 1, Console(quiet=True), kept=tmp_path / "kept")


def test_a_job_s_data_kept_in_the_repository_stands_in_for_its_missing_run_directory(tmp_path, monkeypatch):
    """run_job copies a trained job's config.json and metrics.csv into the kept data; with the
    run directory gone it reads them back instead of training, but only for the same settings
    and as many iterations (otherwise it trains)."""
    import shutil

    import _archive
    from rich.console import Console

    runs, kept = tmp_path / "runs", tmp_path / "data"
    trained = []
    real_train = _archive.train
    monkeypatch.setattr(_archive, "train", lambda cfg, console: trained.append(cfg.iterations) or real_train(cfg, console))
    first = results.run_job(runs, "pointmass", "lqr", 0, 2, Console(quiet=True), kept=kept)
    copy = kept / "pointmass-v0-lqr-s0"
    assert trained == [2] and (copy / "metrics.csv").is_file() and (copy / "config.json").is_file()
    assert not (copy / "checkpoint.npz").exists()  # the data only
    shutil.rmtree(runs)
    assert results.run_job(runs, "pointmass", "lqr", 0, 2, Console(quiet=True), kept=kept) == first
    assert results.run_job(runs, "pointmass", "lqr", 0, 1, Console(quiet=True), kept=kept) == first[:1]
    assert trained == [2] and not runs.exists()  # read, not trained
    results.run_job(runs, "pointmass", "lqr", 0, 3, Console(quiet=True), kept=kept)  # more than is kept
    assert trained == [2, 3]
    shutil.rmtree(runs)
    monkeypatch.setitem(results.SPECS, "pointmass", results.TaskSpec(2, 10, "", algos={"lqr": {"kl_step": 0.5}}))
    results.run_job(runs, "pointmass", "lqr", 0, 2, Console(quiet=True), kept=kept)  # other settings: trained
    assert trained == [2, 3, 2]


def test_a_section_with_task_options_runs_them_in_its_own_directories(tmp_path):
    """swimmer-10s runs the swimmer with its options (T=200: the line reads 10 s) into run
    directories of its own, beside the default swimmer's; its target line is the swimmer's."""
    spec = results.SPECS["swimmer-10s"]
    assert results.task_of("swimmer-10s") == ("swimmer", spec.options) and results.task_of("peg2d") == ("peg2d", ())
    assert results.run_dir(tmp_path, "swimmer-10s", "gps", 1).name == "swimmer-v0-10s-gps-s1"
    assert results.run_dir(tmp_path, "swimmer", "gps", 1).name == "swimmer-v0-gps-s1"
    made = results.make_task("swimmer-10s")
    assert made.T * made.dt == pytest.approx(10.0) and made.config.start == "wave"
    rows = [{"samples": str(10 * (i + 1)), "policy/train_metric": str(d)} for i, d in enumerate((1.0, 2.2, 1.5))]
    (what, values, met), = results.target_lines("swimmer-10s", [rows, rows], spec)
    assert "10 s horizon" in what and values == [2.2, 2.2] and met
    late = rows + [{"samples": "510", "policy/train_metric": "3.0"}]  # past the 500 samples: not counted
    short = [dict(r, **{"policy/train_metric": "1.0"}) for r in rows]
    (_, values, met), = results.target_lines("swimmer-10s", [late, short + late[3:]], spec)
    assert values == [2.2, 1.0] and not met
    assert results.algo_config("swimmer-10s", "gps").nu == 0.01  # the swimmer's gps setting


def test_the_10_s_swimmer_counts_toward_the_swimmers_target_once():
    """swimmer-10s's line is another setting of the swimmer's one target: two lines, one target,
    met when either is; the other tasks' targets stay their own."""
    five = "distance swum (m) in the 5 s horizon, best iteration within 500 samples: >= 2.1 (speed = distance / 5 s)"
    ten = five.replace("5 s", "10 s")
    rows = [("swimmer", "gps", five, False), ("swimmer-10s", "mdgps", ten, True), ("peg2d", "gps", "slots: >= 3", False)]
    count, task_met = results.tally(rows)
    assert count == "**Targets met: 1 of 3 lines; 1 of 2 targets by at least one of the algorithms.**"
    assert task_met == {"swimmer": {"gps": False}, "swimmer-10s": {"mdgps": True}, "peg2d": {"gps": False}}
    assert results.tally(rows[:1] + rows[2:])[0].endswith("0 of 2 targets by at least one of the algorithms.**")


def test_lqr_on_the_walker_must_keep_its_falls_under_a_tenth_while_its_distance_grows():
    """lqr's two walker lines, on its noisy rollouts: the largest share fallen at any iteration
    (<= 0.1), and the mean distance of its last 5 iterations over iteration 1's (> 1.02);
    an iteration where every rollout fell (nan) is no growth."""
    def rows(distances, fell):
        return [{"metric": str(d), "extra/fell": str(f)} for d, f in zip(distances, fell)]

    growing = rows([4.75, 4.8, 4.9, 4.95, 5.0, 5.0, 5.05], [0.0, 0.1, 0.0, 0.0, 0.0, 0.1, 0.0])
    flat = rows([4.75, 4.76, 4.77, 4.76, 4.77, 4.75, 4.77], [0.0] * 7)
    falling = rows([4.75, 4.8, 4.9, 4.95, 5.0, 5.0, 5.05], [0.0, 0.0, 0.2, 0.0, 0.0, 0.0, 0.0])
    lost = rows([4.75, 4.8, 4.9, 4.95, 5.0, 5.0, float("nan")], [0.0] * 6 + [1.0])
    (fell_what, fell, fell_met), (grow_what, grown, grown_met) = results.lqr_walker_lines([growing, flat])
    assert fell == [0.1, 0.0] and fell_met and "<= 0.1" in fell_what
    assert grown == [pytest.approx(4.98 / 4.75), pytest.approx(4.764 / 4.75)] and not grown_met  # flat: not grown
    assert results.worst_of(grow_what, grown) == grown[1] and results.worst_of(fell_what, fell) == 0.1
    (_, fell, fell_met), (_, grown, grown_met) = results.lqr_walker_lines([growing, falling])
    assert fell == [0.1, 0.2] and not fell_met and grown_met
    (_, fell, _), (_, grown, grown_met) = results.lqr_walker_lines([lost])
    assert fell == [1.0] and grown == [0.0] and not grown_met


def test_walker_fast_asks_the_cost_for_more_and_counts_toward_the_walker_s_target():
    """walker-fast is the walker with its cost at 1.2 m/s, in run directories of its own; lqr
    gets the task's C-step settings as its own flags (walker-fast's own: a small step that may grow); its
    lines count toward the walker's targets (one target per line, met when either section meets
    it), lqr's lines included."""
    spec = results.SPECS["walker-fast"]
    assert results.make_task("walker-fast").config.v_target == 1.2 and results.make_task("walker").config.v_target == 1.0
    assert results.run_dir(Path("r"), "walker-fast", "gps", 0).name == "walker-v1-fast-gps-s0"
    lqr = results.algo_config("walker", "lqr")
    assert (lqr.kl_step, lqr.min_step_mult, lqr.max_step_mult, lqr.samples) == (0.2, 0.01, 1.0, 5)
    assert results.settings_flags(results.SPECS["walker"], "lqr") == "--lqr.kl-step 0.2 --lqr.max-step-mult 1"
    # at 1.2 m/s lqr takes a step of 0.03 whose multiplier stays in [1, 10]; gps keeps the walker's
    lqr = results.algo_config("walker-fast", "lqr")
    assert (lqr.kl_step, lqr.min_step_mult, lqr.max_step_mult, lqr.samples) == (0.03, 1.0, 10.0, 5)
    assert results.settings_flags(spec, "lqr") == "--lqr.kl-step 0.03 --lqr.max-step-mult 10 --lqr.min-step-mult 1"
    gps = results.algo_config("walker-fast", "gps")
    assert (gps.traj.kl_step, gps.policy.width, gps.nu) == (0.2, 256, 0.01)
    far = "last iteration: distance / the demonstration's: > 1"
    falls = "controllers' noisy rollouts: largest share that fell at any iteration: <= 0.1"
    page = "\n".join(["## walker (30 iterations)", "", "| a | b | c | d | e | f |",
                      f"| gps | {far} | 0.98 | 0.98 | 0.98 | missed |", f"| lqr | {falls} | 0 | 0 | 0 | **met** |",
                      "## walker-fast (30 iterations)", "", f"| gps | {far} | 1.04 | 1.04 | 1.04 | **met** |",
                      f"| lqr | {falls} | 0.2 | 0.2 | 0.2 | missed |"])
    rows = results.page_targets(page)
    assert [(t, a, m) for t, a, _, m in rows] == [("walker", "gps", False), ("walker", "lqr", True),
                                                  ("walker-fast", "gps", True), ("walker-fast", "lqr", False)]
    count, task_met = results.tally(rows)
    assert count == "**Targets met: 2 of 4 lines; 2 of 2 targets by at least one of the algorithms.**"
    claims = "\n".join(results.claims_table(task_met, {}))
    assert "cost at 1 m/s: does not hold yet" in claims and "at 1.2 m/s (walker-fast): **holds** (gps:" in claims


def test_the_swimmer_reference_gait_swims_forward_and_standing_still_does_not():
    """The page's scale for the swimmer: a travelling wave swims (a lag of -pi/4 forward, +pi/4
    the other way), a zero-frequency gait does not move, and the sweep is deterministic."""
    import swimmer_gaits

    from policysearch import tasks

    task = tasks.make("swimmer")
    forward = swimmer_gaits.gait_distance(task, 6.0, -0.785)
    assert forward > 0.5, forward
    assert swimmer_gaits.gait_distance(task, 6.0, 0.785) < forward - 0.5
    assert abs(swimmer_gaits.gait_distance(task, 0.0, 0.0)) < 0.05
    assert swimmer_gaits.gait_distance(task, 6.0, -0.785) == forward


def test_sb3_wall_time_line_is_judged_per_million_steps(tmp_path):
    """The side-by-side line divides our median wall time per 1M steps by sb3-contrib's and
    compares it with 0.5; an absent measurement says how to make it rather than a number."""
    import json

    def page(ours_s, sb3_s, steps=100_000):
        rows = [{"who": "policysearch trpo", "seed": 0, "steps": steps + 2000, "wall_s": ours_s * 1.02,
                 "sampled": 900.0, "mean_action": 1200.0},
                {"who": "sb3-contrib TRPO", "seed": 0, "steps": steps, "wall_s": sb3_s, "sampled": 1000.0,
                 "mean_action": 1300.0}]
        path = tmp_path / "c.json"
        path.write_text(json.dumps({"env": "Hopper-v5", "steps": steps, "sb3_settings": {"n_steps": 1024},
                                    "sb3_envs": 2, "rows": rows}))
        return "\n".join(results.sb3_section(path))

    met = page(30.0, 70.0)
    assert "ours 300 s, sb3-contrib's 700 s, ratio 0.43" in met and ": met.**" in met and "scaled to 1M" in met
    missed = page(40.0, 70.0, steps=1_000_000)
    assert "ratio 0.58" in missed and ": missed.**" in missed and "scaled" not in missed
    absent = "\n".join(results.sb3_section(results.ROOT / "runs" / "compare" / "nothing-here.json"))
    assert "make compare" in absent and "ratio" not in absent


def _fig1_results(spec, curves):
    """Fabricated sweep results: curves[(task, label)] = [(samples, metric), ...] for every seed."""
    out = []
    for task in spec.tasks:
        for v in spec.variants:
            flat = [(100, 1.0), (2000, 0.9)] if task != "swimmer" else [(100, 0.0), (2000, 0.1)]
            pts = curves.get((task, v.label), flat)
            for s in spec.seeds:
                out.append({"key": (task, v.label, s), "status": "done",
                            "rows": [{"samples": str(x), "metric": str(y)} for x, y in pts]})
    return out


def test_figure1_claims_are_judged_from_the_sweep():
    import figure1

    from policysearch import bench

    spec = bench.load_spec(figure1.SPEC)
    good = {(t, "lqr-gmm-5"): [(20, 0.5), (60, 0.05), (2000, 0.01)] for t in ("peg2d-v1", "peg3d", "octopus-v0")}
    good[("swimmer", "lqr-gmm-5")] = [(20, 0.1), (200, 0.9)]
    good[("peg3d", "ilqg")] = [(0, 0.2), (0, 0.09)]
    lines = "\n".join(figure1.claims(spec, _fig1_results(spec, good)))
    assert "| peg2d-v1: lqr-gmm-5 (the GMM prior) reaches the threshold with the fewest samples | lqr-gmm-5: 60;" in lines
    assert lines.count("| holds |") == 6  # 4 tasks, no baseline inserts in 3D, lqr beats ilqg on peg3d
    # a baseline that inserts once in 3D, and an iLQG plan better than lqr, turn two verdicts
    bad = {**good, ("peg3d", "cem-20"): [(100, 0.5), (400, 0.08), (2000, 0.3)], ("peg3d", "ilqg"): [(0, 0.001)]}
    lines = "\n".join(figure1.claims(spec, _fig1_results(spec, bad)))
    assert "does not hold (cem-20)" in lines
    claim = "| peg3d: lqr beats iLQG with the known model (final distance, median over seeds; the best iLQG variant) |"
    assert f"{claim} lqr-gmm-5 0.01, ilqg 0.001 | does not hold |" in lines
    # the verdict is against the strongest planner variant in the SPEC
    other = {**good, ("peg3d", "ilqg-state"): [(0, 0.002)]}
    assert f"{claim} lqr-gmm-5 0.01, ilqg-state 0.002 | does not hold |" in "\n".join(
        figure1.claims(spec, _fig1_results(spec, other)))


def _fig2_rows(samples_metric, slots=None, fell=None):
    """metrics rows of a network run: (samples, policy/train_metric) per iteration; slots: per
    iteration (train distances, test distances); fell: the last iteration's fraction fallen."""
    rows = []
    for i, (x, y) in enumerate(samples_metric):
        row = {"samples": str(x), "policy/train_metric": str(y)}
        if slots:
            row.update({f"policy/train{m}": str(v) for m, v in enumerate(slots[i][0])})
            row.update({f"policy/test{m}": str(v) for m, v in enumerate(slots[i][1])})
        if fell is not None:
            row.update({"policy/train_fell": str(fell), "policy/test_fell": str(fell)})
        rows.append(row)
    return rows


def test_figure2_claims_are_judged_from_the_sweep():
    import figure2

    from policysearch import bench

    spec = bench.load_spec(figure2.SPEC)
    swim = {"cem-net-100": [(200, 0.5), (2800, 2.2), (4000, 2.3)], "rwr-net-100": [(200, 0.1), (4000, 0.4)]}
    miss = ([OUT] * 4, [OUT] * 4)
    peg = {"rwr-net-20": [miss, ([IN, OUT, OUT, OUT], [OUT] * 4)]}
    results_ = []
    for task, label, rows in (
            [("swimmer", lab, _fig2_rows(pts)) for lab, pts in swim.items()]
            + [("peg2d-v1", lab, _fig2_rows([(80, 0.3), (160, 0.2)], sl)) for lab, sl in peg.items()]
            + [("walker", "cem-net-20", _fig2_rows([(40, 1.0), (80, 2.0)], fell=0.5))]):
        results_ += [{"key": (task, label, s), "status": "done", "rows": rows} for s in spec.seeds]
    lines = "\n".join(figure2.claims(spec, results_))
    assert ("cem-net-100: best 2.20 m within 3,000 samples (median of 3 seeds; per seed 2.20, 2.20, 2.20); "
            "2.1 m reached after: 2,800 (3 of 3 seeds)") in lines
    assert "rwr-net-100: best 0.40 m within 4,000 samples" in lines and "0.5 m reached after: never (0 of 3" in lines
    assert "rwr-net-20: training slots 1, 1, 1, test slots 0, 0, 0" in lines
    assert "| the baselines' half holds (no baseline finds 3 of 4 of both); GPS's own jobs" in lines
    # GPS's half: a guided variant that finds 3 of 4 of both in every seed, or one that does not
    three = ([IN, IN, IN, OUT], [IN, OUT, IN, IN])
    for gps_slots, verdict in ((three, "| holds (mdgps-5-contact find 3 of 4 of both in every seed; no baseline in any)"),
                               (([IN, OUT, IN, OUT], [IN] * 4), "| does not hold: no baseline finds 3 of 4 of both, "
                                                                "and neither does GPS in every seed")):
        with_gps = results_ + [{"key": ("peg2d-v1", "mdgps-5-contact", s), "status": "done",
                                "rows": _fig2_rows([(20, 0.3), (40, 0.05)], [miss, gps_slots])} for s in spec.seeds]
        claim = "\n".join(figure2.claims(spec, with_gps))
        assert verdict in claim and "mdgps-5-contact: training slots" in claim, claim
    assert "RWR's most training slots in any seed: 1 (paper: 1)" in lines
    assert "cem-net-20: 50% of the network's rollouts fell" in lines
    assert "the baselines' half holds (every one falls in more than 20%); GPS's own walker jobs" in lines
    for fell_gps, verdict in ((0.1, "holds (mdgps-5-walker stand; every baseline falls"), (1.0, "and so does GPS (mdgps-5-walker 100%)")):
        with_gps = results_ + [{"key": ("walker", "mdgps-5-walker", s), "status": "done",
                                "rows": _fig2_rows([(40, 1.0)], fell=fell_gps)} for s in spec.seeds]
        assert verdict in "\n".join(figure2.claims(spec, with_gps))
    # a baseline that finds 3 of 4 training and test slots, and one that stands, turn the verdicts
    found = ([IN, IN, IN, OUT], [IN, IN, IN, OUT])
    results_ += [{"key": ("peg2d-v1", "cem-net-100", s), "status": "done",
                  "rows": _fig2_rows([(400, 0.3), (800, 0.1)], [miss, found])} for s in spec.seeds]
    results_ += [{"key": ("walker", "rwr-net-100", s), "status": "done",
                  "rows": _fig2_rows([(200, 1.0)], fell=0.1)} for s in spec.seeds]
    lines = "\n".join(figure2.claims(spec, results_))
    assert "does not hold (cem-net-100)" in lines and "does not hold (rwr-net-100 stand)" in lines
    # claims without a finished run are left out
    assert figure2.claims(spec, []) == []


def test_push_recovery_grid_and_its_judgement():
    import numpy as np

    import push_recovery as pr

    task = pr.grid_task()
    n = len(pr.MAGNITUDES) * 2 * len(pr.ONSETS)
    assert len(task.train_conditions) == 4 and len(task.test_conditions) == n
    # every grid cell is one test push, none of them at a training onset
    train_onsets = {c.push.onset for c in task.train_conditions}
    assert not train_onsets & {c.push.onset for c in task.test_conditions}
    forces = sorted({abs(c.push.force[0]) for c in task.test_conditions})
    assert forces == list(pr.MAGNITUDES)
    # recovered: no fall up to 2 s after the push begins; a fall after that window does not count
    cond = task.test_conditions[0]
    X = np.zeros((3, task.T, task.dX))
    X[..., 1] = 1.2  # standing height
    p, window = cond.push.onset, int(round(pr.WINDOW_S / task.dt))
    X[1, p + window // 2, 1] = 0.5  # falls within the window
    X[2, min(task.T - 1, p + window + 5), 1] = 0.5  # falls after it
    np.testing.assert_array_equal(pr.recovered(task, X, cond), [True, False, True])


def test_a_page_section_is_replaced_up_to_the_next_heading_of_its_level_or_inserted(tmp_path):
    from _page import replace_section

    page = tmp_path / "page.md"
    page.write_text("# A\n\n## a1\nold\n\n## a2\nkeep\n\n# B\n\n## b1\nkeep b\n")
    replace_section(page, ["## a2", "new a2", ""], "## a2")  # ends at '# B', a higher level
    assert page.read_text() == "# A\n\n## a1\nold\n\n## a2\nnew a2\n\n# B\n\n## b1\nkeep b\n"
    replace_section(page, ["# A", "whole part"], "# A")  # ends at the next '# ', past its '## '
    assert page.read_text() == "# A\nwhole part\n\n# B\n\n## b1\nkeep b\n"
    replace_section(page, ["# Between", "x"], "# Between", before="# B")
    assert page.read_text() == "# A\nwhole part\n\n# Between\nx\n\n# B\n\n## b1\nkeep b\n"
    replace_section(page, ["## last", "y"], "## last", before="# Missing")  # no such line: at the end
    assert page.read_text().endswith("## b1\nkeep b\n\n## last\ny\n")


def test_figure2_walker_table_gives_the_falls_and_the_standing_distance(tmp_path):
    import figure2

    from policysearch import bench

    spec = bench.load_spec(figure2.SPEC)
    stood = _fig2_rows([(40, 4.8), (80, 3.1)], fell=0.25)
    fallen = _fig2_rows([(40, 4.7), (80, float("nan"))], fell=1.0)
    for rows in (stood, fallen):
        rows[0]["metric"] = rows[0]["policy/train_metric"]  # the demonstration's sampled distance
        rows[-1]["extra/fell"] = "0.5"
    results_ = [{"key": ("walker", "rwr-net-20", s), "status": "done", "rows": rows}
                for s, rows in zip(spec.seeds, (stood, fallen, fallen))]
    table = "\n".join(figure2.walker_table(spec, results_))
    assert "| rwr-net-20 | 3 of 3 | 25%, 100%, 100% | 3.10, all fell, all fell | 50%, 50%, 50% |" in table
    assert "walks 4.70 m (median over the runs)" in table
    assert figure2.walker_falls_figure(spec, results_, tmp_path / "falls.png") and (tmp_path / "falls.png").exists()
    assert figure2.walker_table(spec, []) == [] and not figure2.walker_falls_figure(spec, [], tmp_path / "none.png")


def test_into_updates_one_task_s_section_and_recounts_the_page(tmp_path):
    """--into: the walker's section replaced, the other tasks' rows kept, the count and the
    walker's claim recomputed from the page's rows; the peg claim is left as it was."""
    from rich.console import Console

    row = "| {a} | {w} | 1, 1, 1 | 1 | 1 | {m} |"
    page = tmp_path / "results.md"
    page.write_text("\n".join([
        "# Results", "", "**Targets met: 1 of 3 lines; 1 of 2 targets by at least one of the algorithms.** Rest.", "",
        "## peg2d (20 iterations)", "", "| algorithm | target | per seed | median | worst | met |", "|---|---|---|---:|---:|---|",
        row.format(a="mdgps", w="slots", m="**met**"), row.format(a="gps", w="slots", m="missed"), "",
        "## walker (10 iterations)", "", "old text", row.format(a="gps", w="standing", m="missed"), "",
        "## Paper 3, section 5.2, claim by claim", "", "| claim | measured here | status |", "|---|---|---|",
        "| Insertion: the network finds the training and the test slots from joint angles and velocities alone "
        "(2D and 3D) | x | kept as it was |",
        "| Walker: only GPS learns walking policies that succeed consistently (5 samples per iteration, GMM prior) "
        "| walker target lines above | does not hold yet (targets missed) |", "",
        "# Paper 3, Figure 1", "", "untouched", ""]))
    section = ["## walker (20 iterations)", "", row.format(a="gps", w="standing", m="**met**"),
               row.format(a="gps", w="farther", m="**met**"), row.format(a="mdgps", w="standing", m="missed"), ""]
    results.update_page(page, {"walker": section}, {}, Console(quiet=True))
    text = page.read_text()
    assert "old text" not in text and "## walker (20 iterations)" in text and "untouched" in text
    assert "**Targets met: 3 of 5 lines; 3 of 3 targets by at least one of the algorithms.** Rest." in text
    assert ("| walker and walker-fast target lines above | cost at 1 m/s: **holds** (gps: every target line met); "
            "at 1.2 m/s (walker-fast): not run |") in text
    assert "| x | kept as it was |" in text
    assert [t for t, *_ in results.page_targets(text)] == ["peg2d"] * 2 + ["walker"] * 3


def test_every_walker_section_plots_the_share_standing_and_the_others_their_metric():
    row = {"policy/train_fell": "0.5", "policy/train_metric": "nan", "policy/test_fell": "0", "policy/test_metric": "4.8"}
    assert results.plotted("walker", row, "train") == 0.5 and results.plotted("walker-fast", row, "test") == 1.0
    assert results.plotted("swimmer-10s", row, "test") == 4.8


def test_a_value_near_its_bound_is_shown_with_the_digits_that_tell_them_apart():
    """3 significant digits, more where the rounding would read as the bound itself."""
    far = "distance / the demonstration's: > 1"
    assert results.shown(0.9832, far) == "0.983" and results.shown(1.0046, far) == "1.005"
    assert results.shown(1.0, far) == "1" and results.shown(0.9996, far) == "0.9996"
    grows = "mean of the last 5 / iteration 1's: > 1.02"
    assert results.shown(1.0213, grows) == "1.021" and results.shown(1.0288, grows) == "1.03"
    assert results.shown(3, "slots (of 4): >= 3") == "3" and results.shown(0.1, "fell: <= 0.1") == "0.1"
    assert results.target_row("lqr", grows, [1.0213, 1.0288, 1.0124], False) == \
        f"| lqr | {grows} | 1.021, 1.03, 1.01 | 1.021 | 1.01 | missed |"


def test_the_worst_seed_is_the_lowest_under_a_lower_bound_and_the_highest_under_an_upper_one():
    assert results.worst_of("distance / the demonstration's (iteration 1): > 1", [0, 1.03, 0.99]) == 0
    assert results.worst_of("slots inserted (of 4) in each of the last 5 iterations: >= 3", [4, 2, 3]) == 2
    assert results.worst_of("train: worst condition's final distance / its initial distance: < 0.10",
                            [0.08, 0.2, 0.05]) == 0.2


def test_one_counting_rule_for_the_headline_and_the_claims():
    """`tally`, used by --write and --into alike: a line per row, a target met when either
    algorithm meets it, an algorithm holding a task only when all its lines there are met."""
    rows = [("peg2d", "gps", "train", False), ("peg2d", "mdgps", "train", True),
            ("peg2d", "mdgps", "test", False), ("walker", "gps", "standing", True)]
    count, task_met = results.tally(rows)
    assert count == "**Targets met: 2 of 4 lines; 2 of 3 targets by at least one of the algorithms.**"
    assert task_met == {"peg2d": {"gps": False, "mdgps": False}, "walker": {"gps": True}}


def test_the_gps_known_walker_text_counts_standing_rollouts_per_seed():
    import gps_known_walker

    def row(i, train_fell, test_fell, fell):
        return {"iteration": str(i), "policy/train_fell": str(train_fell), "policy/test_fell": str(test_fell),
                "extra/fell": str(fell)}

    assert gps_known_walker.standing(row(1, 0.5, 0.0, 0.0)) == 3  # 1 of 2 training and 2 of 2 test conditions
    runs_rows = {"gps": [[row(1, 1, 1, 0.0), row(2, 0.5, 1, 0.1)], [row(1, 1, 1, 0.0), row(2, 1, 1, 0.0)]],
                 "mdgps": [[row(1, 1, 1, 0.0), row(2, 1, 1, 1.0)]] * 2}
    text = gps_known_walker.per_seed_text(runs_rows, [0, 1])
    assert "`gps` 1, 0 of 4 (at most 1 in any iteration; first standing at iteration 2, never)" in text
    assert "falling on at most 10%" in text
    assert "`mdgps` 0, 0 of 4 (none in any iteration), its controllers falling on at most 100%" in text
