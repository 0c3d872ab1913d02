import dataclasses
import json
import sys
from pathlib import Path

import pytest

from torchrl_mlirl.config import run_config
from torchrl_mlirl.results import aggregate, compare_at_step, load_summaries, results_markdown, setting_diff

ROOT = Path(__file__).resolve().parents[1]


def run(task, method, seed, final, best, demos=5):
    return {"task": task, "dataset": "medium-expert", "method": method, "num_demos": demos, "seed": seed,
            "final_return": final, "best_return": best, "demonstrator_return": 1000.0,
            "percent_of_demonstrator": final / 10, "d4rl_normalized": final / 11, "reward_pearson": None,
            "last_k_mean": final - 100, "setting_diff": [],  # a run of its cell's current setting (is_current)
            **({"sac_updates": 0, "gradient_steps": 3000} if method == "bc" else {"sac_updates": 100_000})}


def test_aggregate_means_over_seeds():
    rows = aggregate([run("hopper", "mlirl", 0, 800, 900), run("hopper", "mlirl", 1, 600, 950),
                      run("hopper", "bc", 0, 300, 400, demos=1)])
    by = {(r["method"], r["num_demos"]): r for r in rows}
    m = by[("mlirl", 5)]
    assert m["num_seeds"] == 2 and m["seeds"] == [0, 1]
    assert m["final_mean"] == pytest.approx(700) and m["final_std"] == pytest.approx(100)
    assert m["percent_mean"] == pytest.approx(70) and m["best_percent_mean"] == pytest.approx(92.5)
    assert m["last3_percent_mean"] == pytest.approx(60)
    assert by[("bc", 1)]["pearson_mean"] is None
    assert m["reward_from"] == []
    transfer = {**run("hopper", "transfer", 0, 900, 950), "dataset": "medium",
                "config": {"reward_path": "/runs/hopper-medium-expert-mlirl-d5-s0/checkpoint.pt"}}
    (row,) = aggregate([transfer])
    assert row["reward_from"] == ["hopper-medium-expert-mlirl-d5-s0"]
    assert "| hopper | medium | 5 | – | – | – | `hopper-medium-expert-mlirl-d5-s0` |" in results_markdown([row], "cmd")


def test_paper_table_shows_a_demos_only_method_of_another_dataset_marked():
    """BC reads the demos alone, so the task's BC runs on one dataset fill the other datasets' cells, marked †; a
    method that reads the dataset (ML-IRL) is never borrowed, nor a run of another budget."""
    from torchrl_mlirl.results import PAPER_COLUMNS, paper_table

    budget = run_config("bc", "hopper", "medium-expert").num_steps
    bc = [{**run("hopper", "bc", s, 900, 950), "gradient_steps": budget, "l10_percent_of_demonstrator": 90.0 + s}
          for s in (0, 1)]
    ml = [{**run("hopper", "mlirl", 0, 800, 900), "dataset": d, "l10_percent_of_demonstrator": 70.0}
          for d in ("medium", "medium-expert")]
    mlirl_only = {**ml[0], "dataset": "medium-replay"}
    lines = paper_table(aggregate([*bc, *ml, mlirl_only]), 5)
    row = {line.split(" | ")[1]: line.split(" | ") for line in lines if line.startswith("| hopper")}
    bc_col = 3 + [m for m, _ in PAPER_COLUMNS].index("bc")  # after task, dataset and the paper's ML-IRL figure
    assert row["medium-expert"][bc_col] == "90.5 ± 0.5 (2) [80]"  # its own runs
    assert row["medium"][bc_col] == "90.5 ± 0.5 (2) [80] † medium-expert"  # the same runs, marked
    assert row["medium-replay"][bc_col].endswith("† medium-expert")
    assert "†" not in row["medium"][3]  # ML-IRL's column: only its own run
    assert any(line.startswith("† BC and ValueDICE (demos)") for line in lines)
    # BC runs of another budget than the cell's are not the same computation: not borrowed
    short = aggregate([{**b, "gradient_steps": budget // 2} for b in bc] + ml)
    row = {line.split(" | ")[1]: line.split(" | ") for line in paper_table(short, 5) if line.startswith("| hopper")}
    assert row["medium"][bc_col] == "–"


def test_world_model_fits_are_reported():
    """RESULTS.md says whether a group's seeds shared one world-model fit (``model_seed``) or had one each."""
    def with_cfg(method, seed, **cfg):
        return {**run("hopper", method, seed, 800, 900), "config": {"seed": seed, **cfg}}

    shared = [with_cfg("mlirl", s, num_members=7, model_seed=0) for s in (0, 1, 2)]
    own = [with_cfg("oracle", s, num_members=7, model_seed=None) for s in (0, 1)]
    rows = {r["method"]: r for r in aggregate([*shared, *own, with_cfg("bc", 0)])}
    assert (rows["mlirl"]["model_fits"], rows["oracle"]["model_fits"], rows["bc"]["model_fits"]) == ([0], [0, 1], [])
    md = results_markdown(list(rows.values()), "cmd")
    lines = {m: next(x for x in md.splitlines() if x.startswith(f"| hopper | medium-expert | {m} |")) for m in rows}
    assert lines["mlirl"].endswith("| 1, shared (model_seed 0) |")
    assert lines["oracle"].endswith("| 2, one per seed |") and lines["bc"].endswith("| – |")
    # seeds that share model_seed 0 but trained in different world models (a dataset rebuilt in between)
    rebuilt = [{**r, "world_model": {"fingerprint": fp}} for r, fp in zip(shared, ("aaa", "bbb", "aaa"))]
    (row,) = aggregate(rebuilt)
    assert row["model_fingerprints"] == ["aaa", "bbb"]
    flagged = "| 1, shared (model_seed 0); but 2 different fits recorded (aaa, bbb) |"
    assert results_markdown([row], "cmd").count(flagged) == 1
    (row,) = aggregate(rebuilt[::2])  # one fingerprint for one fit seed: nothing to flag
    assert "different fits" not in results_markdown([row], "cmd")


def test_script_writes_table_and_charts(tmp_path):
    sys.path.insert(0, str(ROOT / "scripts"))
    import aggregate_results

    res = tmp_path / "results"
    res.mkdir()
    scored = {**run("hopper", "mlirl", 0, 800, 900), "l10_percent_of_demonstrator": 75.0, "l10_within_std": 50.0,
              "reward_pearson": 0.6, "reward_spearman_expert": 0.5, "reward_spearman_dataset": 0.25,
              "curve": [{"sac_updates": 100_000, "percent_of_demonstrator": 80.0, "reward_pearson_dataset": 0.4}]}
    def config(method, task, seed, **over):  # a run's recorded config: its cell's current one, or not
        return {"config": {**json.loads(json.dumps(dataclasses.asdict(run_config(method, task, "medium-expert",
                                                                                  seed)))), **over}}

    scored.update(config("mlirl", "hopper", 0))
    earlier = {**run("hopper", "mlirl", 1, 100, 100), **config("mlirl", "hopper", 1, lr=1.0), "setting_diff": ["x"]}
    for i, r in enumerate([scored, {**run("walker2d", "bc", 0, 300, 400), **config("bc", "walker2d", 0)}, earlier]):
        (res / f"r{i}.json").write_text(json.dumps(r))
    (res / "quickstart.json").write_text(json.dumps({"task": "InvertedPendulum-v5"}))  # not a run summary
    (res / "r0.eval.json").write_text(json.dumps({"task": "hopper", "return_mean": 650.0, "num_episodes": 20}))
    assert len(load_summaries(res)) == 3
    also = tmp_path / "ablations" / "group" / "row"  # elsewhere: a current run counts, an earlier-setting one not
    also.mkdir(parents=True)
    (also / "s2.json").write_text(json.dumps({**run("hopper", "mlirl", 2, 700, 800), "l10_percent_of_demonstrator": 85.0,
                                              **config("mlirl", "hopper", 2)}))
    (also / "s3.json").write_text(json.dumps({**run("hopper", "mlirl", 3, 0, 0), **config("mlirl", "hopper", 3, lr=2.0)}))
    assert aggregate_results.main(["--results", str(res), "--out", str(tmp_path / "RESULTS.md"),
                                   "--also", str(tmp_path / "ablations")]) == 0
    md = (tmp_path / "RESULTS.md").read_text()
    # L10 (the headline) with the seeds that have it, and the within-run std (50 of a 1000 demonstrator: 5%)
    assert ("| hopper | medium-expert | mlirl | 5 | current | 2 (0, 2) | 100,000 | 80.0 ± 5.0 (0, 2) | 95 | 5.0 | "
            "750.0 ± 50.0 | 75.0 ± 5.0 | 65.0 | 85.0 | 65.0 (20 ep.) |") in md
    assert ("| walker2d | medium-expert | bc | 5 | current | 1 (0) | 3,000 | – | 43 | – | 300.0 ± 0.0 | 30.0 ± 0.0 | "
            "20.0 | 40.0 | – |") in md
    # the run of another setting: its own group, with the field it differs in (a file's setting_diff is not read)
    assert "| hopper | medium-expert | mlirl | 5 | earlier: lr | 1 (1) | 100,000 |" in md
    assert "earlier: lr | 1 (3)" not in md and "(1, 3)" not in md
    # the paper's layout: one line per cell, ML-IRL's L10 with its seed count and the paper's figure, BC without
    # an L10 score ('–'), the paper's ML-IRL figure of a cell that has no run of it
    assert "## The paper's table, 5 demos" in md
    assert "| hopper | medium-expert | 95 | **80.0 ± 5.0** (2) [95] | – | – | – | – | – | – | " in md
    assert "| walker2d | medium-expert | 78 | – | – | – | – | – | – | – | – | – | – |" in md
    # reward recovery: the runs that have correlations (BC has none); a field the summary lacks is read from its
    # final evaluation
    recovery = md.split("## Reward recovery")[1]
    assert "| hopper | medium-expert | mlirl | 5 | 0, 2 | 0.60 ± 0.00 | 0.50 ± 0.00 | 0.40 ± 0.00 | 0.25 ± 0.00 |" in recovery
    assert "| bc |" not in recovery
    plots = tmp_path / "plots"  # beside RESULTS.md
    assert (plots / "bars_hopper.png").exists() and (plots / "bars_walker2d.png").exists()
    assert (plots / "curves_hopper-medium-expert-d5.png").exists()  # learning curves, a band over seeds


def test_runs_are_compared_at_the_shorter_budget():
    def with_curve(method, demos, seed, curve):
        r = run("hopper", method, seed, curve[-1][1] * 10, 1000, demos=demos)
        r["sac_updates"] = curve[-1][0]
        r["curve"] = [{"sac_updates": k, "percent_of_demonstrator": v} for k, v in curve]
        return r

    five = [with_curve("mlirl", 5, 0, [(25_000, 10.0), (50_000, 80.0), (100_000, 20.0)]),
            with_curve("mlirl", 5, 1, [(25_000, 30.0), (50_000, 60.0), (100_000, 0.0)])]
    one = [with_curve("mlirl", 1, 0, [(25_000, 5.0), (50_000, 45.0)])]
    bc = [with_curve("bc", 5, 0, [(20_000, 50.0), (40_000, 30.0)])]  # one demo count: no "fewer demos" row
    by_demos = compare_at_step(five + one + bc, by="num_demos")
    assert [(r["method"], r["num_demos"], r["steps"], r["seeds"]) for r in by_demos] == [
        ("mlirl", 5, 50_000, [0, 1]), ("mlirl", 1, 50_000, [0])]
    assert by_demos[0]["last"] == pytest.approx(70.0)  # the 5-demo runs at 50k, not at their end (10.0)
    assert by_demos[0]["last3"] == pytest.approx(45.0) and by_demos[1]["last3"] == pytest.approx(25.0)
    by_method = compare_at_step(five + one + bc, by="method")  # 5 demos: bc and mlirl at bc's 40k
    assert [(r["method"], r["steps"], r["last"]) for r in by_method] == [("bc", 40_000, 30.0), ("mlirl", 40_000, 20.0)]
    md = results_markdown(aggregate(five + one + bc), "cmd", by_method, by_demos)
    assert "| hopper | medium-expert | mlirl | 50,000 | 5 | 0, 1 | 70.0 | 45.0 |" in md.split("## Fewer demos")[1]
    assert "| hopper | medium-expert | 5 | 40,000 | bc | 0 | 30.0 | 40.0 |" in md.split("## Equal gradient steps")[1]


def test_ablation_table_reads_each_rows_seeds(tmp_path):
    sys.path.insert(0, str(ROOT / "benchmarks" / "stability"))
    import ablations

    group = {"about": "a test", "cell": ["--tasks", "hopper"], "seeds": [0, 1], "set": ["num_iters=50"],
             "rows": [{"name": "base", "change": "none", "set": []}, {"name": "h5", "change": "h 5", "set": ["horizon=5"]}]}
    for seed, l10, within in ((0, 40.0, 100.0), (1, 60.0, 300.0)):
        folder = tmp_path / "g" / "base"
        folder.mkdir(parents=True, exist_ok=True)
        (folder / f"s{seed}.json").write_text(json.dumps({
            "seed": seed, "l10_return": 10 * l10, "l10_percent_of_demonstrator": l10, "l10_within_std": within,
            "demonstrator_return": 1000.0, "budget": {"sac_updates": 50_000}, "wall_clock_s": 100.0 + seed,
            **({"model_selected_percent_of_demonstrator": 55.0, "model_return_spearman": 0.5} if seed else {})}))
    rows, md = ablations.table({"g": group}, "runs", "experts", results=tmp_path)
    base, h5 = rows
    assert base["l10_percent"] == {0: 40.0, 1: 60.0} and base["l10_percent_mean"] == pytest.approx(50.0)
    assert base["l10_percent_std"] == pytest.approx(10.0) and base["within_run_std_percent"] == pytest.approx(20.0)
    assert "| base | none | 0, 1 | 50,000 | s0: 40.0, s1: 60.0 | 50.0 ± 10.0 | 20.0 | s1: 55.0 (+0.50) | 100, 101 |" in md
    assert h5["seeds"] == [] and "| h5 | h 5 | – |" in md  # not run yet
    assert "--set num_iters=50 horizon=5" in h5["command"]


def test_every_ablation_rows_committed_results_are_what_its_command_runs():
    """STABILITY.md's commands reproduce its rows: a per-task config that adopts a setting (walker2d's
    ``actor_ema``) changes what an earlier row's command runs, unless the group pins the value its rows ran with."""
    sys.path.insert(0, str(ROOT / "benchmarks" / "stability"))
    import ablations

    groups = json.loads((ROOT / "benchmarks" / "stability" / "ablations.json").read_text())
    assert ablations.check(groups, {n: g["rows"] for n, g in groups.items()}, "runs/stability", "experts") == []
    unpinned = {**groups["walker2d-mlirl"], "set": [x for x in groups["walker2d-mlirl"]["set"] if x != "actor_ema=null"]}
    stale = ablations.check({"walker2d-mlirl": unpinned}, {"walker2d-mlirl": unpinned["rows"][:1]}, "runs", "experts")
    assert len(stale) == 1 and "actor_ema: None there, 0.005 asked" in stale[0]


def test_ablation_run_takes_a_subset_of_a_groups_seeds(tmp_path):
    sys.path.insert(0, str(ROOT / "benchmarks" / "stability"))
    import ablations

    group = {"about": "a test", "cell": ["--tasks", "hopper"], "seeds": [0, 1, 2], "set": [], "rows": []}
    row = {"name": "base", "change": "none", "set": []}
    args = ablations.row_args(group, row, "g", "runs", "experts", seeds=[2])
    assert args[args.index("--seeds") + 1:args.index("--experts")] == ["2"]
    args = ablations.row_args(group, row, "g", "runs", "experts")
    assert args[args.index("--seeds") + 1:args.index("--experts")] == ["0", "1", "2"]
    spec = tmp_path / "spec.json"
    spec.write_text(json.dumps({"g": group}))
    with pytest.raises(SystemExit, match=r"--seeds \[5\] are not seeds of group 'g'"):
        ablations.main(["--spec", str(spec), "--run", "--seeds", "0", "5", "--out", str(tmp_path / "o")])


def test_ablation_fit_caches_the_world_model_each_kind_of_method_reads():
    """``--fit`` pre-fits with the group's method: the oracle's ensemble (it predicts the reward) for an oracle
    group, the dynamics-only one for ML-IRL / CLARE, nothing for the model-free baselines."""
    sys.path.insert(0, str(ROOT / "benchmarks" / "stability"))
    import ablations

    row = {"name": "r", "change": "", "set": ["horizon=5"]}
    group = {"cell": ["--tasks", "hopper", "walker2d", "--datasets", "medium-expert", "--methods", "mlirl", "clare",
                      "oracle", "bc", "--demos", "5"], "seeds": [0], "set": ["num_members=7"], "rows": [row]}
    cmds = ablations.fit_args(group, row, threads=2)
    assert [(c[1], c[5]) for c in cmds] == [("hopper", "mlirl"), ("hopper", "oracle"), ("walker2d", "mlirl"),
                                            ("walker2d", "oracle")]
    assert cmds[0] == ["--task", "hopper", "--dataset-type", "medium-expert", "--method", "mlirl", "--fit-only",
                       "--threads", "2", "--set", "num_members=7", "horizon=5"]
    assert ablations.fit_args({**group, "cell": ["--tasks", "hopper", "--datasets", "medium", "--methods", "bc"]},
                              row, 2) == []


def test_setting_diff_names_what_a_run_ran_otherwise():
    """A run is of its cell's current setting when its config equals ``run_config`` of its method on the committed
    per-task config; the seed, evaluation cadence, threads and compilation aside, and the fields its method does
    not read (the oracle's r_θ settings); a field the run predates counts as its default."""
    def summary(method, **over):
        cfg = json.loads(json.dumps(dataclasses.asdict(run_config(method, "hopper", "medium-expert", 1))))
        return {"task": "hopper", "dataset": "medium-expert", "method": method, "seed": 1, "config": {**cfg, **over}}

    assert setting_diff(summary("mlirl")) == []
    assert setting_diff(summary("mlirl", seed=7, eval_every=3, sac_compile="aot_eager", num_threads=1)) == []
    assert setting_diff(summary("mlirl", reward_lr=0.5)) == ["reward_lr: 0.5 there, 0.0001 now"]
    assert setting_diff(summary("oracle", reward_lr=0.5, reward_estimator="mean")) == []  # the oracle learns no r_θ
    assert setting_diff(summary("oracle", horizon=1)) == [f"horizon: 1 there, {run_config('oracle', 'hopper', 'medium-expert').horizon} now"]
    old = summary("mlirl")
    del old["config"]["lr_schedule"]  # a run from before the field: it ran the default
    assert setting_diff(old) == []
    assert setting_diff({**old, "config": None}) is None
    assert setting_diff(summary("bc", num_steps=1)) == [
        f"num_steps: 1 there, {run_config('bc', 'hopper', 'medium-expert').num_steps} now"]


def test_retire_files_away_the_runs_a_change_retired(tmp_path):
    """``aggregate_results.py --retire NAME`` moves the results folder's runs of an earlier setting (with their curve
    and re-scoring) to ``earlier/NAME/``, copies the ablation runs that differ from today's setting only in the
    adopted fields, leaves everything else, refuses to overwrite, and the table then lists the copies as the
    earlier setting. A chart no current run draws any more is deleted."""
    sys.path.insert(0, str(ROOT / "scripts"))
    import aggregate_results

    def summary(method, seed, **over):
        cfg = json.loads(json.dumps(dataclasses.asdict(run_config(method, "hopper", "medium-expert", seed))))
        return json.dumps({**run("hopper", method, seed, 800, 900), "setting_diff": None, "config": {**cfg, **over}})

    res, also = tmp_path / "results", tmp_path / "ablations"
    for folder in (res, also / "g" / "headline", also / "g" / "other", tmp_path / "plots"):
        folder.mkdir(parents=True)
    (res / "bc-now.json").write_text(summary("bc", 0))
    (res / "bc-old.json").write_text(summary("bc", 1, num_steps=7))
    (res / "bc-old.png").write_bytes(b"png")
    (res / "bc-old.eval.json").write_text(json.dumps({"return_mean": 1.0, "num_episodes": 20}))
    (res / "no-config.json").write_text(json.dumps(run("hopper", "bc", 2, 800, 900)))  # not comparable: stays
    (also / "g" / "headline" / "ml.json").write_text(summary("mlirl", 0, num_iters=3))
    (also / "g" / "other" / "ml2.json").write_text(summary("mlirl", 1, num_iters=3, reward_lr=0.5))
    (also / "g" / "other" / "ml3.json").write_text(summary("mlirl", 2))
    stale = tmp_path / "plots" / "curves_walker2d-medium-d5.png"
    stale.write_bytes(b"old chart")
    args = ["--results", str(res), "--out", str(tmp_path / "RESULTS.md"), "--also", str(also)]

    assert aggregate_results.main([*args, "--retire", "n", "--retire-fields", "num_iters", "--dry-run"]) == 0
    assert (res / "bc-old.json").exists() and not (res / "earlier").exists() and stale.exists()  # listed only
    assert aggregate_results.main([*args, "--retire", "n", "--retire-fields", "num_iters"]) == 0
    earlier = res / "earlier" / "n"
    assert sorted(f.name for f in earlier.iterdir()) == ["bc-old.eval.json", "bc-old.json", "bc-old.png", "ml.json"]
    assert sorted(f.name for f in res.iterdir()) == ["bc-now.json", "earlier", "no-config.json"]
    assert (also / "g" / "headline" / "ml.json").exists()  # copied: its ablation row stays whole
    md = (tmp_path / "RESULTS.md").read_text()
    assert "| hopper | medium-expert | mlirl | 5 | earlier: num_iters | 1 (0) |" in md
    assert "| hopper | medium-expert | bc | 5 | earlier: num_steps | 1 (1) |" in md
    assert not stale.exists() and (tmp_path / "plots" / "bars_hopper.png").exists()
    # again: nothing left to move, the copies already there are the same bytes
    assert aggregate_results.main([*args, "--retire", "n", "--retire-fields", "num_iters"]) == 0
    # a file of that name already filed with other contents: refused, nothing moved
    (res / "ml.json").write_text(summary("mlirl", 1, num_iters=4))
    (res / "bc-old.json").write_text(summary("bc", 1, num_steps=8))
    with pytest.raises(SystemExit):
        aggregate_results.main([*args, "--retire", "n"])
    assert (res / "ml.json").exists() and json.loads((earlier / "bc-old.json").read_text())["config"]["num_steps"] == 7
    with pytest.raises(SystemExit):
        aggregate_results.main([*args, "--retire-fields", "num_iters"])  # without --retire: an error
