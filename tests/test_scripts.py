import argparse
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))

TINY = ["num_members=3", "num_elites=2", "model_hidden=[32,32]", "model_max_epochs=2", "horizon=3",
        "rollout_batch=32", "sac_updates_per_iter=4", "batch_size=32", "num_iters=2", "eval_every=1",
        "eval_episodes=1", "reward_horizon=20", "reward_rollouts_per_demo=1", "num_cells=[32,32]",
        "reward_hidden=[32,32]"]


def test_train_mlirl_on_local_data_caches_world_model(hopper_random, tmp_path, capsys):
    import train_mlirl

    from torchrl_mlirl.data import ExpertDemos
    from torchrl_mlirl.data.build import write_dataset

    write_dataset(hopper_random[:3000], tmp_path / "data" / "hopper" / "medium-expert", {"task": "hopper"})
    ExpertDemos.from_transitions(hopper_random[3000:], num_trajectories=4).save(tmp_path / "demos.pt")
    args = ["--task", "hopper", "--dataset", str(tmp_path / "data" / "hopper" / "medium-expert"), "--demos",
            str(tmp_path / "demos.pt"), "--num-demos", "3", "--workdir", str(tmp_path / "run"), "--results-dir",
            str(tmp_path / "results"), "--set", *TINY]
    assert train_mlirl.main(args) == 0
    out = capsys.readouterr().out
    assert "final return" in out and "saved to" in out
    summary = json.loads((tmp_path / "results" / "hopper-medium-expert-mlirl-d3-s0.json").read_text())
    assert summary["num_demos"] == 3 and summary["sac_updates"] == 8
    assert (tmp_path / "results" / "hopper-medium-expert-mlirl-d3-s0.png").stat().st_size > 1000
    assert list((tmp_path / "data" / "hopper" / "world_models").glob("*.pt"))
    # a second run (another seed's workdir) reuses the cached world model
    assert train_mlirl.main(args[:-len(TINY) - 1] + ["--workdir", str(tmp_path / "run2"), "--set", *TINY]) == 0
    assert "reusing" in capsys.readouterr().out
    # a higher epoch cap continues the cached fit (its per-epoch state is keyed without the stopping rule)
    from torchrl_mlirl.checkpoint import safe_load

    (fit_state,) = (tmp_path / "data" / "hopper" / "world_models").glob("*.fit.pt")
    first = safe_load(fit_state)["history"]
    assert len(first) == 2
    more = [*TINY, "model_max_epochs=3"]  # the later value wins
    assert train_mlirl.main(args[:-len(TINY) - 1] + ["--workdir", str(tmp_path / "run3"), "--set", *more]) == 0
    assert "reusing" not in capsys.readouterr().out
    assert len(list((tmp_path / "data" / "hopper" / "world_models").glob("*.fit.pt"))) == 1
    assert safe_load(fit_state)["history"][:2] == first and len(safe_load(fit_state)["history"]) == 3


def test_train_mlirl_refuses_a_changed_resume_before_fitting(hopper_random, tmp_path, monkeypatch):
    import train_mlirl

    import torchrl_mlirl.run

    from torchrl_mlirl.data import ExpertDemos
    from torchrl_mlirl.data.build import write_dataset

    write_dataset(hopper_random[:3000], tmp_path / "data" / "hopper" / "medium-expert", {"task": "hopper"})
    ExpertDemos.from_transitions(hopper_random[3000:], num_trajectories=2).save(tmp_path / "demos.pt")
    args = ["--task", "hopper", "--dataset", str(tmp_path / "data" / "hopper" / "medium-expert"), "--demos",
            str(tmp_path / "demos.pt"), "--num-demos", "1", "--workdir", str(tmp_path / "run"), "--results-dir",
            str(tmp_path / "results"), "--set", *TINY]
    assert train_mlirl.main(args) == 0

    def no_fit(*args, **kwargs):
        raise AssertionError("the world model was prepared before the resume check")

    monkeypatch.setattr(torchrl_mlirl.run, "get_world_model", no_fit)
    with pytest.raises(ValueError, match=r"other settings \(model_max_epochs: 2 there, 3 now\)"):
        train_mlirl.main([*args, "model_max_epochs=3"])


def test_train_mlirl_needs_demos(hopper_random, tmp_path):
    import train_mlirl

    from torchrl_mlirl.data.build import write_dataset

    write_dataset(hopper_random[:500], tmp_path / "d", {"task": "hopper"})
    with pytest.raises(SystemExit, match="--experts"):
        train_mlirl.main(["--task", "hopper", "--dataset", str(tmp_path / "d")])


def test_readme_example_runs():
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    res = subprocess.run([sys.executable, str(ROOT / "scripts" / "example_compose.py")], capture_output=True,
                         text=True, timeout=600, cwd=ROOT, env=env)
    assert res.returncode == 0, res.stderr[-2000:]
    assert "model rollout (256, 5)" in res.stdout and "mean penalty" in res.stdout


def test_quickstart_end_to_end_tiny(tmp_path):
    from torchrl_mlirl.quickstart import run_quickstart

    tiny = {"model_max_epochs": 1, "model_hidden": [32, 32], "num_iters": 1, "sac_updates_per_iter": 5,
            "rollout_batch": 50, "horizon": 5, "eval_every": 1, "eval_episodes": 1, "reward_rollouts_per_demo": 1}
    out = run_quickstart(tmp_path, overrides=tiny)
    assert out["demonstrator_return"] == 1000.0  # the controller balances for the whole episode
    assert out["random_return"] < 100
    assert out["sac_updates"] == 5 and out["learned_return"] is not None
    assert {"l10_return", "l10_percent_of_demonstrator", "l10_window"} <= out.keys()  # the run's score (None here:
    # one iteration is no full window)
    on_disk = json.loads((tmp_path / "quickstart.json").read_text())
    assert on_disk["task"] == "InvertedPendulum-v5"
    assert on_disk["budget"] == {"iterations": 1, "sac_updates": 5} and on_disk["curve"][-1]["num_episodes"] == 1
    from torchrl_mlirl.checkpoint import git_commit

    assert on_disk["git_commit"] == git_commit()
    assert (tmp_path / "curve.png").exists() and (tmp_path / "world_model.pt").exists()


def test_throughput_script_writes_json_and_table(tmp_path):
    sys.path.insert(0, str(ROOT / "benchmarks" / "throughput"))
    import throughput

    assert throughput.main(["--threads", "1", "--repeats", "1", "--steps", "1", "--trainer-updates", "3",
                            "--rollout-starts", "64", "--reward-horizon", "20", "--memory-dataset", "1000",
                            "--memory-rollout-batch", "100",
                            "--out", str(tmp_path / "tp")]) == 0
    res = json.loads((tmp_path / "tp.json").read_text())
    assert {(r["task"], r["batch"]) for r in res["sac"]} == {(t, n) for t in ("hopper", "halfcheetah") for n in (256, 512)}
    assert "| hopper | 512 |" in (tmp_path / "tp.md").read_text()
    assert all(r["ours"]["updates_per_s"] > 0 and r["limit_updates_per_s"] > 0 for r in res["sac"])
    assert "| hopper |" in (tmp_path / "tp.md").read_text() and "| 7 × 256 |" in (tmp_path / "tp.md").read_text()
    assert all(r["ours"]["samples_per_s"] > 0 for r in res["ensemble"])
    assert all(r[k]["gemm_ms"] > 0 for r in res["ensemble"] for k in ("ours", "loop"))  # the profiler saw the GEMMs
    assert res["rollouts"][0]["collector"]["transitions_per_s"] > 0 and res["trainer"]["trainer_updates_per_s"] > 0
    hopper = next(r for r in res["memory"] if r["task"] == "hopper")
    assert hopper["model_capacity"] == 100 * 43 * 5 and hopper["bytes_per_transition"] == 110
    # the analytic FLOP count of one update (3 × 256 hidden layers, batch 256: about 1.2 GFLOP)
    assert 1.0e9 < throughput.sac_update_flops(17, 6) < 1.4e9


def test_device_throughput_script(tmp_path):
    """``benchmarks/throughput/devices.py`` measures every device it is given that exists and says which it could
    not (on a CPU-only machine: cuda)."""
    sys.path.insert(0, str(ROOT / "benchmarks" / "throughput"))
    import devices

    assert devices.main(["--devices", "cpu", "cuda", "--steps", "1", "--updates", "3", "--rollout-batches", "64",
                         "--reward-horizon", "20", "--repeats", "1", "--out", str(tmp_path / "dev")]) == 0
    res = json.loads((tmp_path / "dev.json").read_text())
    cpu = res["devices"]["cpu"]
    for k in ("sac_updates_per_s", "fit_samples_per_s", "fit_samples_per_s_bf16", "rollout_transitions_per_s_64",
              "trainer_updates_per_s"):
        assert cpu[k] > 0
    md = (tmp_path / "dev.md").read_text()
    assert "| sac_updates_per_s |" in md
    if not torch.cuda.is_available():
        assert "no CUDA GPU" in res["devices"]["cuda"]["not_measured"] and "not measured" in md


def test_halfcheetah_flip_diagnostic(tmp_path):
    sys.path.insert(0, str(ROOT / "benchmarks" / "diagnostics"))
    import halfcheetah_flips

    from torchrl_mlirl.checkpoint import atomic_save
    from torchrl_mlirl.modules import make_sac_actor

    def fake_run(name, task, obs_dim, act_dim):  # an untrained actor in a BC-style checkpoint
        actor = make_sac_actor(obs_dim, act_dim, (16,))
        loss_state = {f"actor_network_params.{k}": v for k, v in actor.state_dict().items()}
        atomic_save({"loss": loss_state, "config": {"task": task, "num_cells": [16]}}, tmp_path / name / "checkpoint.pt")
        return tmp_path / name

    run = fake_run("hc", "halfcheetah", 17, 6)
    assert halfcheetah_flips.main(["--run", str(run), "--episodes", "2", "--out", str(tmp_path / "flips")]) == 0
    res = json.loads((tmp_path / "flips.json").read_text())
    assert len(res["episodes"]) == 2 and 0 <= res["flipped_episodes"] <= 2
    assert all(0.0 <= e["flipped_fraction"] <= 1.0 for e in res["episodes"])
    assert "| 1 |" in (tmp_path / "flips.md").read_text()
    with pytest.raises(SystemExit, match="hopper run"):
        halfcheetah_flips.main(["--run", str(fake_run("hop", "hopper", 11, 3)), "--out", str(tmp_path / "x")])


def test_model_exploitation_diagnostic(hopper_random, tmp_path):
    sys.path.insert(0, str(ROOT / "benchmarks" / "diagnostics"))
    import model_exploitation

    from torchrl_mlirl.checkpoint import atomic_save
    from torchrl_mlirl.data.build import write_dataset
    from torchrl_mlirl.modules import FitConfig, GaussianEnsemble, make_reward_model, make_sac_actor

    actor, reward = make_sac_actor(11, 3, (16,)), make_reward_model(11, 3, (16,))
    run = tmp_path / "run"
    atomic_save({"sac_loss": {f"actor_network_params.{k}": v for k, v in actor.state_dict().items()},
                 "reward": reward.state_dict(),
                 "config": {"task": "hopper", "num_cells": [16], "reward_hidden": [16], "penalty": "ensemble_std",
                            "penalty_coef": 1.0, "reward_source": "learned"}}, run / "checkpoint.pt")
    wm = GaussianEnsemble(11, 3, num_members=3, num_elites=2, hidden=(32, 32))
    wm.fit(hopper_random, FitConfig(max_epochs=2, batch_size=256))
    wm.save(tmp_path / "wm.pt")
    write_dataset(hopper_random, tmp_path / "ds", {"task": "hopper"})
    args = ["--run", str(run), "--world-model", str(tmp_path / "wm.pt"), "--episodes", "2", "--window", "5",
            "--dataset", str(tmp_path / "ds"), "--dataset-samples", "500", "--phases", "0", "5", "2000",
            "--out", str(tmp_path / "diag")]
    assert model_exploitation.main(args) == 0
    res = json.loads((tmp_path / "diag.json").read_text())
    for e in res["episodes"]:  # an untrained hopper falls: its failure is the episode's last (terminal) step
        assert e["failure_step"] == e["length"] - 1
        # a span the episode never reaches is left out; the first covers steps 0-4
        assert [ph["steps"] for ph in e["phases"]] == [[0, 5], [5, 2000]][: 1 + (e["length"] > 5)]
        assert e["phases"][0]["uncertainty"] > 0
        assert 0.0 <= e["model_predicts_failure"] <= 1.0 and e["model_mse_mean"] > 0 and e["uncertainty_mean"] > 0
        assert e["reward_learned_before_failure"] is not None
    assert res["dataset"]["samples"] == 500 and -1 <= res["policy_spearman_uncertainty_vs_mse"] <= 1
    md = (tmp_path / "diag.md").read_text()
    assert "| 1 |" in md and "| 0-5 | 5-2000 |" in md
    # the failure predicate: halfcheetah's is a flip (it never terminates), hopper's its termination function
    obs = torch.zeros(3, 17)
    obs[1, 1], obs[2, 1] = 2.0, -1.0
    assert model_exploitation.failure_fn("halfcheetah")(obs).tolist() == [False, True, False]
    hop = torch.zeros(2, 11)
    hop[0, 0] = 1.25  # healthy height; row 1 (height 0) has fallen
    assert model_exploitation.failure_fn("hopper")(hop).tolist() == [False, True]
    wrong = GaussianEnsemble(17, 6, num_members=2, num_elites=1, hidden=(8,))
    wrong.save(tmp_path / "hc_wm.pt")
    with pytest.raises(SystemExit, match="task hopper"):
        model_exploitation.main(["--run", str(run), "--world-model", str(tmp_path / "hc_wm.pt"), "--out", str(tmp_path / "x")])


def test_coverage_diagnostic(hopper_random, tmp_path):
    """The nearest-neighbour distances per span of steps to the dataset, the model buffer and initial-state model
    rollouts, grouped by whether the episode fell; a state in a reference set is at distance 0 from it."""
    sys.path.insert(0, str(ROOT / "benchmarks" / "diagnostics"))
    import coverage

    from torchrl_mlirl.checkpoint import atomic_save
    from torchrl_mlirl.data.build import write_dataset
    from torchrl_mlirl.modules import FitConfig, GaussianEnsemble, make_sac_actor

    actor = make_sac_actor(11, 3, (16,))
    run = tmp_path / "run"
    buffer = hopper_random[:400]["observation"]
    atomic_save({"sac_loss": {f"actor_network_params.{k}": v for k, v in actor.state_dict().items()},
                 "model_buffer": {"observation": buffer}, "model_buffer_len": 400,
                 "config": {"task": "hopper", "num_cells": [16], "method": "oracle"}}, run / "checkpoint.pt")
    wm = GaussianEnsemble(11, 3, num_members=3, num_elites=2, hidden=(32, 32))
    wm.fit(hopper_random, FitConfig(max_epochs=2, batch_size=256))
    wm.save(tmp_path / "wm.pt")
    write_dataset(hopper_random, tmp_path / "ds", {"task": "hopper"})
    args = ["--run", str(run), "--world-model", str(tmp_path / "wm.pt"), "--dataset", str(tmp_path / "ds"),
            "--episodes", "2", "--init-rollouts", "8", "--init-horizon", "20", "--reference-size", "300",
            "--phases", "0", "5", "2000", "--out", str(tmp_path / "cov")]
    assert coverage.main(args) == 0
    res = json.loads((tmp_path / "cov.json").read_text())
    assert res["reference_size"] <= 300 and res["model_buffer_states"] == 400 and len(res["episodes"]) == 2
    for e in res["episodes"]:  # an untrained hopper falls within its first steps
        assert e["fell"] and [s["steps"] for s in e["spans"]][0] == [0, 5]
        assert all(s[k] >= 0 for s in e["spans"] for k in "DMI")
    assert res["fell"][0]["episodes"] == 2 and res["stood"] == []
    assert "| fell (2) |" in (tmp_path / "cov.md").read_text()
    ref = torch.randn(50, 4)
    assert coverage.nearest_distance(ref[:7], ref).abs().max() < 1e-3  # cdist's matmul form leaves ~1e-4
    assert torch.allclose(coverage.nearest_distance(torch.zeros(1, 4), torch.ones(3, 4)), torch.tensor([2.0]))
    with pytest.raises(ValueError, match="non-empty"):
        coverage.nearest_distance(ref, torch.zeros(0, 4))


def test_train_mlirl_oracle_method(hopper_random, tmp_path):
    import train_mlirl

    from torchrl_mlirl.data import ExpertDemos
    from torchrl_mlirl.data.build import write_dataset

    write_dataset(hopper_random[:2000], tmp_path / "hopper" / "medium", {"task": "hopper"})
    ExpertDemos.from_transitions(hopper_random[3000:], num_trajectories=2).save(tmp_path / "demos.pt")
    assert train_mlirl.main(["--task", "hopper", "--dataset-type", "medium", "--dataset",
                             str(tmp_path / "hopper" / "medium"), "--demos", str(tmp_path / "demos.pt"),
                             "--num-demos", "2", "--method", "oracle", "--workdir", str(tmp_path / "run"),
                             "--results-dir", str(tmp_path / "res"), "--set", *TINY]) == 0
    s = json.loads((tmp_path / "res" / "hopper-medium-oracle-d2-s0.json").read_text())
    assert s["method"] == "oracle" and s["uses_true_reward"] is True
    assert list((tmp_path / "hopper" / "world_models").glob("*-rew-*.pt"))
    # the policy re-scored from the checkpoint is the trained one: same env seed as the final evaluation, same return
    assert_rescored_equals_final(tmp_path / "run", s, seed=7_000_000 + s["iterations"])
    # the selected policy (best world-model estimate) re-scored on its evaluation's env seed gives that return
    import evaluate_policy

    from torchrl_mlirl.checkpoint import safe_load

    it = safe_load(tmp_path / "run" / "checkpoint.pt")["state"]["selected"]["iteration"]
    (picked,) = [c for c in s["curve"] if c["iteration"] == it]
    assert evaluate_policy.main([str(tmp_path / "run"), "--episodes", "1", "--seed", str(7_000_000 + it),
                                 "--which", "selected"]) == 0
    ev = json.loads((tmp_path / "run" / f"eval_selected_1ep_s{7_000_000 + it}.json").read_text())
    assert ev["policy"] == "selected" and ev["return_mean"] == pytest.approx(picked["return_mean"], rel=1e-6)


def assert_rescored_equals_final(run, summary, seed):
    import evaluate_policy

    assert evaluate_policy.main([str(run), "--episodes", "1", "--seed", str(seed)]) == 0
    ev = json.loads((run / f"eval_1ep_s{seed}.json").read_text())
    assert ev["return_mean"] == pytest.approx(summary["final_return"], rel=1e-6)
    assert ev["percent_of_demonstrator"] == pytest.approx(summary["percent_of_demonstrator"], rel=1e-6)


def test_train_mlirl_bc_method(hopper_random, tmp_path):
    import train_mlirl

    from torchrl_mlirl.checkpoint import atomic_save
    from torchrl_mlirl.data import ExpertDemos
    from torchrl_mlirl.evaluation import load_actor

    ExpertDemos.from_transitions(hopper_random[3000:], num_trajectories=2).save(tmp_path / "demos.pt")
    args = ["--task", "hopper", "--method", "bc", "--demos", str(tmp_path / "demos.pt"), "--num-demos", "1",
            "--workdir", str(tmp_path / "run"), "--results-dir", str(tmp_path / "res")]
    assert train_mlirl.main([*args, "--set", "num_steps=10", "eval_every=10", "eval_episodes=1",
                             "num_cells=[16,16]"]) == 0
    s = json.loads((tmp_path / "res" / "hopper-medium-expert-bc-d1-s0.json").read_text())
    assert s["method"] == "bc" and s["num_demos"] == 1 and s["gradient_steps"] == 10
    assert_rescored_equals_final(tmp_path / "run", s, seed=7_000_000 + s["gradient_steps"])
    with pytest.raises(ValueError, match="does not match task 'halfcheetah'"):
        load_actor(tmp_path / "run", task="halfcheetah")  # a hopper actor
    atomic_save({"config": {"task": "hopper"}}, tmp_path / "other.pt")
    with pytest.raises(ValueError, match="no loss state"):
        load_actor(tmp_path / "other.pt")
    with pytest.raises(SystemExit, match="BCConfig"):
        train_mlirl.main([*args, "--set", "horizon=3"])


def test_benchmark_grid_runs_skips_and_resumes(hopper_random, tmp_path):
    import benchmark

    from torchrl_mlirl.data import ExpertDemos
    from torchrl_mlirl.data.build import write_dataset

    write_dataset(hopper_random[:2000], tmp_path / "data" / "hopper" / "medium-expert", {"task": "hopper"})
    ExpertDemos.from_transitions(hopper_random[3000:], num_trajectories=2).save(tmp_path / "demos.pt")
    args = ["--tasks", "hopper", "--methods", "mlirl", "bc", "--demos", "1", "--seeds", "0", "1",
            "--demos-file", str(tmp_path / "demos.pt"), "--dataset-root", str(tmp_path / "data"),
            "--runs-dir", str(tmp_path / "runs"), "--results-dir", str(tmp_path / "results"),
            "--results-md", str(tmp_path / "RESULTS.md"), "--workers", "2", "--set", *TINY,
            "--bc-set", "num_steps=5", "eval_every=5", "eval_episodes=1", "num_cells=[16,16]"]
    assert benchmark.main(args) == 0
    names = sorted(p.stem for p in (tmp_path / "results").glob("*.json"))
    assert names == ["hopper-medium-expert-bc-d1-s0", "hopper-medium-expert-bc-d1-s1",
                     "hopper-medium-expert-mlirl-d1-s0", "hopper-medium-expert-mlirl-d1-s1"]
    s = json.loads((tmp_path / "results" / "hopper-medium-expert-mlirl-d1-s1.json").read_text())
    assert s["git_commit"] and s["last_k_mean"] is not None
    assert s["git_commits"] == [s["git_commit"]]  # started once, on this checkout's HEAD
    md = (tmp_path / "RESULTS.md").read_text()
    # the tiny --set runs are of another setting than the cell file's: one group, the fields they differ in named
    assert re.search(r"\| hopper \| medium-expert \| mlirl \| 1 \| earlier: [a-z_, ]*num_iters[a-z_, ]* \| 2 \(0, 1\) \|", md)
    # an unfinished cell (its result missing, its checkpoint there) resumes; finished cells are skipped
    (tmp_path / "results" / "hopper-medium-expert-mlirl-d1-s1.json").unlink()
    logs = {p.parent.name: p.stat().st_size for p in (tmp_path / "runs").glob("*/log.txt")}
    assert benchmark.main(args) == 0
    after = {p.parent.name: p.stat().st_size for p in (tmp_path / "runs").glob("*/log.txt")}
    assert after["hopper-medium-expert-bc-d1-s0"] == logs["hopper-medium-expert-bc-d1-s0"]
    assert after["hopper-medium-expert-mlirl-d1-s1"] > logs["hopper-medium-expert-mlirl-d1-s1"]
    s2 = json.loads((tmp_path / "results" / "hopper-medium-expert-mlirl-d1-s1.json").read_text())
    assert s2["sac_updates"] == s["sac_updates"]  # continued from its checkpoint, not started over
    assert s2["git_commits"] == s["git_commits"]  # resumed on the same HEAD: no second entry
    # a finished cell asked for with another setting is refused, not skipped as if it were the same cell
    with pytest.raises(SystemExit, match=r"hopper-medium-expert-bc-d1-s0 \(num_steps: 5 there, 7 asked\)"):
        benchmark.main([*args, "num_steps=7"])


def test_benchmark_refuses_a_result_made_under_another_config_file(tmp_path):
    """A finished cell is compared on its whole config, not only on the overrides asked for: a result made
    before an edit of the per-task config file (here: another penalty_coef) is refused, with no --set given."""
    import benchmark

    from torchrl_mlirl.config import load_config

    ran = load_config("hopper", "medium-expert", overrides={"seed": 0}).to_dict()
    ran.update(penalty_coef=ran["penalty_coef"] + 1.0, logger="tensorboard")  # logger: not a result setting
    del ran["horizon"]  # a field an older summary does not record is not compared
    (tmp_path / "results").mkdir()
    (tmp_path / "results" / "hopper-medium-expert-mlirl-d5-s0.json").write_text(json.dumps({"config": ran}))
    args = ["--tasks", "hopper", "--methods", "mlirl", "--demos", "5", "--seeds", "0", "--experts", "unused",
            "--results-dir", str(tmp_path / "results"), "--runs-dir", str(tmp_path / "runs"),
            "--results-md", str(tmp_path / "RESULTS.md")]
    with pytest.raises(SystemExit, match=r"hopper-medium-expert-mlirl-d5-s0 \(penalty_coef: [0-9.]+ there, [0-9.]+ "
                                         r"asked\)\n"):
        benchmark.main(args)
    assert not (tmp_path / "runs").exists()  # refused before anything ran
    # a result written before the renames (dataset, reward_source) is read under today's names: an ML-IRL cell
    # whose result holds, under the old name, another method's config is refused as well
    old = {k: v for k, v in load_config("hopper", "medium-expert").to_dict().items() if k not in ("method",
                                                                                                  "dataset_type")}
    old.update(dataset="medium-expert", reward_source="fixed", reward_path="/elsewhere/checkpoint.pt")
    (tmp_path / "results" / "hopper-medium-expert-mlirl-d5-s0.json").write_text(json.dumps({"config": old}))
    with pytest.raises(SystemExit, match=r"\(method: 'transfer' there, 'mlirl' asked\)"):  # reward_path: unread
        benchmark.main(args)


def test_benchmark_refuses_a_set_no_method_reads(tmp_path, capsys):
    """``--set`` goes to the model-based methods only: with ``--methods bc`` it would be dropped without a word."""
    import benchmark

    base = ["--tasks", "hopper", "--demos", "5", "--seeds", "0", "--experts", "unused", "--runs-dir",
            str(tmp_path / "runs"), "--results-dir", str(tmp_path / "results")]
    with pytest.raises(SystemExit):
        benchmark.main([*base, "--methods", "bc", "iqlearn", "--set", "obs_norm=true"])
    assert "BC takes --bc-set" in capsys.readouterr().err
    assert not (tmp_path / "runs").exists()


def test_benchmark_refuses_a_seed_whose_finished_siblings_ran_another_setting(tmp_path):
    """A seed asked for alone is checked against the finished seeds of its cell in the results folder: after a
    per-task config file changes, a new seed would otherwise train under a setting its siblings did not, and the
    folder's mean would mix the two. Fields the method does not read (the oracle's r_θ settings) are not
    compared."""
    import dataclasses

    import benchmark

    from torchrl_mlirl.config import run_config

    results = tmp_path / "results"
    results.mkdir()
    ran = dataclasses.asdict(run_config("mlirl", "hopper", "medium-expert", 0))
    ran["penalty_coef"] += 1.0  # seed 0 ran before an edit of the config file
    (results / "hopper-medium-expert-mlirl-d5-s0.json").write_text(json.dumps({"config": ran}))
    args = ["--tasks", "hopper", "--methods", "mlirl", "--demos", "5", "--seeds", "1", "--experts", "unused",
            "--results-dir", str(results), "--runs-dir", str(tmp_path / "runs"),
            "--results-md", str(tmp_path / "RESULTS.md")]
    with pytest.raises(SystemExit, match=r"other seeds of these cells.*\n  hopper-medium-expert-mlirl-d5-s0 "
                                         r"\(penalty_coef: [0-9.]+ there, [0-9.]+ asked\)\n.*pin the old values"):
        benchmark.main(args)
    assert not (tmp_path / "runs").exists()  # refused before anything ran
    # pinning the sibling's value is what the message asks for: then seed 1 would run seed 0's setting
    a = argparse.Namespace(results_dir=str(results), runs_dir=str(tmp_path / "runs"), set=[
        f"penalty_coef={ran['penalty_coef']}"], bc_set=[], il_set=[], budget_steps=None, transfer_from="medium-expert")
    cells = [("hopper", "medium-expert", "mlirl", 5, 1)]
    assert benchmark.finished_siblings(a, cells) == [("hopper", "medium-expert", "mlirl", 5, 0)]
    assert benchmark.stale_cells(a, benchmark.finished_siblings(a, cells)) == []
    # an oracle run differs from today's cell only in an r_θ field it never reads: the same setting
    oracle = dataclasses.asdict(run_config("oracle", "hopper", "medium-expert", 0))
    oracle["reward_output"] = "softplus" if oracle["reward_output"] != "softplus" else None
    (results / "hopper-medium-expert-oracle-d5-s0.json").write_text(json.dumps({"config": oracle}))
    a.set = []
    assert benchmark.stale_cells(a, [("hopper", "medium-expert", "oracle", 5, 0)]) == []


def grid_args(tmp_path, hopper_random, methods, backend, extra_set=()):
    from torchrl_mlirl.data import ExpertDemos
    from torchrl_mlirl.data.build import write_dataset

    for ds in ("medium-expert", "medium"):
        if not (tmp_path / "data" / "hopper" / ds).exists():
            write_dataset(hopper_random[:2000], tmp_path / "data" / "hopper" / ds, {"task": "hopper"})
    if not (tmp_path / "demos.pt").exists():
        ExpertDemos.from_transitions(hopper_random[3000:], num_trajectories=2).save(tmp_path / "demos.pt")
    return ["--tasks", "hopper", "--datasets", "medium-expert", "--methods", *methods, "--demos", "1",
            "--seeds", "0", "--demos-file", str(tmp_path / "demos.pt"), "--dataset-root", str(tmp_path / "data"),
            "--runs-dir", str(tmp_path / "runs"), "--results-dir", str(tmp_path / "results"),
            "--results-md", str(tmp_path / "RESULTS.md"), "--backend", backend, "--set", *TINY, *extra_set,
            "--il-set", "num_steps=6", "eval_every=3", "eval_episodes=1", "num_cells=[16,16]", "batch_size=32"]


def test_benchmark_ray_backend_baselines_and_transfer(hopper_random, tmp_path):
    pytest.importorskip("ray")
    import benchmark

    args = grid_args(tmp_path, hopper_random, ["mlirl", "iqlearn", "valuedice", "transfer"], "ray")
    assert benchmark.main(args) == 0
    res = {p.stem: json.loads(p.read_text()) for p in (tmp_path / "results").glob("*.json")}
    assert sorted(res) == [f"hopper-medium-expert-{m}-d1-s0" for m in ("iqlearn", "mlirl", "transfer", "valuedice")]
    tr = res["hopper-medium-expert-transfer-d1-s0"]
    assert tr["method"] == "transfer" and tr["reward_steps"] == 0
    assert tr["config"]["reward_path"].endswith("hopper-medium-expert-mlirl-d1-s0/checkpoint.pt")
    assert res["hopper-medium-expert-iqlearn-d1-s0"]["gradient_steps"] == 6
    md = (tmp_path / "RESULTS.md").read_text()
    assert re.search(r"\| hopper \| medium-expert \| valuedice \| 1 \| earlier: [a-z_, ]+ \| 1 \(0\) \|", md)
    assert "| transfer |" in md


def test_transfer_uses_the_source_reward_frozen(hopper_random, tmp_path):
    import train_mlirl

    from torchrl_mlirl.checkpoint import safe_load

    grid_args(tmp_path, hopper_random, [], "local")
    common = ["--task", "hopper", "--demos", str(tmp_path / "demos.pt"), "--num-demos", "1", "--set", *TINY]
    data = lambda ds: ["--dataset-type", ds, "--dataset", str(tmp_path / "data" / "hopper" / ds)]
    assert train_mlirl.main([*common, *data("medium-expert"), "--workdir", str(tmp_path / "src")]) == 0
    with pytest.raises(SystemExit, match="--reward-from: reward transfer needs reward_from"):
        train_mlirl.main([*common, *data("medium"), "--method", "transfer", "--workdir", str(tmp_path / "x")])
    assert train_mlirl.main([*common, *data("medium"), "--method", "transfer", "--reward-from",
                             str(tmp_path / "src"), "--workdir", str(tmp_path / "dst")]) == 0
    src, dst = safe_load(tmp_path / "src" / "checkpoint.pt"), safe_load(tmp_path / "dst" / "checkpoint.pt")
    for k, v in src["reward"].items():
        assert torch_equal(v, dst["reward"][k])  # r_θ was not trained further
    assert dst["state"]["sac_updates"] == src["state"]["sac_updates"] > 0


def torch_equal(a, b) -> bool:
    import torch

    return torch.equal(a, b)


def kill_processes_mentioning(marker: str) -> None:
    """SIGKILL every process whose command line contains ``marker``, and wait until they are gone."""
    import signal
    import time

    def matching() -> list[int]:
        pids = []
        for d in Path("/proc").iterdir():
            if d.name.isdigit() and int(d.name) != os.getpid():
                try:
                    if marker.encode() in (d / "cmdline").read_bytes():
                        pids.append(int(d.name))
                except OSError:
                    pass  # it ended meanwhile
        return pids

    deadline = time.time() + 30
    while (pids := matching()) and time.time() < deadline:
        for pid in pids:
            try:
                os.kill(pid, signal.SIGKILL)
            except ProcessLookupError:
                pass
        time.sleep(0.2)
    assert not matching(), f"processes for {marker} survived SIGKILL"


@pytest.mark.parametrize("backend", ["local", "ray"])
def test_benchmark_killed_mid_cell_resumes(backend, hopper_random, tmp_path):
    if backend == "ray":
        pytest.importorskip("ray")
    import signal
    import time

    args = grid_args(tmp_path, hopper_random, ["mlirl"], backend,
                     extra_set=["num_iters=40", "checkpoint_every=1", "eval_every=100"])
    cmd = [sys.executable, str(ROOT / "scripts" / "benchmark.py"), *args]
    proc = subprocess.Popen(cmd, cwd=ROOT, start_new_session=True, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    ckpt = tmp_path / "runs" / "hopper-medium-expert-mlirl-d1-s0" / "checkpoint.pt"
    deadline = time.time() + 240
    while not ckpt.exists() and time.time() < deadline and proc.poll() is None:
        time.sleep(0.5)
    assert ckpt.exists(), "the cell never wrote a checkpoint"
    # the machine dies: the harness, everything in its session and the cell itself. A Ray worker is not in the
    # harness's session and outlives it by seconds, in which a fast machine finished all 40 iterations.
    os.killpg(proc.pid, signal.SIGKILL)
    kill_processes_mentioning(str(tmp_path / "runs"))
    proc.wait()
    from torchrl_mlirl.checkpoint import safe_load

    killed_at = safe_load(ckpt)["state"]["iteration"]
    assert 0 < killed_at < 40
    assert not (tmp_path / "results" / "hopper-medium-expert-mlirl-d1-s0.json").exists()
    import benchmark

    assert benchmark.main(args) == 0
    s = json.loads((tmp_path / "results" / "hopper-medium-expert-mlirl-d1-s0.json").read_text())
    assert s["iterations"] == 40 and s["sac_updates"] == 40 * 4  # continued, not restarted or doubled
    log = (tmp_path / "runs" / "hopper-medium-expert-mlirl-d1-s0" / "log.txt").read_text()
    assert f"resuming from {ckpt}: iteration {killed_at}" in log


def test_budget_gives_every_method_the_same_gradient_steps():
    import benchmark

    assert benchmark.budget_overrides("bc", 20_000, []) == ["num_steps=20000"]
    assert benchmark.budget_overrides("valuedice", 20_000, []) == ["num_steps=20000"]
    assert benchmark.budget_overrides("mlirl", 20_000, []) == ["num_iters=20"]
    assert benchmark.budget_overrides("oracle", 20_000, ["sac_updates_per_iter=500"]) == ["num_iters=40"]
    with pytest.raises(SystemExit, match="not a multiple"):
        benchmark.budget_overrides("transfer", 1_500, [])


def test_train_mlirl_same_seed_same_run(hopper_random, tmp_path):
    """Two CLI runs with one --seed (each with its own copy of the data, so each fits its own world model) give
    the same world model and the same summary, bit for bit, whatever the process's RNG did before."""
    import train_mlirl

    from torchrl_mlirl.checkpoint import safe_load
    from torchrl_mlirl.data import ExpertDemos
    from torchrl_mlirl.data.build import write_dataset

    ExpertDemos.from_transitions(hopper_random[3000:], num_trajectories=3).save(tmp_path / "demos.pt")
    runs = []
    for i in range(2):
        data = tmp_path / f"copy{i}" / "hopper" / "medium-expert"
        write_dataset(hopper_random[:3000], data, {"task": "hopper"})
        torch.rand(i + 1)  # a different global RNG state before each run
        assert train_mlirl.main(["--task", "hopper", "--dataset", str(data), "--demos", str(tmp_path / "demos.pt"),
                                 "--num-demos", "2", "--seed", "3", "--workdir", str(tmp_path / f"run{i}"),
                                 "--set", *TINY]) == 0
        (wm,) = (data.parent / "world_models").glob("*E3-*[0-9a-f].pt")  # one fit per copy
        summary = json.loads((tmp_path / f"run{i}" / "summary.json").read_text())
        for k in ("wall_clock_s", "git_commit", "git_commits"):
            summary.pop(k, None)
        assert summary["world_model"].pop("file") == wm.name  # named by its dataset's path: one per copy
        runs.append((safe_load(wm), summary))
    (w0, s0), (w1, s1) = runs
    assert w0["state_dict"].keys() == w1["state_dict"].keys()
    assert all(torch.equal(w0["state_dict"][k], w1["state_dict"][k]) for k in w0["state_dict"])
    assert s0 == s1


def test_world_model_fit_runs_once_for_runs_side_by_side(hopper_random, tmp_path, monkeypatch):
    """Two runs sharing one world-model key (seeds with one ``model_seed``) started together: one fits, the
    other waits on the lock and reuses the saved file (without the lock both fit into the same checkpoint)."""
    import threading
    import time

    from torchrl_mlirl.config import load_config
    from torchrl_mlirl.world_model import get_world_model
    from torchrl_mlirl.modules import GaussianEnsemble

    fits, real_fit = [], GaussianEnsemble.fit

    def slow_fit(self, *args, **kwargs):
        fits.append(threading.get_ident())
        time.sleep(0.5)  # both threads are inside get_world_model by now
        return real_fit(self, *args, **kwargs)

    monkeypatch.setattr(GaussianEnsemble, "fit", slow_fit)
    overrides = dict(kv.split("=") for kv in TINY)
    cfg = load_config("hopper", "medium-expert", overrides={k: json.loads(v) for k, v in overrides.items()})
    path, fit_path = tmp_path / "wm.pt", tmp_path / "wm.fit.pt"
    models = [None, None]

    def run(i):
        models[i] = get_world_model(hopper_random[:500], cfg, path, fit_path)

    threads = [threading.Thread(target=run, args=(i,)) for i in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(fits) == 1
    assert all(isinstance(m, GaussianEnsemble) for m in models)
    for a, b in zip(models[0].state_dict().values(), models[1].state_dict().values()):
        torch.testing.assert_close(a, b)
    # the fitted and the read model carry the same record of the fit, which a run's summary reports
    assert models[0].fingerprint() == models[1].fingerprint()
    assert models[0].fit_record == models[1].fit_record
    rec = models[0].fit_record
    assert rec["file"] == "wm.pt" and rec["epochs"] >= 1
    assert 0 < rec["holdout_mse_best"] <= rec["holdout_mse_elites"] and rec["target_variance"] > 0


def test_world_model_with_a_lower_cap_fits_beside_a_longer_fits_checkpoint(hopper_random, tmp_path):
    """A fit capped below the epoch the shared fit checkpoint has reached (it is keyed without the stopping rule)
    fits from scratch into a sibling checkpoint: it equals a fresh fit with that cap, and the longer fit's
    checkpoint is left as it was (before, the run refused to start: "past max_epochs")."""
    from torchrl_mlirl.checkpoint import safe_load
    from torchrl_mlirl.config import load_config
    from torchrl_mlirl.world_model import get_world_model, world_model_files

    overrides = {k: json.loads(v) for k, v in (kv.split("=") for kv in TINY)}
    td = hopper_random[:500]

    def fit(max_epochs, root):
        cfg = load_config("hopper", "medium-expert", overrides={**overrides, "model_max_epochs": max_epochs})
        path, fit_path = world_model_files("local", cfg, root)
        return get_world_model(td, cfg, path, fit_path), fit_path

    _, long_fit = fit(2, tmp_path / "a")
    before = safe_load(long_fit)
    short, _ = fit(1, tmp_path / "a")
    sibling = long_fit.with_name(long_fit.name.replace(".fit.pt", "-max1.fit.pt"))
    assert sibling.exists() and safe_load(sibling)["epoch"] == 1
    after = safe_load(long_fit)
    assert after["epoch"] == 2 and all(torch.equal(before["model"][k], after["model"][k]) for k in before["model"])
    fresh, _ = fit(1, tmp_path / "b")
    assert short.fingerprint() == fresh.fingerprint()


def test_train_mlirl_fit_only_fits_and_stops(hopper_random, tmp_path, capsys):
    import train_mlirl

    from torchrl_mlirl.data.build import write_dataset

    data = tmp_path / "data" / "hopper" / "medium-expert"
    write_dataset(hopper_random[:1000], data, {"task": "hopper"})
    args = ["--task", "hopper", "--dataset", str(data), "--workdir", str(tmp_path / "run"), "--fit-only",
            "--set", *TINY]
    assert train_mlirl.main(args) == 0  # no demos needed, no run folder
    assert "world model ready" in capsys.readouterr().out and not (tmp_path / "run").exists()
    assert len(list((data.parent / "world_models").glob("*E3-*[0-9a-f].pt"))) == 1
    assert train_mlirl.main(args) == 0 and "reusing" in capsys.readouterr().out
    with pytest.raises(SystemExit, match="uses no world model"):
        train_mlirl.main([*args[:-len(TINY) - 1], "--method", "bc"])


def test_learned_termination_diagnostic_scores_model_states(hopper_random, tmp_path, monkeypatch):
    sys.path.insert(0, str(ROOT / "benchmarks" / "diagnostics"))
    import learned_termination

    from torchrl_mlirl.checkpoint import atomic_save
    from torchrl_mlirl.data.build import write_dataset
    from torchrl_mlirl.modules import FitConfig, GaussianEnsemble, make_sac_actor

    monkeypatch.setenv("TORCHRL_MLIRL_DATA", str(tmp_path / "cache"))
    write_dataset(hopper_random, tmp_path / "cache" / "hopper" / "medium-expert", {"task": "hopper"})
    actor = make_sac_actor(11, 3, (16,))
    run = tmp_path / "run"
    atomic_save({"loss": {f"actor_network_params.{k}": v for k, v in actor.state_dict().items()},
                 "config": {"task": "hopper", "num_cells": [16]}}, run / "checkpoint.pt")
    wm = GaussianEnsemble(11, 3, num_members=3, num_elites=2, hidden=(32, 32))
    wm.fit(hopper_random, FitConfig(max_epochs=2, batch_size=256, progress=False))
    wm.save(tmp_path / "wm.pt")
    out = tmp_path / "term"
    with pytest.raises(SystemExit):  # model runs need their world model
        learned_termination.main(["--tasks", "hopper", "--model-runs", str(run), "--out", str(out)])
    assert learned_termination.main(["--tasks", "hopper", "--model-runs", str(run), "--world-model",
                                     str(tmp_path / "wm.pt"), "--rollouts", "64", "--steps", "20",
                                     "--out", str(out)]) == 0
    res = json.loads(out.with_suffix(".json").read_text())["results"][0]
    ms = res["model_states"]
    assert ms["states"] > 64 and [r["mode"] for r in ms["rollouts"]] == ["deterministic", "random"]
    assert all(0 <= r["ended_by_hand_written"] <= 64 and 0 <= r["ended"] <= 64 for r in ms["rollouts"])
    (v,) = res["variants"]
    assert v["faces"] and v["fit_report"]["faces"] and set(v["model_states"]) == {"precision", "recall", "f1"}
    assert "model states" in out.with_suffix(".md").read_text()


def test_build_datasets_cli_passes_the_sac_utd_and_guards_variants(capsys):
    import build_datasets

    a = build_datasets.parse_args(["--experts", "x", "--sac-utd", "0.25", "--manifest-dir", "/tmp/variant"])
    assert build_datasets.build_config(a).sac.utd == 0.25
    assert build_datasets.build_config(build_datasets.parse_args(["--experts", "x"])).sac.utd == 1.0
    for bad, says in ((["--sac-utd", "0"], "must be > 0"), (["--sac-utd", "0.25"], "own --manifest-dir")):
        with pytest.raises(SystemExit):
            build_datasets.parse_args(["--experts", "x", *bad])
        assert says in capsys.readouterr().err
