import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import TransformedEnv

from torchrl_mlirl.envs import EnsembleModelEnv, UncertaintyPenalty, compute_uncertainty
from torchrl_mlirl.modules import GaussianEnsemble

# Two members, one row, two state dims, numbers chosen to hand-compute every kind.
LOC = torch.tensor([[[1.0, 2.0]], [[4.0, 6.0]]])
SCALE = torch.tensor([[[3.0, 4.0]], [[1.0, 0.0]]])
SAMPLE = torch.tensor([[[0.0, 0.0]], [[2.0, 4.0]]])


@pytest.mark.parametrize(
    "kind, expected",
    [
        ("max_aleatoric", 5.0),                    # max(‖(3,4)‖, ‖(1,0)‖)
        # mean σ²: (5, 8); unbiased var of samples over 2 members: (2, 8) → totals (7, 16)
        ("ensemble_var", (7.0 + 16.0) / 2),
        ("ensemble_std", (7.0 ** 0.5 + 4.0) / 2),
        ("max_pairwise", 5.0),                     # ‖(4,6) − (1,2)‖
    ],
)
def test_penalty_values_by_hand(kind, expected):
    u = compute_uncertainty(kind, LOC, SCALE, SAMPLE)
    assert u.shape == (1, 1)
    assert u.item() == pytest.approx(expected, rel=1e-6)


def test_transform_subtracts_lambda_u_and_logs_it():
    t = UncertaintyPenalty("ensemble_var", lam=2.0)
    td = TensorDict(next=TensorDict(reward=torch.tensor([[1.0], [0.0]]),
                                    uncertainty=TensorDict(ensemble_var=torch.tensor([[0.5], [3.0]]), batch_size=[2]),
                                    batch_size=[2]), batch_size=[2])
    out = t(td)  # replay-buffer path
    assert torch.allclose(out["next", "reward"], torch.tensor([[0.0], [-6.0]]))
    assert torch.allclose(out["next", "penalty"], torch.tensor([[1.0], [6.0]]))


def test_transform_from_member_stats_matches_precomputed():
    torch.manual_seed(0)
    model = GaussianEnsemble(5, 2, num_members=4, num_elites=2, hidden=(8,))
    starts = torch.randn(10, 5)
    for kind in ("max_aleatoric", "ensemble_std", "max_pairwise"):
        pre = TransformedEnv(EnsembleModelEnv(model, starts, [6], seed=0), UncertaintyPenalty(kind, 1.5))
        raw = TransformedEnv(EnsembleModelEnv(model, starts, [6], seed=0, uncertainty_kinds=(), member_stats=True),
                             UncertaintyPenalty(kind, 1.5))
        torch.manual_seed(1)  # same random actions
        a = pre.rollout(3, break_when_any_done=False)
        torch.manual_seed(1)
        b = raw.rollout(3, break_when_any_done=False)
        assert torch.allclose(a["next", "reward"], b["next", "reward"], atol=1e-5), kind
        assert (a["next", "reward"] < 0).all()


def test_errors():
    with pytest.raises(ValueError, match="unknown penalty kind"):
        UncertaintyPenalty("mopo")
    with pytest.raises(ValueError, match="lam"):
        UncertaintyPenalty("max_aleatoric", lam=-1)
    td = TensorDict(next=TensorDict(reward=torch.zeros(2, 1), batch_size=[2]), batch_size=[2])
    with pytest.raises(KeyError, match="uncertainty_kinds"):
        UncertaintyPenalty("max_aleatoric")(td)
