"""CLARE: its data weights and reward loss by hand, and the trainer's CLARE reward phase (no true-reward leak,
exact resume, the CLI method)."""

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from test_trainer import TINY, params

from conftest import clean_and_poisoned, killed_at
from torchrl_mlirl.config import load_config, run_config
from torchrl_mlirl.objectives import CLARERewardLoss, clare_weights
from torchrl_mlirl.trainers import MLIRLTrainer


# ----------------------------------------------------------------------------------------------- the weights
def test_weights_by_hand():
    # D: 6 dataset pairs then 4 expert pairs; normalised uncertainty ū = u / 2
    u = torch.tensor([0.2, 0.4, 1.2, 1.8, 2.0, 0.6, 0.1, 1.4, 1.6, 0.8])
    is_expert = torch.tensor([False] * 6 + [True] * 4)
    beta, z = clare_weights(u, is_expert, threshold=0.5)
    # certain (ū < 0.5): rows 0, 1, 5, 6, 9 → n_D↓ = 5; uncertain experts: rows 7, 8 → n_E↑ = 2; |D|/|D_E| = 2.5
    expected = torch.tensor([2.5 * 2 / 5, 1.0, 0.0, 0.0, 0.0, 1.0, 1.0, -2.5, -2.5, 1.0])
    assert torch.allclose(beta, expected)
    assert z == pytest.approx(1.0)  # Σ_D β = 0 by construction
    # the positive side of the loss, expert mass + β/|D| per pair, is a distribution: the uncertain experts drop out
    positive = is_expert.float() / 4 + beta / 10
    assert positive.sum() == pytest.approx(1.0) and positive[7] == pytest.approx(0) and (positive >= -1e-7).all()
    # no uncertain expert pair: all weights 0, the plain expert-vs-agent loss
    beta0, z0 = clare_weights(torch.tensor([0.1, 0.2, 1.0, 0.3]), torch.tensor([False, False, False, True]))
    assert (beta0 == 0).all() and z0 == 1.0


@pytest.mark.parametrize("u, is_expert, threshold, msg", [
    ([0.1, float("nan")], [False, True], 0.5, "NaN/inf or negative"),
    ([0.1, -1.0], [False, True], 0.5, "NaN/inf or negative"),
    ([0.1, 0.2], [False, False], 0.5, "no expert pair"),
    ([0.1, 0.2], [False, True], 1.5, r"in \(0, 1\)"),
    ([0.1, 0.2, 0.3], [False, True, True], 0.2, "no pair of D is below"),
    ([0.1, 0.2], [False, True, True], 0.5, "must match"),
])
def test_weights_refuse_bad_input(u, is_expert, threshold, msg):
    with pytest.raises(ValueError, match=msg):
        clare_weights(torch.tensor(u), torch.tensor(is_expert), threshold)


# ----------------------------------------------------------------------------------------------- the loss
class Linear(torch.nn.Module):
    """r(s, a) = w · s, so every expected value below is a closed form."""

    def __init__(self, w):
        super().__init__()
        self.w = torch.nn.Parameter(torch.tensor(w))

    def forward(self, obs, act):
        return (obs * self.w).sum(-1, keepdim=True)


def side(obs, **extra):
    obs = torch.tensor(obs)
    return TensorDict(observation=obs, action=torch.zeros(obs.shape[0], 1), **extra, batch_size=[obs.shape[0]])


def test_loss_by_hand_and_its_gradient_direction():
    reward = TensorDictModule(Linear([1.0, 2.0]), in_keys=["observation", "action"], out_keys=["learned_reward"])
    loss_fn = CLARERewardLoss(reward, normalizer=1.5, reg_coef=0.1)
    td = TensorDict(expert=side([[1.0, 0.0], [0.0, 1.0]]),                     # r = 1, 2
                    agent=side([[2.0, 1.0]]),                                   # r = 4
                    data=side([[1.0, 1.0], [0.0, 0.5]], weight=torch.tensor([2.0, -1.0])))  # r = 3, 1
    out = loss_fn(td)
    # Z·E_agent r − E_D[β r] − E_expert r = 1.5·4 − (2·3 − 1·1)/2 − (1 + 2)/2
    assert out["loss_reward"].item() == pytest.approx(1.5 * 4 - (6 - 1) / 2 - 1.5)
    # c·Z·mean r² over agent ∪ data: 0.1·1.5·(16 + 9 + 1)/3; the expert pairs are not regularised
    assert out["loss_reward_reg"].item() == pytest.approx(0.1 * 1.5 * 26 / 3)
    assert out["reward_gap"].item() == pytest.approx(1.5 - 4)
    assert out["reward_data"].item() == pytest.approx(2.0)
    # one step along −∇: the expert and the positively weighted data pairs gain, the agent's pair loses
    (out["loss_reward"]).backward()
    w = loss_fn.reward_network_params["module", "w"]
    # ∇_w = Z·s_agent − mean(β s_data) − mean(s_expert) = 1.5·[2, 1] − [1, 0.75] − [0.5, 0.5]
    assert torch.allclose(w.grad, torch.tensor([1.5, 0.25]))


def test_loss_refuses_bad_batches():
    reward = TensorDictModule(Linear([1.0, 2.0]), in_keys=["observation", "action"], out_keys=["learned_reward"])
    loss_fn = CLARERewardLoss(reward)
    good = dict(expert=side([[1.0, 0.0]]), agent=side([[2.0, 1.0]]), data=side([[1.0, 1.0]], weight=torch.ones(1)))
    with pytest.raises(KeyError, match="'data' sub-TensorDict"):
        loss_fn(TensorDict(expert=good["expert"], agent=good["agent"]))
    with pytest.raises(KeyError, match=r"data batch lacks \['weight'\]"):
        loss_fn(TensorDict(**{**good, "data": side([[1.0, 1.0]])}))
    with pytest.raises(ValueError, match="agent observation holds NaN"):
        loss_fn(TensorDict(**{**good, "agent": side([[float("nan"), 1.0]])}))
    with pytest.raises(ValueError, match="must be flat"):
        loss_fn(TensorDict(**{**good, "expert": good["expert"].unsqueeze(0)}))
    # keys are configurable, TorchRL style
    loss_fn.set_keys(weight="beta")
    assert ("data", "beta") in loss_fn.in_keys
    assert "loss_reward" in loss_fn(TensorDict(**{**good, "data": side([[1.0, 1.0]], beta=torch.ones(1))})).keys()


# ----------------------------------------------------------------------------------------------- the trainer
CLARE = dict(method="clare", clare_batch_size=128, clare_threshold=0.985)  # the tiny model's ū lies in [0.96, 1]


def make(parts, workdir, data=None, **over):
    d, demos, wm = parts
    cfg = load_config("hopper", "medium-expert", overrides={**TINY, **CLARE, **over})
    return MLIRLTrainer(cfg, d if data is None else data, demos, wm, workdir, eval_expert=d[:500])


def test_clare_trains_its_reward_and_names_itself(parts, tmp_path):
    tr = make(parts, tmp_path)
    assert isinstance(tr.reward_loss, CLARERewardLoss)
    n = parts[0].shape[0] + tr._expert_pairs.shape[0]
    assert tr.clare_data.shape == (n,) and tr.clare_stats["pairs"] == n
    assert tr.clare_stats["normalizer"] == pytest.approx(1.0, abs=1e-4)
    before = [p.detach().clone() for p in tr.reward.parameters()]
    s = tr.train()
    tr.close()
    assert s["method"] == "clare" and s["reward_steps"] == 4 and s["clare"]["expert_pairs"] > 0
    assert any(not torch.equal(a, b) for a, b in zip(before, tr.reward.parameters()))
    assert (tmp_path / "clare" / "scalars" / "loss_reward_reg.csv").exists()


def test_clare_never_reads_the_true_reward(parts, tmp_path):
    clean, poisoned = clean_and_poisoned(make, parts, tmp_path)
    for a, b in zip(params(clean), params(poisoned)):
        assert torch.equal(a, b)
    assert set(poisoned.clare_data.keys()) == {"observation", "action", "weight"}


def test_clare_resumes_exactly(parts, tmp_path):
    ref = make(parts, tmp_path / "ref", seed=3)
    ref.train()
    ref.close()
    killed_at(make(parts, tmp_path / "run", seed=3), 20)  # in iteration 3; the last checkpoint is iteration 2
    resumed = make(parts, tmp_path / "run", seed=3)
    assert resumed.state["iteration"] == 2
    resumed.train()
    resumed.close()
    for a, b in zip(params(ref), params(resumed)):
        assert torch.allclose(a, b, atol=1e-6)


def test_clare_method_settings(parts, tmp_path):
    cfg = run_config("clare", "hopper", "medium-expert", seed=2, overrides={"reward_every": 3})
    assert (cfg.method, cfg.reward_lr, cfg.reward_weight_decay, cfg.reward_every) == ("clare", 5e-5, 1e-5, 3)
    assert cfg.penalty_coef == 0.0  # CLARE's conservatism is in its reward: no penalty in the policy phase
    hc = run_config("clare", "halfcheetah", "medium-expert", seed=0)
    assert load_config("halfcheetah", "medium-expert").reward_std == 5.0 and hc.reward_std is None  # its own scale
    assert cfg.horizon == load_config("hopper", "medium-expert").horizon  # the cell's policy phase, as ML-IRL's
    with pytest.raises(ValueError, match="method must be one of .*, got 'gail'"):
        make(parts, tmp_path, method="gail")


def test_cli_method_clare(hopper_random, tmp_path):
    """``--method clare`` runs end to end, shares ML-IRL's world-model file (no reward head) and names its files."""
    import json
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))
    import train_mlirl
    from test_scripts import TINY as CLI_TINY

    from torchrl_mlirl.data import ExpertDemos
    from torchrl_mlirl.data.build import write_dataset

    data = tmp_path / "data" / "hopper" / "medium-expert"
    write_dataset(hopper_random[:3000], data, {"task": "hopper"})
    ExpertDemos.from_transitions(hopper_random[3000:], num_trajectories=3).save(tmp_path / "demos.pt")
    common = ["--task", "hopper", "--dataset", str(data), "--demos", str(tmp_path / "demos.pt"), "--num-demos", "2",
              "--results-dir", str(tmp_path / "results"), "--set", *CLI_TINY, "clare_threshold=0.999"]
    for method in ("mlirl", "clare"):
        assert train_mlirl.main([*common[:-len(CLI_TINY) - 2], "--method", method, "--workdir",
                                 str(tmp_path / method), *common[-len(CLI_TINY) - 2:]]) == 0
    s = json.loads((tmp_path / "results" / "hopper-medium-expert-clare-d2-s0.json").read_text())
    assert s["method"] == "clare" and s["config"]["method"] == "clare" and s["reward_steps"] == 1
    assert s["clare"]["pairs"] == 3000 + sum(ExpertDemos.load(tmp_path / "demos.pt").split(2)[0].lengths.tolist())
    assert len(list((data.parent / "world_models").glob("*E3-*[0-9a-f].pt"))) == 1  # one fit for both methods


def test_a_checkpoint_from_before_clare_still_resumes(parts, tmp_path):
    """Checkpoints written before the CLARE fields existed hold no ``clare_*`` and name the method and the dataset
    type by their old fields (``reward_source``, ``dataset``): they resume (the missing fields count as their
    defaults, the old names are read as the new), while a changed setting is still refused."""
    from torchrl_mlirl.checkpoint import atomic_save, safe_load

    d, demos, wm = parts
    cfg = load_config("hopper", "medium-expert", overrides={**TINY, "num_iters": 2})
    tr = MLIRLTrainer(cfg, d, demos, wm, tmp_path)
    tr.train()
    tr.close()
    ck = safe_load(tmp_path / "checkpoint.pt")
    old = {k: v for k, v in ck["config"].items() if k not in ("method", "dataset_type") and not k.startswith("clare_")}
    ck["config"] = {**old, "reward_source": "learned", "dataset": ck["config"]["dataset_type"]}
    ck["reward_env_rng"] = ck.pop("agent_env_rng")  # and the rollout env's RNG under its old name
    atomic_save(ck, tmp_path / "checkpoint.pt")
    longer = load_config("hopper", "medium-expert", overrides={**TINY, "num_iters": 3})
    resumed = MLIRLTrainer(longer, d, demos, wm, tmp_path)
    assert resumed.state["iteration"] == 2
    resumed.close()
    with pytest.raises(ValueError, match="method: 'mlirl' there, 'clare' now"):
        MLIRLTrainer(load_config("hopper", "medium-expert", overrides={**TINY, **CLARE}), d, demos, wm, tmp_path)
