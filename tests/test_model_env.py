from types import SimpleNamespace

import pytest
import torch
from torchrl.collectors import Collector
from torchrl.envs import Compose, StepCounter, TransformedEnv
from torchrl.envs.utils import check_env_specs

from torchrl_mlirl.envs import EnsembleModelEnv, LearnedReward, UncertaintyPenalty
from torchrl_mlirl.envs.termination import hopper_termination, walker2d_termination
from torchrl_mlirl.modules import GaussianEnsemble, make_reward_model, make_sac_actor


def hopper_starts(n=64):
    s = torch.randn(n, 11) * 0.01
    s[:, 0] = 1.25
    return s


def in_set(x, states):
    """Whether every row of x equals some row of states exactly."""
    return bool(((x[:, None] - states[None]).abs().amax(-1) == 0).any(1).all())


def drifting_model(dz=-0.2, members=3):
    """A model whose mean Δs lowers the height by ``dz`` per step, with tiny noise."""
    m = GaussianEnsemble(11, 3, num_members=members, num_elites=2, hidden=(16,))
    with torch.no_grad():
        for p in m.parameters():
            p.zero_()
        m.mean_head.bias[..., 0] = dz
        m.logvar_head.bias.fill_(-20.0)
        m.max_logvar.fill_(0.5)
        m.min_logvar.fill_(-20.0)
    return m


def test_check_env_specs_alone_and_wrapped():
    model = GaussianEnsemble(11, 3, num_members=3, num_elites=2, hidden=(16,))
    env = EnsembleModelEnv(model, hopper_starts(), [8], termination="hopper", member_stats=True)
    check_env_specs(env)
    wrapped = TransformedEnv(env, Compose(LearnedReward(make_reward_model(11, 3)),
                                          UncertaintyPenalty("ensemble_var", 0.5), StepCounter(5)))
    check_env_specs(wrapped)


def test_reset_draws_from_start_states_and_set_state():
    starts = hopper_starts(10)
    env = EnsembleModelEnv(drifting_model(), starts, [32], termination="hopper", seed=0)
    obs = env.reset()["observation"]
    assert in_set(obs, starts)
    given = hopper_starts(32) + 5.0
    from tensordict import TensorDict
    out = env.reset(TensorDict(observation=given, batch_size=[32]), set_state=True)
    assert torch.equal(out["observation"], given)


def test_rollouts_terminate_where_termination_fn_says():
    env = EnsembleModelEnv(drifting_model(dz=-0.2), hopper_starts(), [16], termination="hopper", seed=0)
    td = env.rollout(3, break_when_any_done=False)
    z = td["next", "observation"][..., 0]
    assert torch.allclose(z[:, 0], torch.full((16,), 1.05), atol=1e-2)
    # height 1.25 → 1.05 → 0.85 → 0.65: the third step ends every rollout (z < 0.7), not earlier.
    assert torch.equal(td["next", "terminated"].squeeze(-1), torch.tensor([[False, False, True]] * 16))
    assert torch.equal(td["next", "terminated"], hopper_termination(td["next", "observation"]))


def test_termination_matches_on_random_model_and_walker():
    torch.manual_seed(0)
    model = GaussianEnsemble(17, 6, num_members=3, num_elites=2, hidden=(16,))
    starts = torch.randn(64, 17) * 0.3
    starts[:, 0] = 1.2
    env = EnsembleModelEnv(model, starts, [64], termination="walker2d", seed=1)
    td = env.rollout(6, break_when_any_done=False)
    assert torch.equal(td["next", "terminated"], walker2d_termination(td["next", "observation"]))
    assert td["next", "terminated"].any() and not td["next", "terminated"].all()


def disagreeing_model(dz_per_member):
    """``drifting_model`` with each member's own height step; elites are members 0 and 1."""
    m = drifting_model(members=len(dz_per_member))
    with torch.no_grad():
        for i, dz in enumerate(dz_per_member):
            m.mean_head.bias[i, ..., 0] = dz
    assert m.elites.tolist() == [0, 1]
    return m


@pytest.mark.parametrize("uncertainty_kinds", [(), ("max_aleatoric",)])
def test_any_elite_termination_ends_where_any_elite_predicts_the_end(uncertainty_kinds):
    # elite 0 keeps the height at 1.25, elite 1 drops it to 0.65 (< 0.7: hopper falls), the non-elite member 2
    # drops it too; one step
    model = disagreeing_model([0.0, -0.6, -0.6])
    kw = {"termination": "hopper", "seed": 0, "uncertainty_kinds": uncertainty_kinds}
    starts = hopper_starts()
    sampled = EnsembleModelEnv(model, starts, [64], **kw).rollout(1, break_when_any_done=False)
    z = sampled["next", "observation"][:, 0, 0]
    stays = (z - 1.25).abs() < 1e-2
    assert 0 < int(stays.sum()) < 64  # both elites are sampled; the non-elite never
    assert torch.equal(sampled["next", "terminated"][:, 0, 0], ~stays)  # the sampled state decides
    pess = EnsembleModelEnv(model, starts, [64], termination_rule="any_elite", **kw)
    td = pess.rollout(1, break_when_any_done=False)
    stayed = (td["next", "observation"][:, 0, 0] - 1.25).abs() < 1e-2
    assert 0 < int(stayed.sum()) < 64  # rows still move to either elite's state...
    assert td["next", "terminated"].all() and td["next", "done"].all()  # ...and every row ends: elite 1 falls
    if uncertainty_kinds:  # both envs evaluate every member: the same random stream, the same states
        assert torch.equal(td["next", "observation"], sampled["next", "observation"])
    # only the elites count: a falling non-elite alone ends nothing
    calm = EnsembleModelEnv(disagreeing_model([0.0, 0.0, -0.6]), hopper_starts(), [64],
                            termination_rule="any_elite", **kw).rollout(3, break_when_any_done=False)
    assert not calm["next", "terminated"].any()
    with pytest.raises(ValueError, match="unknown termination_rule 'all'"):
        EnsembleModelEnv(model, hopper_starts(), [4], termination_rule="all")


def test_collector_auto_resets_from_start_states():
    starts = hopper_starts(20)
    env = EnsembleModelEnv(drifting_model(-0.3), starts, [8], termination="hopper", seed=0)
    collector = Collector(env, make_sac_actor(11, 3), frames_per_batch=8 * 6, total_frames=-1,
                          auto_register_policy_transforms=False)
    data = next(iter(collector))
    collector.shutdown()
    done = data["next", "done"].squeeze(-1)
    assert done[:, 1].all()  # 1.25 → 0.95 → 0.65
    after = data["observation"][:, 2]  # the step after a done starts from a fresh start state
    assert in_set(after, starts)


def test_exploding_predictions_end_rollouts_without_nan():
    model = drifting_model(dz=1e6)  # Δz = 1e6: beyond max_abs_state
    env = EnsembleModelEnv(model, hopper_starts(), [4], termination="never", max_abs_state=1e3)
    td = env.rollout(2, break_when_any_done=False)
    assert td["next", "terminated"][:, 0].all()
    assert torch.isfinite(td["next", "observation"]).all()
    assert torch.equal(td["next", "observation"][:, 0], td["observation"][:, 0])
    with torch.no_grad():
        model.mean_head.bias[..., 0] = float("nan")
    td = env.rollout(1, break_when_any_done=False)
    assert td["next", "terminated"].all() and torch.isfinite(td["next", "observation"]).all()
    assert all(torch.isfinite(v).all() for v in td["next", "uncertainty"].values())


def test_bad_inputs():
    model = drifting_model()
    with pytest.raises(ValueError, match=r"start_states must be \[N, 11\]"):
        EnsembleModelEnv(model, torch.zeros(5, 10), [4])
    bad = hopper_starts()
    bad[3, 1] = float("nan")
    with pytest.raises(ValueError, match="NaN"):
        EnsembleModelEnv(model, bad, [4])
    with pytest.raises(ValueError, match="use_model_reward"):
        EnsembleModelEnv(model, hopper_starts(), [4], use_model_reward=True)
    with pytest.raises(ValueError, match="unknown uncertainty"):
        EnsembleModelEnv(model, hopper_starts(), [4], uncertainty_kinds=["foo"])


def test_model_reward_head_for_oracle():
    m = GaussianEnsemble(11, 3, num_members=2, num_elites=1, hidden=(8,), predict_reward=True)
    with torch.no_grad():
        for p in m.parameters():
            p.zero_()
        m.mean_head.bias[..., -1] = 2.5
        m.logvar_head.bias.fill_(-20.0)
        m.min_logvar.fill_(-20.0)
    env = EnsembleModelEnv(m, hopper_starts(), [4], use_model_reward=True)
    td = env.rollout(2, break_when_any_done=False)
    assert torch.allclose(td["next", "reward"], torch.full((4, 2, 1), 2.5), atol=1e-3)


def test_rollout_until_done_masks_each_row_up_to_its_first_end_and_never_resets():
    from tensordict import TensorDict

    from torchrl_mlirl.envs import rollout_until_done

    starts = hopper_starts(3)
    starts[:, 0] = torch.tensor([0.75, 1.25, 1.45])  # heights that fall below 0.7 at steps 0, 2 and 3 (dz = -0.2)
    env = EnsembleModelEnv(drifting_model(dz=-0.2), hopper_starts(), [3], termination="hopper", seed=0)
    td = env.reset(TensorDict(observation=starts, batch_size=[3]), set_state=True)
    out = rollout_until_done(env, env.rand_action, td, max_steps=10)
    assert out.shape == (3, 4)  # stopped at the step where the last row ended
    assert torch.equal(out["mask"], torch.tensor([[True, False, False, False], [True, True, True, False],
                                                  [True, True, True, True]]))
    # an ended row is stepped on from where it ended, not reset to a start state
    z = out["observation"][..., 0]
    assert torch.allclose(z, starts[:, :1] - 0.2 * torch.arange(4), atol=1e-2)
    assert torch.equal(out["observation"][:, 1:], out["next", "observation"][:, :-1])
    assert rollout_until_done(env, env.rand_action, td, max_steps=2).shape == (3, 2)
    with pytest.raises(ValueError, match="one-dimensional batch"):
        rollout_until_done(SimpleNamespace(batch_size=torch.Size([2, 3])), env.rand_action, td, max_steps=2)
