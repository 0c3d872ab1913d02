import pytest
import torch
from tensordict import TensorDict

from torchrl_mlirl.modules import make_qvalue, make_sac_actor
from torchrl_mlirl.objectives import ValueDICELoss


def side(n, shift, seed):
    g = torch.Generator().manual_seed(seed)
    return TensorDict(observation=torch.randn(n, 11, generator=g) + shift,
                      action=(torch.rand(n, 3, generator=g) * 2 - 1) * 0.5 + 0.4 * shift,
                      next=TensorDict(observation=torch.randn(n, 11, generator=g) + shift,
                                      terminated=torch.zeros(n, 1, dtype=torch.bool), batch_size=[n]),
                      batch_size=[n])


def make(**kw):
    torch.manual_seed(0)
    return ValueDICELoss(make_sac_actor(11, 3, (64, 64)), make_qvalue(11, 3, (64, 64)), **kw)


def test_gradients_reach_the_right_networks():
    loss_fn = make()
    out = loss_fn(TensorDict(expert=side(32, 1.0, 0), policy=side(32, -1.0, 1)))
    actor = list(loss_fn.actor_network_params.values(True, True))
    nu = list(loss_fn.nu_network_params.values(True, True))
    g_nu = torch.autograd.grad(out["loss_nu"], actor + nu, allow_unused=True, retain_graph=True)
    assert all(g is None or g.abs().sum() == 0 for g in g_nu[: len(actor)])
    assert all(g is not None and torch.isfinite(g).all() for g in g_nu[len(actor):])
    g_pi = torch.autograd.grad(out["loss_actor"], actor + nu, allow_unused=True)
    assert all(g is None or g.abs().sum() == 0 for g in g_pi[len(actor):])
    assert any(g is not None and g.abs().sum() > 0 for g in g_pi[: len(actor)])
    assert out["grad_penalty"] >= 0


def test_nu_steps_lower_the_objective_with_the_policy_fixed():
    loss_fn = make(grad_penalty_coef=0.0)
    td = TensorDict(expert=side(128, 1.0, 0), policy=side(128, -1.0, 1))
    opt = torch.optim.Adam(loss_fn.nu_network_params.values(True, True), lr=1e-3)
    torch.manual_seed(1)
    j0 = loss_fn(td)["objective"]
    for _ in range(50):
        opt.zero_grad()
        loss_fn(td)["loss_nu"].backward()
        opt.step()
    torch.manual_seed(1)
    assert loss_fn(td)["objective"] < j0 - 0.05


def test_errors():
    with pytest.raises(ValueError, match="replay_regularization"):
        make(replay_regularization=1.0)
    loss_fn = make()
    with pytest.raises(KeyError, match="'policy' sub-TensorDict"):
        loss_fn(TensorDict(expert=side(4, 0, 0)))
    with pytest.raises(KeyError, match="lacks"):
        loss_fn(TensorDict(expert=side(4, 0, 0), policy=side(4, 0, 1).exclude("action")))
