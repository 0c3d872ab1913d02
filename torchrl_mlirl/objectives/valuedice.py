"""``ValueDICELoss``: offline ValueDICE (Kostrikov, Nachum, Tompson, 2020) as a TorchRL ``LossModule``.

ValueDICE matches the policy's state-action distribution to the expert's through a value-like function ν:

    J(π, ν) = log E_{mix}[exp(ν(s, a) − γ ν(s', π(s')))] − [(1 − α)(1 − γ) E_{s0}[ν(s0, π(s0))]
              + α E_{replay}[ν(s, a) − γ ν(s', π(s'))]]

with "replay regularisation" α: the log-mean-exp runs over the expert pairs (weight 1 − α) and offline dataset pairs
(weight α). ν minimises J (plus a gradient penalty), π maximises it. Each loss term is computed with the other
network's parameters detached, so ``loss_nu + loss_actor`` can go through one backward. A step makes one actor call
(π at the next states and at s0) and three ν calls (ν's terms, the actor's terms with ν detached, the penalty).

Choices the paper leaves open, made here: the initial-state distribution s0 is the expert batch's states (as the
authors' code does); actions of π are reparameterised samples of the tanh-Gaussian actor; the gradient penalty is
WGAN-style ``(‖∇ν‖ − 1)²`` on random interpolates of expert and replay ``(s, a)`` and ``(s', a')``; no absorbing
states; terminated steps bootstrap nothing.

The authors' policy regulariser is optional (``orthogonal_reg_coef``, their 1e-4): the orthogonality penalty of
Brock et al. (2019, eq. 3), ``Σ_W ‖W Wᵀ ⊙ (1 − I)‖²`` over the actor's weight matrices (biases excluded), added to
``loss_actor``. For training on the demos alone, Acme's ValueDICE documents ``replay_regularization=0`` and
``grad_penalty_coef=0``: with α = 0 the replay pairs drop out of J.

Example:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> from torchrl_mlirl.modules import make_qvalue, make_sac_actor
    >>> from torchrl_mlirl.objectives import ValueDICELoss
    >>> loss_fn = ValueDICELoss(make_sac_actor(11, 3, (32, 32)), make_qvalue(11, 3, (32, 32)))
    >>> def side(n):
    ...     return TensorDict(observation=torch.randn(n, 11), action=torch.rand(n, 3) * 2 - 1,
    ...                       next=TensorDict(observation=torch.randn(n, 11),
    ...                                       terminated=torch.zeros(n, 1, dtype=torch.bool), batch_size=[n]),
    ...                       batch_size=[n])
    >>> out = loss_fn(TensorDict(expert=side(16), policy=side(16)))
    >>> (out["loss_nu"] + out["loss_actor"]).backward()
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictParams
from tensordict.utils import NestedKey
from torchrl.objectives import LossModule

from .transitions import transition_side


class ValueDICELoss(LossModule):
    """Offline ValueDICE.

    Args:
        actor_network: a probabilistic actor writing ``action`` (reparameterised samples).
        nu_network: ``(observation, action) → state_action_value`` (ν).
        gamma: discount.
        replay_regularization: α, the weight of the offline dataset pairs.
        grad_penalty_coef: coefficient of the gradient penalty on ν.
        orthogonal_reg_coef: coefficient of the orthogonality penalty on the actor's weight matrices (0: off).

    Input: sub-TensorDicts ``expert`` and ``policy`` (offline dataset transitions) with ``observation``,
    ``action``, ``("next", "observation")``, ``("next", "terminated")``. Output: ``loss_nu`` (J + penalty, for ν),
    ``loss_actor`` (−J + the orthogonality penalty, for π), and the detached ``objective`` (J), ``grad_penalty`` and
    ``orthogonal_reg`` (the penalty before its coefficient).
    """

    @dataclass
    class _AcceptedKeys:
        """Keys read by the loss.

        Attributes:
            expert: sub-TensorDict of expert transitions.
            policy: sub-TensorDict of offline dataset transitions.
            observation: observation key.
            action: action key.
            value: ν's output key.
            terminated: termination flag under ``"next"``.
        """

        expert: NestedKey = "expert"
        policy: NestedKey = "policy"
        observation: NestedKey = "observation"
        action: NestedKey = "action"
        value: NestedKey = "state_action_value"
        terminated: NestedKey = "terminated"

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys
    out_keys = ["loss_nu", "loss_actor", "objective", "grad_penalty", "orthogonal_reg"]
    actor_network: TensorDictModule
    actor_network_params: TensorDictParams
    target_actor_network_params: TensorDictParams
    nu_network: TensorDictModule
    nu_network_params: TensorDictParams
    target_nu_network_params: TensorDictParams

    def __init__(self, actor_network: TensorDictModule, nu_network: TensorDictModule, *, gamma: float = 0.99,
                 replay_regularization: float = 0.1, grad_penalty_coef: float = 10.0, orthogonal_reg_coef: float = 0.0):
        if not 0.0 <= replay_regularization < 1.0:
            raise ValueError(f"replay_regularization must be in [0, 1), got {replay_regularization}")
        if grad_penalty_coef < 0 or orthogonal_reg_coef < 0:
            raise ValueError(f"grad_penalty_coef and orthogonal_reg_coef must be >= 0, got {grad_penalty_coef} and "
                             f"{orthogonal_reg_coef}")
        super().__init__()
        self.gamma, self.alpha, self.gp_coef = float(gamma), float(replay_regularization), float(grad_penalty_coef)
        self.ortho_coef = float(orthogonal_reg_coef)
        self.convert_to_functional(actor_network, "actor_network", create_target_params=False)
        self.convert_to_functional(nu_network, "nu_network", create_target_params=False)

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass

    def _nu(self, obs, act, params) -> torch.Tensor:
        k = self.tensor_keys
        with params.to_module(self.nu_network):
            td = self.nu_network(TensorDict({k.observation: obs, k.action: act}, batch_size=obs.shape[:-1]))
        return td.get(k.value).squeeze(-1)

    def _act(self, obs, params) -> torch.Tensor:
        k = self.tensor_keys
        with params.to_module(self.actor_network):
            return self.actor_network(TensorDict({k.observation: obs}, batch_size=obs.shape[:-1])).get(k.action)

    def _objective(self, nu_sa, nu_pi, not_done, n_e) -> torch.Tensor:
        """J from ν at the data pairs ``[expert; replay]`` and at ``[(s'_e, π); (s'_r, π); (s0, π)]``."""
        g, n = self.gamma, not_done.shape[0]
        diff = nu_sa - g * not_done * nu_pi[:n]
        d_e, d_r = diff[:n_e], diff[n_e:]
        linear = (1 - self.alpha) * (1 - g) * nu_pi[n:].mean() + self.alpha * d_r.mean()
        # log of the (1 − α, α)-weighted mean of exp(diff), computed stably
        log_w = torch.cat([torch.full_like(d_e, math.log(1 - self.alpha) - math.log(d_e.numel())),
                           torch.full_like(d_r, (math.log(self.alpha) if self.alpha > 0 else -math.inf)
                                           - math.log(d_r.numel()))])
        return torch.logsumexp(log_w + diff, 0) - linear

    def _grad_penalty(self, s, a, s2, a2, n_e) -> torch.Tensor:
        """Mean ``(‖∇ν‖ − 1)²`` over interpolates of expert and replay ``(s, a)`` and ``(s', π(s'))``."""
        m = min(n_e, s.shape[0] - n_e)
        expert = torch.cat([s[:m], s2[:m]]), torch.cat([a[:m], a2[:m]])
        replay = torch.cat([s[n_e:n_e + m], s2[n_e:n_e + m]]), torch.cat([a[n_e:n_e + m], a2[n_e:n_e + m]])
        eps = torch.rand(2 * m, 1, device=s.device)
        s_mix, a_mix = ((eps * e + (1 - eps) * r).requires_grad_(True) for e, r in zip(expert, replay))
        gs, ga = torch.autograd.grad(self._nu(s_mix, a_mix, self.nu_network_params).sum(), [s_mix, a_mix],
                                     create_graph=True)
        return ((torch.cat([gs, ga], -1).norm(dim=-1) - 1) ** 2).mean()

    def _orthogonal_reg(self) -> torch.Tensor:
        """``Σ_W ‖W Wᵀ ⊙ (1 − I)‖²`` over the actor's 2-D parameters (``nn.Linear`` weights ``[out, in]``)."""
        grams = [w @ w.T for w in self.actor_network_params.values(True, True) if w.ndim == 2]
        return sum((g.square().sum() - g.diagonal().square().sum() for g in grams), torch.zeros(()))

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        k = self.tensor_keys
        needed = [k.observation, k.action, ("next", k.observation), ("next", k.terminated)]
        expert, policy = (transition_side(tensordict, key, needed, "ValueDICELoss") for key in (k.expert, k.policy))
        n_e = expert.numel()
        s, a, s2 = (torch.cat([expert.get(key).reshape(n_e, -1), policy.get(key).reshape(policy.numel(), -1)])
                    for key in (k.observation, k.action, ("next", k.observation)))
        n = s.shape[0]
        not_done = 1.0 - torch.cat([expert.get(("next", k.terminated)).reshape(-1),
                                    policy.get(("next", k.terminated)).reshape(-1)]).float()
        # one actor call: π at s' (expert and replay) and at s0 (the expert states)
        pi_obs = torch.cat([s2, s[:n_e]])
        a_pi = self._act(pi_obs, self.actor_network_params)
        # ν's own terms (actor detached) in one call; the actor's (ν detached) in another
        nu_all = self._nu(torch.cat([s, pi_obs]), torch.cat([a, a_pi.detach()]), self.nu_network_params)
        nu_sa, nu_pi = nu_all[:n], nu_all[n:]
        j_nu = self._objective(nu_sa, nu_pi, not_done, n_e)
        j_pi = self._objective(nu_sa.detach(), self._nu(pi_obs, a_pi, self.nu_network_params.detach()),
                               not_done, n_e)
        gp = (self._grad_penalty(s, a, s2, a_pi[:n].detach(), n_e) if self.gp_coef > 0
              else torch.zeros(()))
        ortho = self._orthogonal_reg() if self.ortho_coef > 0 else torch.zeros(())
        return TensorDict({"loss_nu": j_nu + self.gp_coef * gp, "loss_actor": -j_pi + self.ortho_coef * ortho,
                           "objective": j_nu.detach(), "grad_penalty": gp.detach(), "orthogonal_reg": ortho.detach()},
                          batch_size=[])
