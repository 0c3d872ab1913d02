"""Demos read from data (issue #18): ``--demos`` takes a saved demos file or any dataset ``load_transitions``
reads, split at its episode ends; episodes of any length count when they end terminated or truncated."""

import json
import math
import sys
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict
from test_data import write_d4rl_cache
from test_data import write_d4rl_hdf5 as write_hdf5

from torchrl_mlirl.data import ExpertDemos
from torchrl_mlirl.data.build import write_dataset

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))

# Hopper-sized episodes: (length, how it ends); step rewards of episode k are k + 1 (return (k + 1) * length)
SPECS = [(37, "truncated"), (120, "terminated"), (60, "terminated"), (25, None)]  # the last one is cut


def episodes_td(specs, obs_dim=11, rewards=True, seed=0) -> TensorDict:
    """A canonical TED stream of random-walk episodes (next observation = the following observation)."""
    g = torch.Generator().manual_seed(seed)
    parts = []
    for k, (n, end) in enumerate(specs):
        s = torch.randn(1, obs_dim, generator=g) + 0.1 * torch.randn(n + 1, obs_dim, generator=g).cumsum(0)
        term, trunc = torch.zeros(n, 1, dtype=torch.bool), torch.zeros(n, 1, dtype=torch.bool)
        term[-1], trunc[-1] = end == "terminated", end == "truncated"
        nxt = {"observation": s[1:], "terminated": term, "truncated": trunc, "done": term | trunc}
        if rewards:
            nxt["reward"] = torch.full((n, 1), float(k + 1))
        parts.append(TensorDict({"observation": s[:-1], "action": torch.rand(n, 3, generator=g) * 2 - 1,
                                 "episode": torch.full((n,), k), "next": nxt}, batch_size=[n]))
    return torch.cat(parts)


def write_minari(tmp_path, monkeypatch, td, dataset_id):
    """A local Minari dataset, converted once into torchrl's cache under ``tmp_path / "root"``."""
    from minari import create_dataset_from_buffers
    from minari.data_collector import EpisodeBuffer

    from torchrl_mlirl.data.datasets import load_transitions

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari_src"))
    buffers = []
    for k in td["episode"].unique().tolist():
        sl = td[td["episode"] == k]
        obs = torch.cat([sl["observation"], sl["next", "observation"][-1:]]).double().numpy()
        buffers.append(EpisodeBuffer(id=k, seed=k, observations=obs, actions=sl["action"].numpy(),
                                     rewards=sl["next", "reward"].squeeze(-1).double().numpy(),
                                     terminations=sl["next", "terminated"].squeeze(-1).numpy(),
                                     truncations=sl["next", "truncated"].squeeze(-1).numpy(), infos={}))
    create_dataset_from_buffers(dataset_id=dataset_id, buffer=buffers, env="Hopper-v5", algorithm_name="test",
                                author="test", author_email="t@example.org",
                                code_permalink="https://example.org", data_format="hdf5")
    load_transitions(f"minari:{dataset_id}", root=tmp_path / "root", download=False,
                     load_from_local_minari=True)


def make_source(kind, td, tmp_path, monkeypatch):
    """Write ``td`` as a ``kind`` source; returns the ``--demos`` value and the extra CLI arguments."""
    if kind == "pt":
        ExpertDemos.from_transitions(td).save(tmp_path / "demos.pt")
        return str(tmp_path / "demos.pt"), []
    if kind == "local":
        write_dataset(td, tmp_path / "ds", {"task": "hopper"})
        return str(tmp_path / "ds"), []
    if kind in ("hdf5", "hdf5-no-next"):
        write_hdf5(tmp_path / "demos.hdf5", td, with_next=kind == "hdf5")
        return str(tmp_path / "demos.hdf5"), []
    if kind == "d4rl":
        (tmp_path / "root").mkdir()
        write_d4rl_cache(tmp_path / "root", "hopper-demo-v2", td)
        return "d4rl:hopper-demo-v2", ["--dataset-root", str(tmp_path / "root")]
    pytest.importorskip("minari")
    write_minari(tmp_path, monkeypatch, td, "mujoco/hopper/demo-v0")
    return "minari:mujoco/hopper/demo-v0", ["--dataset-root", str(tmp_path / "root")]


def load_demos(*args):
    import train_mlirl

    return train_mlirl.load_demos(train_mlirl.build_parser().parse_args(["--task", "hopper", *args]))


# The three complete episodes as each source gives them: (lengths, terminated). The D4RL loaders drop done
# steps whose next state is unknown: d4rl: its time-outs, a .hdf5 file without next_observations every done
# step (the episode then ends one step early, truncated).
FULL = ([37, 120, 60], [False, True, True])
EXPECTED = {"pt": FULL, "local": FULL, "hdf5": FULL, "minari": FULL,
            "hdf5-no-next": ([36, 119, 59], [False, False, False]),
            "d4rl": ([36, 120, 60], [False, True, True])}


@pytest.mark.parametrize("kind", list(EXPECTED))
def test_each_source_gives_its_complete_episodes(kind, tmp_path, monkeypatch):
    td = episodes_td(SPECS)
    source, extra = make_source(kind, td, tmp_path, monkeypatch)
    lengths, terminated = EXPECTED[kind]
    demos, held = load_demos("--demos", source, "--num-demos", "2", "--heldout-demos", "2", *extra)
    # the first two complete episodes (37 truncated, 120 terminated); the cut 25-step tail is skipped
    assert demos.lengths.tolist() == lengths[:2] and demos.terminated.tolist() == terminated[:2]
    assert demos.returns.tolist() == [1.0 * lengths[0], 2.0 * lengths[1]]  # the dataset's own rewards
    assert demos.has_returns and demos.mean_return == pytest.approx((lengths[0] + 2 * lengths[1]) / 2)
    assert torch.allclose(demos.initial_states(), td["observation"][[0, 37]], atol=1e-6)
    assert torch.allclose(demos.data["action"][1, :lengths[1]], td["action"][37 : 37 + lengths[1]])
    # held out: the only complete episode left (the third), its transitions with their rewards
    assert held.shape == (lengths[2],) and bool((held["next", "reward"] == 3.0).all())
    assert torch.allclose(held["observation"], td["observation"][157 : 157 + lengths[2]], atol=1e-6)


def test_num_demos_takes_the_first_n_and_the_heldout_the_next(tmp_path):
    td = episodes_td(SPECS)
    write_dataset(td, tmp_path / "ds", {"task": "hopper"})
    demos, held = load_demos("--demos", str(tmp_path / "ds"), "--num-demos", "1", "--heldout-demos", "1")
    assert demos.lengths.tolist() == [37] and demos.mean_return == 37.0
    assert held.shape == (120,) and bool((held["next", "reward"] == 2.0).all())
    assert bool(held["next", "terminated"][-1]) and int(held["next", "terminated"].sum()) == 1
    demos, held = load_demos("--demos", str(tmp_path / "ds"), "--num-demos", "1", "--heldout-demos", "5")
    assert held.shape == (180,)  # up to --heldout-demos: the two complete episodes there are
    demos, held = load_demos("--demos", str(tmp_path / "ds"), "--num-demos", "3", "--heldout-demos", "2")
    assert demos.lengths.tolist() == [37, 120, 60] and held is None
    demos, held = load_demos("--demos", str(tmp_path / "ds"), "--num-demos", "2", "--heldout-demos", "0")
    assert demos.lengths.tolist() == [37, 120] and held is None


def test_any_length_counts_and_a_cut_last_episode_does_not():
    # truncated or terminated, short or long, mid-stream: complete; no 1000-step limit
    td = episodes_td([(37, "terminated"), (20, "truncated"), (50, "truncated"), (15, None)])
    demos = ExpertDemos.from_transitions(td)
    assert demos.lengths.tolist() == [37, 20, 50] and demos.terminated.tolist() == [True, False, False]
    # without an episode key the boundaries come from done = terminated | truncated
    assert ExpertDemos.from_transitions(td.exclude("episode")).lengths.tolist() == [37, 20, 50]
    # a last episode truncated short of the longest is a cut (data.build flags its cut truncated) ...
    td = episodes_td([(37, "terminated"), (50, "truncated"), (20, "truncated")])
    assert ExpertDemos.from_transitions(td).lengths.tolist() == [37, 50]
    assert ExpertDemos.from_transitions(td, complete_only=False).lengths.tolist() == [37, 50, 20]
    # ... one that reaches the longest length ends at the horizon; so does a terminated one of any length
    td = episodes_td([(37, "terminated"), (50, "truncated"), (50, "truncated"), (5, "terminated")])
    assert ExpertDemos.from_transitions(td).lengths.tolist() == [37, 50, 50, 5]
    assert ExpertDemos.from_transitions(td, 2).lengths.tolist() == [37, 50]


def test_too_few_complete_episodes_name_the_source_and_the_counts(tmp_path):
    write_dataset(episodes_td([(30, None)]), tmp_path / "cut", {"task": "hopper"})
    msg = (rf"--demos: {tmp_path / 'cut'} holds 0 complete episodes \(1 incomplete, cut by the end of the "
           rf"data\), 2 asked: an episode is complete when it ends terminated or truncated")
    with pytest.raises(SystemExit, match=msg):
        load_demos("--demos", str(tmp_path / "cut"), "--num-demos", "2")
    write_hdf5(tmp_path / "d.hdf5", episodes_td(SPECS))
    msg = rf"{tmp_path / 'd.hdf5'} holds 3 complete episodes \(1 incomplete, cut by the end of the data\), 4 "
    with pytest.raises(SystemExit, match=msg + "asked$"):
        load_demos("--demos", str(tmp_path / "d.hdf5"), "--num-demos", "4")
    with pytest.raises(ValueError, match=r"the dataset holds 3 complete episodes \(1 incomp.*\), 5 asked"):
        ExpertDemos.from_transitions(episodes_td(SPECS), 5)
    ExpertDemos.from_transitions(episodes_td(SPECS)).save(tmp_path / "d.pt")
    with pytest.raises(SystemExit, match=rf"--demos: {tmp_path / 'd.pt'} holds 3 trajectories, 4 asked"):
        load_demos("--demos", str(tmp_path / "d.pt"), "--num-demos", "4")


@pytest.mark.parametrize("kind", ["local", "hdf5", "pt"])
def test_a_source_of_another_task_is_refused(kind, tmp_path, monkeypatch):
    source, _ = make_source(kind, episodes_td(SPECS), tmp_path, monkeypatch)
    msg = rf"--demos: {source}: observation dim is 11, but the env for walker2d has 17"
    with pytest.raises(SystemExit, match=msg):
        load_demos("--task", "walker2d", "--demos", source)


def test_reward_free_demos_train_without_a_demonstrator_return(tmp_path, capsys):
    import train_mlirl

    write_dataset(episodes_td(SPECS, rewards=False), tmp_path / "ds", {"task": "hopper"})
    demos, held = load_demos("--demos", str(tmp_path / "ds"), "--num-demos", "2")
    assert demos.lengths.tolist() == [37, 120]
    assert not demos.has_returns and math.isnan(demos.mean_return) and held is None  # no reward metric
    out = capsys.readouterr().out
    assert "carry no rewards (NaN)" in out and "demonstrator's return is NaN" in out
    # a partly reward-free set has no demonstrator return either (never a mean over some demos)
    td = episodes_td(SPECS)
    td["next", "reward"][:37] = float("nan")
    assert math.isnan(ExpertDemos.from_transitions(td).mean_return)
    assert ExpertDemos.from_transitions(td[37:]).mean_return == pytest.approx((240 + 180) / 2)
    # training runs on them; the summary says the demonstrator's return is unknown
    args = ["--task", "hopper", "--method", "bc", "--demos", str(tmp_path / "ds"), "--num-demos", "2",
            "--workdir", str(tmp_path / "run"), "--set", "num_steps=10", "eval_every=10", "eval_episodes=1",
            "num_cells=[16,16]"]
    assert train_mlirl.main(args) == 0
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["num_demos"] == 2 and math.isnan(summary["demonstrator_return"])
    assert math.isfinite(summary["final_return"])
