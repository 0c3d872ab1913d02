"""Data for a task without an expert actor from a SAC demonstrator (``torchrl_mlirl.demonstrator_data``)."""

import json

import pytest
import torch

from torchrl_mlirl.data import load_transitions
from torchrl_mlirl.data.build import DATASET_SEED_BASE
from torchrl_mlirl.data.datasets import validate_transitions
from torchrl_mlirl.data.demos import ExpertDemos
from torchrl_mlirl.demonstrator_data import DemonstratorDataConfig, build_demonstrator_data
from torchrl_mlirl.trainers.sac import OnlineSACConfig, OnlineSACTrainer


def tiny(**kw):
    sac = OnlineSACConfig(init_random_frames=200, frames_per_batch=100, eval_every=200, eval_episodes=1,
                          eval_max_steps=30, batch_size=32, num_cells=(16, 16), eval_every_near_target=None, utd=0.2)
    return DemonstratorDataConfig(**{"sac_frames": 600, "expert_size": 300, "medium_size": 200, "num_demos": 3,
                                     "sac": sac, **kw})


def test_sac_snapshots_the_actor_at_every_evaluation(tmp_path):
    cfg = tiny().sac
    trainer = OnlineSACTrainer("InvertedPendulum-v5", OnlineSACConfig(**{**cfg.__dict__, "total_frames": 400,
                                                                         "snapshots": True}), tmp_path, logger=None)
    st = trainer.train()
    frames = [e["frames"] for e in st["history"]]
    assert frames == [200, 400]
    files = sorted((tmp_path / "snapshots").glob("*.pt"))
    assert [f.name for f in files] == ["actor_000000200.pt", "actor_000000400.pt"]
    last = torch.load(files[-1], weights_only=True)
    assert all(torch.equal(last[k], v) for k, v in trainer.actor.state_dict().items())
    first = torch.load(files[0], weights_only=True)
    assert any(not torch.equal(first[k], v) for k, v in last.items())  # the actor moved between the two


def test_build_from_a_sac_demonstrator(tmp_path):
    report = build_demonstrator_data("InvertedPendulum-v5", tmp_path, tiny())
    assert sorted(report["datasets"]) == ["expert", "medium", "medium-expert", "medium-replay"]
    # the medium policy is the snapshot whose evaluated return is closest to a third of the expert data's
    evals = {e["frames"]: e["return_stochastic"] for e in report["demonstrator"]["eval_history"]}
    target = report["datasets"]["expert"]["return_mean"] / 3
    med = report["medium_policy"]
    assert med["target_return"] == pytest.approx(target)
    assert abs(evals[med["snapshot_frames"]] - target) == min(abs(r - target) for r in evals.values())
    medium = torch.load(tmp_path / "medium_policy.pt", weights_only=True)
    snap = torch.load(tmp_path / "sac" / "snapshots" / f"actor_{med['snapshot_frames']:09d}.pt", weights_only=True)
    assert medium.keys() == snap.keys() and all(torch.equal(medium[k], snap[k]) for k in medium)
    medium_replay = load_transitions(str(tmp_path / "medium-replay"))
    assert medium_replay.shape[0] == med["snapshot_frames"]  # the buffer up to the snapshot
    data = load_transitions(str(tmp_path / "medium-expert"))
    validate_transitions(data, task="inverted_pendulum")
    assert data.shape[0] == 500
    # the demos: deterministic, from demo seeds (below the datasets'), readable as demos
    info = json.loads((tmp_path / "demos" / "info.json").read_text())
    assert info["seeds"] == [0, 1, 2] and max(info["seeds"]) < DATASET_SEED_BASE
    demos = ExpertDemos.from_source(str(tmp_path / "demos"), "inverted_pendulum", 3)
    assert demos.num_trajectories == 3
    # a rerun trains nothing more and rewrites nothing
    stamp = {p: p.stat().st_mtime_ns for p in tmp_path.rglob("info.json")}
    again = build_demonstrator_data("InvertedPendulum-v5", tmp_path, tiny())
    assert again["demonstrator"]["sac_frames"] == 600 and again["medium_policy"] == med
    assert {p: p.stat().st_mtime_ns for p in tmp_path.rglob("info.json")} == stamp


def test_demos_must_stay_on_demo_seeds(tmp_path):
    with pytest.raises(ValueError, match="demo seeds"):
        build_demonstrator_data("InvertedPendulum-v5", tmp_path, tiny(seed=1000))


def test_build_demonstrator_data_cli(tmp_path, monkeypatch, capsys):
    """The script maps its flags onto the config, prints the train command, and names a bad env id."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
    import build_demonstrator_data

    import torchrl_mlirl.demonstrator_data as dd

    seen = {}

    def fake(task, out, cfg):
        seen.update(task=task, out=out, cfg=cfg)
        return {"demonstrator": {"sac_frames": cfg.sac_frames}, "medium_policy": {}, "demos": {"returns": [1.0]},
                "datasets": {"expert": {"size": cfg.expert_size, "return_mean": 1.0}}}

    monkeypatch.setattr(dd, "build_demonstrator_data", fake)
    out = str(tmp_path / "sw")
    assert build_demonstrator_data.main(["--env-id", "Swimmer-v5", "--out", out, "--sac-frames", "1234",
                                         "--expert-size", "10", "--demos", "3", "--threads", "1",
                                         "--sac-set", "gamma=0.999", "num_cells=[64,64]"]) == 0
    cfg = seen["cfg"]
    assert seen["task"] == "Swimmer-v5" and cfg.sac_frames == 1234 and cfg.expert_size == 10 and cfg.num_demos == 3
    assert (cfg.sac.num_threads, cfg.sac.gamma, cfg.sac.num_cells) == (1, 0.999, (64, 64))
    with pytest.raises(SystemExit, match=r"unknown OnlineSACConfig fields \['gama'\]"):
        build_demonstrator_data.main(["--env-id", "Swimmer-v5", "--out", out, "--sac-set", "gama=0.9"])
    printed = capsys.readouterr().out
    assert f"--env-id Swimmer-v5 --dataset {out}/medium-expert --demos {out}/demos --num-demos 3" in printed
    with pytest.raises(SystemExit, match="Swimmer"):
        build_demonstrator_data.main(["--env-id", "Swimmer-v9", "--out", out])
