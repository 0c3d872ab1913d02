import json
import os

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from torchrl_mlirl.data.build import DATASET_SEED_BASE
from torchrl_mlirl.data.datasets import load_d4rl_hdf5, load_transitions, validate_transitions
from torchrl_mlirl.data.demos import DEMO_SEED_LIMIT, ExpertDemos
from torchrl_mlirl.dataset_builder import BuildConfig, build_task, datasets_table, manifest_differences
from torchrl_mlirl.trainers.sac import OnlineSACConfig


# ------------------------------------------------------------------------------------------------ builder
def tiny_build_config(**kw):
    sac = OnlineSACConfig(init_random_frames=500, frames_per_batch=250, eval_every=500, eval_episodes=1,
                          eval_max_steps=100, batch_size=32, num_cells=(32, 32), utd=0.2, confirm_episodes=1)
    base = dict(expert_size=1500, medium_size=600, random_size=400, sac_total_frames=1000, sac=sac,
                target_return=-1e9)
    base.update(kw)
    return BuildConfig(**base)


def test_builder_end_to_end_and_rerun_skips(experts_dir, tmp_path):
    cache, man = tmp_path / "cache", tmp_path / "manifests"
    m = build_task("hopper", experts_dir, cache, tiny_build_config(), manifest_dir=man)
    assert set(m["datasets"]) == {"random", "expert", "medium-replay", "medium", "medium-expert"}
    sizes = {k: v["size"] for k, v in m["datasets"].items()}
    assert sizes["expert"] == 1500 and sizes["medium"] == 600 and sizes["random"] == 400
    assert sizes["medium-expert"] == 2100
    assert sizes["medium-replay"] == m["medium_policy"]["sac_frames"] > 0
    assert json.loads((man / "hopper.json").read_text())["datasets"].keys() == m["datasets"].keys()
    me = load_transitions(cache / "hopper" / "medium-expert")
    assert me.shape == (2100,) and torch.isfinite(me["next", "reward"]).all()
    # episode ids stay unique after the union
    assert me["episode"].unique().numel() == (m["datasets"]["medium"]["num_episodes"]
                                              + m["datasets"]["expert"]["num_episodes"])
    # the expert is far better than random, and every stage logged its wall-clock
    assert m["datasets"]["expert"]["return_mean"] > 5 * m["datasets"]["random"]["return_mean"]
    assert all("wall_clock_s" in m["stages"][s] for s in ("random", "expert", "sac", "medium"))
    info = json.loads((cache / "hopper" / "expert" / "info.json").read_text())
    assert min(e["seed"] for e in info["episodes"]) >= DATASET_SEED_BASE
    # rerun: nothing is rebuilt
    stamp = os.path.getmtime(cache / "hopper" / "medium" / "info.json")
    m2 = build_task("hopper", experts_dir, cache, tiny_build_config())
    assert os.path.getmtime(cache / "hopper" / "medium" / "info.json") == stamp
    assert m2["datasets"] == m["datasets"]
    # the replay buffer records the SAC run's update-to-data ratio; a build asking for another one is refused
    assert m["datasets"]["medium-replay"]["sac_utd"] == 0.2
    assert "(0.2 updates per step)" in datasets_table(man)
    other = tiny_build_config()
    other.sac.utd = 0.5
    with pytest.raises(ValueError, match="utd 0.2, not the 0.5"):
        build_task("hopper", experts_dir, cache, other)
    # a lost manifest is rebuilt from the datasets' own info.json
    os.remove(cache / "hopper" / "manifest.json")
    m3 = build_task("hopper", experts_dir, cache, tiny_build_config())
    assert m3["datasets"] == m["datasets"]
    assert all(m3["stages"][s] == m["stages"][s] for s in ("random", "expert", "medium", "medium-expert"))


def test_builder_rebuilds_medium_from_the_saved_policy_without_sac(experts_dir, tmp_path):
    cache, man = tmp_path / "cache", tmp_path / "manifests"
    build_task("hopper", experts_dir, cache, tiny_build_config(stages=("medium",)), manifest_dir=man)
    assert (man / "hopper_medium_policy.pt").exists()
    fresh = tmp_path / "fresh"
    m = build_task("hopper", experts_dir, fresh, tiny_build_config(medium_policy=str(man)))
    assert "medium-replay" not in m["datasets"] and not (fresh / "hopper" / "sac" / "checkpoint.pt").exists()
    assert m["medium_policy"]["source"] == str(man / "hopper_medium_policy.pt")
    assert m["medium_policy"]["sac_frames"] > 0  # the policy's record comes from the manifest beside it
    # same policy file, same env seeds, same torch seed: the same data
    a, b = load_transitions(cache / "hopper" / "medium"), load_transitions(fresh / "hopper" / "medium")
    assert torch.equal(a["action"], b["action"]) and torch.equal(a["next", "reward"], b["next", "reward"])
    assert m["datasets"]["medium-expert"]["size"] == 2100
    # the same command again (the policy file now also in the cache's sac folder) trains nothing either
    build_task("hopper", experts_dir, fresh, tiny_build_config(medium_policy=str(man)))
    assert not (fresh / "hopper" / "sac" / "checkpoint.pt").exists()
    # medium-replay later, on its own: the SAC run is redone for its buffer, and the policy that made medium stays
    policy = fresh / "hopper" / "sac" / "medium_policy.pt"
    before, stamp = policy.read_bytes(), os.path.getmtime(fresh / "hopper" / "medium" / "info.json")
    m = build_task("hopper", experts_dir, fresh, tiny_build_config(stages=("medium-replay",)))
    replay = m["datasets"]["medium-replay"]
    assert policy.read_bytes() == before and os.path.getmtime(fresh / "hopper" / "medium" / "info.json") == stamp
    assert replay["same_run_as_medium"] is True  # same seeds, same machine: the run reproduces medium's policy
    assert replay["size"] == replay["sac_frames"] > 0 and m["medium_policy"]["source"] == str(man / "hopper_medium_policy.pt")
    # a medium dataset from another policy: the replay is built, the mismatch said and recorded
    other = tmp_path / "other"
    weights = torch.load(man / "hopper_medium_policy.pt", weights_only=True)
    torch.save({k: v + 0.01 for k, v in weights.items()}, tmp_path / "hopper_medium_policy.pt")
    build_task("hopper", experts_dir, other, tiny_build_config(stages=("medium",), medium_policy=str(tmp_path)))
    with pytest.warns(UserWarning, match="stopped at a policy other than the one that made the medium dataset"):
        m = build_task("hopper", experts_dir, other, tiny_build_config(stages=("medium-replay",)))
    assert m["datasets"]["medium-replay"]["same_run_as_medium"] is False
    kept = torch.load(other / "hopper" / "sac" / "medium_policy.pt", weights_only=True)
    assert all(torch.equal(kept[k], weights[k] + 0.01) for k in weights)
    with pytest.raises(ValueError, match="does not fit the SAC actor of Walker2d-v5"):
        build_task("walker2d", experts_dir, tmp_path / "w", tiny_build_config(
            stages=("medium",), medium_policy=str(man / "hopper_medium_policy.pt")))
    with pytest.raises(FileNotFoundError, match="no medium policy for 'walker2d'"):
        build_task("walker2d", experts_dir, tmp_path / "w", tiny_build_config(medium_policy=str(man)))


def test_manifest_differences_names_what_a_rebuild_changed():
    ref = {"versions": {"mujoco": "4.0.1", "torch": "2.13.0"},
           "datasets": {"expert": {"size": 100, "num_episodes": 4, "return_mean": 1000.0},
                        "medium": {"size": 100, "num_episodes": 9, "return_mean": 300.0}}}
    same = json.loads(json.dumps(ref))
    same["datasets"]["expert"]["return_mean"] = 1009.0  # within 1%
    same["datasets"]["random"] = {"size": 5, "num_episodes": 1, "return_mean": 1.0}  # not in the reference: skipped
    assert manifest_differences(same, ref) == []
    other = json.loads(json.dumps(ref))
    other["versions"]["mujoco"] = "4.2.0"
    other["datasets"]["expert"]["return_mean"] = 1020.0
    other["datasets"]["medium"]["num_episodes"] = 10
    assert manifest_differences(other, ref) == ["mujoco 4.2.0 (reference 4.0.1)", "expert: return_mean 1020.0 "
                                                "(reference 1000.0)", "medium: num_episodes 10 (reference 9)"]


def test_builder_sac_resumes_until_target(experts_dir, tmp_path):
    cache = tmp_path / "cache"
    cfg = tiny_build_config(target_return=1e9, stages=("medium-replay",))
    with pytest.raises(RuntimeError, match="resumes from"):
        build_task("hopper", experts_dir, cache, cfg)
    ck = torch.load(cache / "hopper" / "sac" / "checkpoint.pt", weights_only=True)
    assert ck["state"]["frames"] == 1000 and ck["buffer_len"] == 1000
    cfg = tiny_build_config(target_return=1e9, stages=("medium-replay",), sac_total_frames=1500)
    with pytest.raises(RuntimeError):
        build_task("hopper", experts_dir, cache, cfg)
    ck = torch.load(cache / "hopper" / "sac" / "checkpoint.pt", weights_only=True)
    assert ck["state"]["frames"] == 1500 and ck["buffer_len"] == 1500
    # the interrupted episode was closed at the resume point
    data = TensorDict(ck["buffer"], batch_size=[1500])
    assert bool(data["next", "done"][999])


# ------------------------------------------------------------------------------------------------ loaders
@pytest.fixture(scope="module")
def hopper_episodes():
    from torchrl_mlirl.data.build import collect_transitions

    rng = np.random.default_rng(1)
    td, eps = collect_transitions("Hopper-v5", lambda o: rng.uniform(-1, 1, 3), 600, seed=11, desc="episodes")
    return td, eps


def write_d4rl_hdf5(path, td, with_next=True):
    import h5py

    with h5py.File(path, "w") as f:
        f["observations"] = td["observation"].double().numpy()
        f["actions"] = td["action"].numpy()
        f["rewards"] = td["next", "reward"].squeeze(-1).double().numpy()
        f["terminals"] = td["next", "terminated"].squeeze(-1).numpy()
        f["timeouts"] = td["next", "truncated"].squeeze(-1).numpy()
        if with_next:
            f["next_observations"] = td["next", "observation"].double().numpy()


def write_d4rl_cache(root, name, td):
    """A torchrl D4RL cache folder, made by torchrl's processing of a D4RL-layout file."""
    from types import SimpleNamespace

    from tensordict import PersistentTensorDict
    from torchrl.data.datasets import D4RLExperienceReplay

    root.mkdir(parents=True, exist_ok=True)
    write_d4rl_hdf5(root / "raw.hdf5", td)
    raw = PersistentTensorDict.from_h5(str(root / "raw.hdf5")).to_tensordict()
    proc = SimpleNamespace(use_truncated_as_done=True,
                           _shift_reward_done=lambda d: D4RLExperienceReplay._shift_reward_done(None, d))
    ted = D4RLExperienceReplay._process_data_from_env(proc, raw)
    ted["next", "observation"][ted["next", "done"].squeeze()] = 0  # what torchrl's download path does
    ted.memmap(root / name)


def test_local_round_trip(hopper_random, tmp_path):
    from torchrl_mlirl.data.build import write_dataset

    write_dataset(hopper_random, tmp_path / "ds", {"task": "hopper"})
    back = load_transitions(tmp_path / "ds")
    for k in (("observation",), ("action",), ("next", "observation"), ("next", "reward"), ("next", "done")):
        assert torch.equal(back[k], hopper_random[k])


def test_d4rl_raw_hdf5(hopper_episodes, tmp_path):
    td, _ = hopper_episodes
    write_d4rl_hdf5(tmp_path / "a.hdf5", td)
    back = load_transitions(tmp_path / "a.hdf5", task="hopper")
    assert back.shape == td.shape
    assert torch.allclose(back["next", "observation"], td["next", "observation"])
    assert torch.equal(back["episode"], td["episode"])
    # without next_observations, rows whose next state is unknown (done steps, the last row) are dropped
    write_d4rl_hdf5(tmp_path / "b.hdf5", td, with_next=False)
    back = load_d4rl_hdf5(tmp_path / "b.hdf5")
    keep = ~td["next", "done"].squeeze(-1)
    keep[-1] = False
    assert back.shape[0] == int(keep.sum()) < td.shape[0]
    assert torch.allclose(back["next", "observation"].float(), td["next", "observation"][keep], atol=1e-6)


def test_d4rl_through_torchrl_offline(hopper_episodes, tmp_path):
    """The torchrl D4RL path, fed a cache folder made by torchrl's own D4RL processing of a D4RL-layout file."""
    td, _ = hopper_episodes
    write_d4rl_cache(tmp_path / "root", "hopper-tiny-v2", td)
    back = load_transitions("d4rl:hopper-tiny-v2", root=tmp_path / "root", download=False)
    src = td[:-1]  # torchrl drops the last transition
    keep = ~src["next", "done"].squeeze(-1)
    assert back.shape[0] == int(keep.sum())
    assert torch.allclose(back["observation"], src["observation"][keep])
    assert torch.allclose(back["next", "observation"], src["next", "observation"][keep])
    assert torch.allclose(back["next", "reward"], src["next", "reward"][keep])
    assert back["observation"].dtype == torch.float32


def test_minari_local_round_trip(hopper_episodes, tmp_path, monkeypatch):
    pytest.importorskip("minari")
    pytest.importorskip("h5py")
    from minari import create_dataset_from_buffers
    from minari.data_collector import EpisodeBuffer

    td, eps = hopper_episodes
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari_src"))
    buffers, start = [], 0
    for e in eps:
        sl = td[start : start + e["length"]]
        start += e["length"]
        obs = torch.cat([sl["observation"], sl["next", "observation"][-1:]]).double().numpy()
        buffers.append(EpisodeBuffer(id=len(buffers), seed=e["seed"], observations=obs,
                                     actions=sl["action"].numpy(), rewards=sl["next", "reward"].squeeze(-1).double().numpy(),
                                     terminations=sl["next", "terminated"].squeeze(-1).numpy(),
                                     truncations=sl["next", "truncated"].squeeze(-1).numpy(), infos={}))
    create_dataset_from_buffers(dataset_id="mujoco/hopper/tiny-v0", buffer=buffers, env="Hopper-v5",
                                algorithm_name="random", author="test", author_email="t@example.org",
                                code_permalink="https://example.org", data_format="hdf5")
    back = load_transitions("minari:mujoco/hopper/tiny-v0", root=tmp_path / "root", download=False,
                            load_from_local_minari=True)
    assert back.shape == td.shape
    assert torch.allclose(back["observation"], td["observation"], atol=1e-6)
    assert torch.allclose(back["action"], td["action"])
    assert torch.allclose(back["next", "reward"], td["next", "reward"], atol=1e-5)
    assert torch.equal(back["next", "terminated"], td["next", "terminated"])
    assert int(back["next", "terminated"].sum()) == sum(e["terminated"] for e in eps) > 0


# ------------------------------------------------------------------------------------------------ validation
def test_validation_errors(hopper_random):
    td = hopper_random[:50].clone()
    with pytest.raises(ValueError, match="observation dim is 11, but the env for walker2d has 17"):
        validate_transitions(td, task="walker2d")
    with pytest.raises(ValueError, match="lack required keys"):
        validate_transitions(td.exclude("action"))
    with pytest.raises(ValueError, match="empty"):
        validate_transitions(td[:0])
    bad = td.clone()
    bad["action"][[3, 9, 20], 1] = float("nan")
    with pytest.raises(ValueError, match=r"3 rows of action hold NaN/inf \(first rows: \[3, 9, 20\]\)"):
        validate_transitions(bad)
    ints = td.clone()
    ints["observation"] = ints["observation"].long()
    with pytest.raises(ValueError, match="floating point"):
        validate_transitions(ints)
    with pytest.raises(FileNotFoundError):
        load_transitions("/nonexistent/dataset")


# ------------------------------------------------------------------------------------------------ demos
def test_demos_keep_variable_lengths(hopper_episodes, tmp_path):
    td, eps = hopper_episodes
    demos = ExpertDemos.from_transitions(td)
    complete = [e for e in eps if e["complete"]]
    assert demos.num_trajectories == len(complete)
    assert demos.lengths.tolist() == [e["length"] for e in complete]
    assert len(set(demos.lengths.tolist())) > 1
    assert torch.allclose(demos.returns, torch.tensor([e["return"] for e in complete]), rtol=1e-4)
    assert torch.equal(demos.initial_states()[0], td["observation"][0])
    assert demos.transitions().shape[0] == int(demos.lengths.sum())
    demos.save(tmp_path / "d.pt")
    back = ExpertDemos.load(tmp_path / "d.pt")
    assert torch.equal(back.data["observation"], demos.data["observation"])
    assert back.subset(2).num_trajectories == 2


def test_demos_from_expert_seeds_disjoint(experts_dir):
    demos = ExpertDemos.from_expert(experts_dir, "hopper", 2, seed=3)
    assert demos.seeds.tolist() == [3000, 3001]
    assert max(demos.seeds.tolist()) < DEMO_SEED_LIMIT <= DATASET_SEED_BASE
    assert demos.mean_return > 1000


def test_sac_evaluates_more_often_near_the_target(tmp_path):
    from torchrl_mlirl.trainers.sac import OnlineSACTrainer

    cfg = OnlineSACConfig(total_frames=1000, init_random_frames=1000, frames_per_batch=250, eval_every=500,
                          eval_every_near_target=250, near_target=-1e9, target_return=1e9, eval_episodes=1,
                          eval_max_steps=20, num_cells=(16, 16))
    st = OnlineSACTrainer("hopper", cfg, tmp_path, logger=None).train()
    assert [h["frames"] for h in st["history"]] == [500, 750, 1000]
    assert not st["reached_target"]


@pytest.mark.parametrize("target, confirmed, stops, overshoot", [
    (100.0, 80.0, False, None),   # the confirmation falls below target − 15%: keep training
    (100.0, 90.0, True, False),   # inside the band
    (100.0, 130.0, True, True),   # above it: stop, flagged
    (100.0, None, False, None),   # the evaluation itself is below target − 15%: no confirmation
])
def test_sac_stopping_band_with_confirmation(tmp_path, monkeypatch, target, confirmed, stops, overshoot):
    from torchrl_mlirl.evaluation import EvalResult
    from torchrl_mlirl.trainers import sac as sac_mod

    calls = []

    def fake_eval(env, policy, n, deterministic, max_steps):
        calls.append(n)
        return EvalResult([confirmed] * n, [10] * n)

    monkeypatch.setattr(sac_mod, "evaluate_policy", fake_eval)
    cfg = OnlineSACConfig(target_return=target, confirm_episodes=7, num_cells=(8,))
    trainer = sac_mod.OnlineSACTrainer("hopper", cfg, tmp_path, logger=None)
    ev = {}
    score = 95.0 if confirmed is not None else 84.0
    assert trainer._check_target(ev, score) is stops
    assert calls == ([7] if confirmed is not None else [])
    if confirmed is not None:
        assert ev["confirmed_return"] == confirmed and ev["confirmed_episodes"] == 7
    assert ev.get("overshoot") is overshoot
