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


def test_objective_and_penalty_equal_the_formulas_by_hand():
    """With a deterministic actor, J and the gradient penalty follow the paper's formulas term by term."""
    from tensordict.nn import TensorDictModule
    from torch import nn

    torch.manual_seed(0)
    actor = TensorDictModule(nn.Sequential(nn.Linear(11, 3), nn.Tanh()), ["observation"], ["action"])
    nu_net = make_qvalue(11, 3, (32, 32))
    alpha, gamma, n_e, n_r = 0.2, 0.9, 8, 12
    loss_fn = ValueDICELoss(actor, nu_net, gamma=gamma, replay_regularization=alpha, grad_penalty_coef=3.0)
    expert, replay = side(n_e, 1.0, 0), side(n_r, -1.0, 1)
    replay["next", "terminated"][:3] = True
    torch.manual_seed(5)
    out = loss_fn(TensorDict(expert=expert, policy=replay))

    def nu(s, a):
        return nu_net(TensorDict(observation=s, action=a, batch_size=s.shape[:1]))["state_action_value"].squeeze(-1)

    def pi(s):
        return actor(TensorDict(observation=s, batch_size=s.shape[:1]))["action"]

    def diff(td):
        not_done = 1.0 - td["next", "terminated"].float().squeeze(-1)
        return nu(td["observation"], td["action"]) - gamma * not_done * nu(td["next", "observation"],
                                                                            pi(td["next", "observation"]))

    with torch.no_grad():
        d_e, d_r = diff(expert), diff(replay)
        j = (torch.log((1 - alpha) * d_e.exp().mean() + alpha * d_r.exp().mean())
             - (1 - alpha) * (1 - gamma) * nu(expert["observation"], pi(expert["observation"])).mean()
             - alpha * d_r.mean())
    torch.testing.assert_close(out["objective"], j)
    torch.testing.assert_close(out["loss_actor"], -j)

    torch.manual_seed(5)
    eps = torch.rand(2 * n_e, 1)
    pens = []
    for (s_e, a_e), (s_r, a_r), e in (((expert["observation"], expert["action"]),
                                       (replay["observation"][:n_e], replay["action"][:n_e]), eps[:n_e]),
                                      ((expert["next", "observation"], pi(expert["next", "observation"])),
                                       (replay["next", "observation"][:n_e], pi(replay["next", "observation"][:n_e])),
                                       eps[n_e:])):
        s = (e * s_e + (1 - e) * s_r).detach().requires_grad_(True)
        a = (e * a_e + (1 - e) * a_r).detach().requires_grad_(True)
        gs, ga = torch.autograd.grad(nu(s, a).sum(), [s, a])
        pens.append(((torch.cat([gs, ga], -1).norm(dim=-1) - 1) ** 2).mean())
    torch.testing.assert_close(out["grad_penalty"], (pens[0] + pens[1]) / 2)
    torch.testing.assert_close(out["loss_nu"], j + 3.0 * (pens[0] + pens[1]) / 2)


def test_orthogonal_penalty_equals_the_formula_and_enters_only_the_actor_loss():
    td = TensorDict(expert=side(16, 1.0, 0), policy=side(16, -1.0, 1))
    plain, reg = make(), make(orthogonal_reg_coef=0.5)
    torch.manual_seed(3)
    a = plain(td)
    torch.manual_seed(3)
    b = reg(td)
    weights = [w for w in reg.actor_network_params.values(True, True) if w.ndim == 2]
    assert len(weights) == 3  # the MLP's three linear layers; biases and log-std split carry none
    by_hand = sum(((w @ w.T) * (1 - torch.eye(w.shape[0]))).square().sum() for w in weights)
    torch.testing.assert_close(b["orthogonal_reg"], by_hand)
    torch.testing.assert_close(b["loss_actor"], a["loss_actor"] + 0.5 * by_hand)
    torch.testing.assert_close(b["loss_nu"], a["loss_nu"])
    assert a["orthogonal_reg"] == 0
    nu = list(reg.nu_network_params.values(True, True))
    g = torch.autograd.grad(b["loss_actor"], nu, allow_unused=True)
    assert all(x is None or x.abs().sum() == 0 for x in g)
    with pytest.raises(ValueError, match="orthogonal_reg_coef"):
        make(orthogonal_reg_coef=-1.0)
