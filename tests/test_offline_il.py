import pytest
import torch

from torchrl_mlirl.data import ExpertDemos
from torchrl_mlirl.trainers import OfflineILConfig, OfflineILTrainer


def tiny(method, **kw):
    return OfflineILConfig(**{"task": "hopper", "method": method, "num_steps": 40, "eval_every": 20,
                              "eval_episodes": 1, "num_cells": (32, 32), "batch_size": 64, "logger": "", **kw})


@pytest.mark.parametrize("method", ["iqlearn", "valuedice"])
def test_offline_il_trains_resumes_and_ignores_the_dataset_reward(method, hopper_random, tmp_path):
    demos = ExpertDemos.from_transitions(hopper_random, num_trajectories=3)
    assert demos.transitions()["next", "terminated"].sum() == int(demos.terminated.sum())  # falls end in termination
    tr = OfflineILTrainer(tiny(method), hopper_random, demos, tmp_path / "a")
    before = [p.detach().clone() for p in tr.loss.parameters()]
    s = tr.train()
    assert s["method"] == method and s["gradient_steps"] == 40 and len(s["curve"]) == 2
    assert s["reward_pearson"] is None and s["final_return"] is not None
    assert all(not torch.equal(a, b) for a, b in zip(before, tr.loss.parameters()))
    # resume: the counters continue from the checkpoint
    more = OfflineILTrainer(OfflineILConfig(**{**tiny(method).__dict__, "num_steps": 60}), hopper_random, demos,
                            tmp_path / "a")
    assert more.state["steps"] == 40
    assert more.train()["gradient_steps"] == 60
    # a poisoned true reward changes nothing (it never enters the buffers)
    poisoned = hopper_random.clone()
    poisoned["next", "reward"] = torch.full_like(poisoned["next", "reward"], 1e6)
    runs = []
    for name, data in (("clean", hopper_random), ("poisoned", poisoned)):
        torch.manual_seed(0)
        t = OfflineILTrainer(tiny(method, seed=3), data, demos, tmp_path / name)
        t.train()
        runs.append(list(t.loss.parameters()))
    assert all(torch.equal(a, b) for a, b in zip(*runs))


def test_offline_il_rejects_bad_input(hopper_random, tmp_path):
    demos = ExpertDemos.from_transitions(hopper_random, num_trajectories=2)
    with pytest.raises(ValueError, match="method must be one of"):
        OfflineILTrainer(tiny("gail"), hopper_random, demos, tmp_path)
    with pytest.raises(ValueError, match="walker2d"):
        OfflineILTrainer(OfflineILConfig(task="walker2d"), hopper_random, demos, tmp_path)


def test_learning_rates_default_to_each_papers(hopper_random, tmp_path):
    assert (OfflineILConfig(method="valuedice").actor_lr, OfflineILConfig(method="valuedice").critic_lr) == (1e-5, 1e-3)
    assert (OfflineILConfig(method="iqlearn").actor_lr, OfflineILConfig(method="iqlearn").critic_lr) == (3e-5, 3e-4)
    demos = ExpertDemos.from_transitions(hopper_random, num_trajectories=2)
    t = OfflineILTrainer(tiny("valuedice", actor_lr=2e-4), hopper_random, demos, tmp_path)
    assert [g["lr"] for g in t.optim.param_groups] == [2e-4, 1e-3]


def test_valuedice_on_the_demos_alone(hopper_random, tmp_path):
    """``valuedice_demos`` (the paper's ValueDICE): both sides from the demos, no dataset read; its run is named so."""
    from torchrl_mlirl.config import run_config

    demos = ExpertDemos.from_transitions(hopper_random, num_trajectories=3)
    small = {"num_steps": 40, "eval_every": 20, "eval_episodes": 1, "num_cells": (32, 32), "batch_size": 64,
             "logger": ""}
    cfg = run_config("valuedice_demos", "hopper", "medium", seed=1, overrides=small)
    assert (cfg.method, cfg.policy_data, cfg.dataset_type, cfg.seed) == ("valuedice", "demos", "medium", 1)
    tr = OfflineILTrainer(cfg, None, demos, tmp_path)
    n = len(demos.transitions())
    assert len(tr.data_buffer) == len(tr.expert_buffer) == n  # the replay side is the demos
    assert torch.equal(tr.data_buffer[:n]["observation"], tr.expert_buffer[:n]["observation"])
    s = tr.train()
    assert s["method"] == "valuedice_demos" and s["gradient_steps"] == 40
    with pytest.raises(ValueError, match="needs the dataset's transitions"):
        OfflineILTrainer(tiny("valuedice"), None, demos, tmp_path / "b")
    with pytest.raises(ValueError, match="policy_data must be"):
        tiny("valuedice", policy_data="replay")


@pytest.mark.parametrize("method", ["bc", "iqlearn"])
def test_obs_norm_standardises_by_the_demos_and_the_saved_actor_keeps_it(method, hopper_random, tmp_path):
    """``obs_norm`` (BC's default): the actor's and critic's networks see ``(s − demo mean) / (demo std + 1e-3)``;
    the actor takes raw observations, and ``load_actor`` of the checkpoint gives the same actions (the statistics
    are saved)."""
    from tensordict import TensorDict
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    from torchrl_mlirl.evaluation import load_actor
    from torchrl_mlirl.modules import Standardized, observation_stats
    from torchrl_mlirl.trainers import BCConfig, BCTrainer

    demos = ExpertDemos.from_transitions(hopper_random, num_trajectories=3)
    if method == "bc":  # BC's default (measured: benchmarks/results/ against earlier/bc_raw/)
        tr = BCTrainer(BCConfig(task="hopper", num_steps=20, eval_every=20, eval_episodes=1, num_cells=(32, 32),
                                logger=""), demos, tmp_path)
        assert not isinstance(BCTrainer(BCConfig(task="hopper", num_cells=(32, 32), logger="", obs_norm=False), demos,
                                        tmp_path / "raw").actor.module[0].module, Standardized)
    else:
        tr = OfflineILTrainer(tiny(method, num_steps=20, eval_every=20, obs_norm=True), hopper_random, demos, tmp_path)
    obs = demos.transitions()["observation"]
    std = obs.double().std(0, unbiased=False).float() + 1e-3
    net = tr.actor.module[0].module
    assert isinstance(net, Standardized)
    torch.testing.assert_close(net.loc, obs.mean(0), atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(net.scale, std, atol=1e-5, rtol=1e-5)
    # the network behind the standardiser sees standardised inputs
    x = obs[:5]
    torch.testing.assert_close(net(x), net.net((x - obs.mean(0)) / std), atol=1e-5, rtol=1e-4)
    if method != "bc":
        critic = tr.loss.qvalue_network if method == "iqlearn" else tr.loss.nu_network
        assert isinstance(critic.module, Standardized)
        assert torch.equal(critic.module.loc[obs.shape[-1]:], torch.zeros(3))  # actions are left raw
    tr.train()
    torch.testing.assert_close(net.loc, obs.mean(0), atol=1e-5, rtol=1e-5)  # fixed: the optimiser leaves it alone
    actor, config = load_actor(tmp_path)
    assert config["obs_norm"] is True
    td = TensorDict(observation=obs[:7], batch_size=[7])
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        torch.testing.assert_close(actor(td.clone())["action"], tr.actor(td.clone())["action"])
    with pytest.raises(ValueError, match="NaN"):
        observation_stats(torch.full((4, 11), float("nan")))
    with pytest.raises(ValueError, match="scale"):
        Standardized(torch.nn.Identity(), torch.zeros(3), torch.zeros(3))


def test_iqlearn_target_critic_is_polyak_averaged_and_resumes(hopper_random, tmp_path):
    """``target_tau``: IQ-Learn's V(s') target critic trails the live one by Polyak steps and is checkpointed."""
    demos = ExpertDemos.from_transitions(hopper_random, num_trajectories=3)
    tr = OfflineILTrainer(tiny("iqlearn", num_steps=20, eval_every=20, target_tau=0.1), hopper_random, demos,
                          tmp_path)
    start = tr.loss.target_qvalue_network_params.clone()
    assert (start == tr.loss.qvalue_network_params).all()
    tr.train()
    live, target = tr.loss.qvalue_network_params, tr.loss.target_qvalue_network_params
    assert not (target == start).all() and not (target == live).all()  # moved, and trails
    def flat(td):
        return torch.cat([v.detach().flatten() for v in td.values(True, True)])

    assert (flat(target) - flat(live)).norm() < (flat(start) - flat(live)).norm()  # drawn towards the live critic
    more = OfflineILTrainer(tiny("iqlearn", num_steps=20, eval_every=20, target_tau=0.1), hopper_random, demos,
                            tmp_path)
    assert (more.loss.target_qvalue_network_params == target).all()
    with pytest.raises(ValueError, match="target_tau is IQ-Learn's"):
        tiny("valuedice", target_tau=0.005)
    with pytest.raises(ValueError, match="target_tau"):
        tiny("iqlearn", target_tau=0.0)
