import pytest
import torch
from tensordict import TensorDict

from torchrl_mlirl.envs import LearnedReward
from torchrl_mlirl.modules import make_reward_model
from torchrl_mlirl.objectives import MLIRLRewardLoss


def side(shape, shift, seed):
    g = torch.Generator().manual_seed(seed)
    return TensorDict(observation=torch.randn(*shape, 11, generator=g) + shift,
                      action=torch.rand(*shape, 3, generator=g) * 2 - 1, batch_size=shape)


def test_step_raises_expert_reward_relative_to_agent():
    torch.manual_seed(0)
    reward = make_reward_model(11, 3)
    loss_fn = MLIRLRewardLoss(reward)
    td = TensorDict(expert=side((128,), 0.5, 0), agent=side((96,), -0.5, 1))
    before = loss_fn(td)
    opt = torch.optim.SGD(loss_fn.parameters(), lr=1e-2)
    before["loss_reward"].backward()
    opt.step()
    after = loss_fn(td)
    assert after["reward_gap"] > before["reward_gap"]
    assert after["reward_expert"] - before["reward_expert"] > after["reward_agent"] - before["reward_agent"]


def test_gradient_is_expert_minus_agent_mean_gradient():
    reward = make_reward_model(11, 3)
    loss_fn = MLIRLRewardLoss(reward)
    e, a = side((20,), 0.0, 0), side((30,), 0.0, 1)
    loss_fn(TensorDict(expert=e, agent=a))["loss_reward"].backward()
    got = [p.grad.clone() for p in loss_fn.parameters()]
    # By hand: ∇[mean r(agent) − mean r(expert)] on the original module.
    reward.zero_grad()
    (reward(a.copy())["learned_reward"].mean() - reward(e.copy())["learned_reward"].mean()).backward()
    want = [p.grad for p in reward.parameters()]
    for g, w in zip(got, want):
        assert torch.allclose(g, w, atol=1e-6)


def test_trajectory_estimator_with_variable_lengths():
    reward = make_reward_model(11, 3)
    loss_fn = MLIRLRewardLoss(reward, estimator="trajectory", gamma=0.9)
    e, a = side((3, 5), 0.0, 0), side((2, 5), 0.0, 1)
    e["mask"] = torch.tensor([[1, 1, 1, 1, 1], [1, 1, 0, 0, 0], [1, 1, 1, 0, 0]], dtype=torch.bool)
    a["mask"] = torch.tensor([[1, 1, 1, 1, 0], [1, 0, 0, 0, 0]], dtype=torch.bool)
    out = loss_fn(TensorDict(expert=e, agent=a))
    with torch.no_grad():
        disc = 0.9 ** torch.arange(5.0)

        def h(s):
            r = reward(s.copy())["learned_reward"].squeeze(-1)
            return (r * s["mask"] * disc).sum(-1).mean()

        assert out["loss_reward"].item() == pytest.approx((h(a) - h(e)).item(), rel=1e-5)
    with pytest.raises(ValueError, match=r"\[N, T\]"):
        loss_fn(TensorDict(expert=side((4,), 0, 0), agent=side((4,), 0, 1)))


def test_mean_estimator_respects_mask():
    reward = make_reward_model(11, 3)
    loss_fn = MLIRLRewardLoss(reward)
    e, a = side((10,), 0.0, 0), side((10,), 0.0, 1)
    a["mask"] = torch.arange(10) < 4
    out = loss_fn(TensorDict(expert=e, agent=a))
    with torch.no_grad():
        want = reward(a[:4].copy())["learned_reward"].mean() - reward(e.copy())["learned_reward"].mean()
    assert out["loss_reward"].item() == pytest.approx(want.item(), rel=1e-5)


def test_regularisers_are_separate_loss_terms():
    loss_fn = MLIRLRewardLoss(make_reward_model(11, 3), l2_coef=0.5, grad_penalty_coef=2.0)
    out = loss_fn(TensorDict(expert=side((16,), 0, 0), agent=side((16,), 0, 1)))
    assert out["loss_reward_l2"] > 0 and out["loss_reward_gp"] > 0
    sum(v for k, v in out.items() if k.startswith("loss_")).backward()
    assert all(p.grad is not None for p in loss_fn.parameters())


def test_parameters_shared_with_learned_reward_transform():
    reward = make_reward_model(11, 3)
    transform = LearnedReward(reward)
    loss_fn = MLIRLRewardLoss(reward)
    td = TensorDict(expert=side((64,), 1.0, 0), agent=side((64,), -1.0, 1))
    probe = side((8,), 0.0, 2)
    probe["next"] = TensorDict(reward=torch.zeros(8, 1), batch_size=[8])
    r0 = transform(probe.clone())["next", "reward"].clone()
    opt = torch.optim.Adam(loss_fn.parameters(), lr=1e-2)
    for _ in range(3):
        opt.zero_grad()
        loss_fn(td)["loss_reward"].backward()
        opt.step()
    r1 = transform(probe.clone())["next", "reward"]
    assert not torch.allclose(r0, r1)


def test_set_keys_and_errors():
    reward = make_reward_model(11, 3)
    loss_fn = MLIRLRewardLoss(reward)
    loss_fn.set_keys(expert="demo", agent="policy")
    assert ("demo", "observation") in loss_fn.in_keys
    out = loss_fn(TensorDict(demo=side((4,), 0, 0), policy=side((4,), 0, 1)))
    assert "loss_reward" in out.keys()
    with pytest.raises(KeyError, match="'expert' sub-TensorDict"):
        loss_fn(TensorDict(policy=side((4,), 0, 1)))
    bad = side((4,), 0, 0)
    bad["observation"][0, 0] = float("nan")
    with pytest.raises(ValueError, match="NaN"):
        loss_fn(TensorDict(demo=bad, policy=side((4,), 0, 1)))
    with pytest.raises(KeyError, match="lacks"):
        loss_fn(TensorDict(demo=side((4,), 0, 0).exclude("action"), policy=side((4,), 0, 1)))
    with pytest.raises(ValueError, match="estimator"):
        MLIRLRewardLoss(reward, estimator="sum")


def test_softplus_output_is_positive_and_trains():
    reward = make_reward_model(11, 3, output_activation="softplus")
    loss_fn = MLIRLRewardLoss(reward)
    td = TensorDict(expert=side((64,), 1.0, 0), agent=side((64,), -1.0, 1))
    opt = torch.optim.Adam(loss_fn.parameters(), lr=1e-2)
    gap0 = loss_fn(td)["reward_gap"]
    for _ in range(20):
        opt.zero_grad()
        loss_fn(td)["loss_reward"].backward()
        opt.step()
    out = loss_fn(td)
    assert out["reward_gap"] > gap0 and out["reward_agent"] >= 0
    assert (reward(side((100,), -3.0, 5))["learned_reward"] >= 0).all()
    with pytest.raises(ValueError, match="output_activation"):
        make_reward_model(11, 3, output_activation="relu")
