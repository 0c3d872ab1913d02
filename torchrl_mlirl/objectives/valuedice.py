"""``ValueDICELoss``: offline ValueDICE (Kostrikov, Nachum, Tompson, 2020) as a TorchRL ``LossModule``.

ValueDICE matches the policy's state-action distribution to the expert's through a value-like function ν:

    J(π, ν) = log E_{mix}[exp(ν(s, a) − γ ν(s', π(s')))] − [(1 − α)(1 − γ) E_{s0}[ν(s0, π(s0))]
              + α E_{replay}[ν(s, a) − γ ν(s', π(s'))]]

with "replay regularisation" α: the log-mean-exp runs over the expert pairs (weight 1 − α) and offline dataset pairs
(weight α). ν minimises J (plus a gradient penalty), π maximises it. Each loss term is computed with the other
network's parameters detached, so ``loss_nu + loss_actor`` can go through one backward.

Choices the paper leaves open, made here: the initial-state distribution s0 is the expert batch's states (as the
authors' code does); actions of π are reparameterised samples of the tanh-Gaussian actor; the gradient penalty is
WGAN-style ``(‖∇ν‖ − 1)²`` on random interpolates of expert and replay ``(s, a)`` and ``(s', a')``; no absorbing
states; terminated steps bootstrap nothing.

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

    Input: sub-TensorDicts ``expert`` and ``policy`` (offline dataset transitions) with ``observation``,
    ``action``, ``("next", "observation")``, ``("next", "terminated")``. Output: ``loss_nu`` (J + penalty, for ν),
    ``loss_actor`` (−J, for π), and the detached ``objective`` (J) and ``grad_penalty``.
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
    out_keys = ["loss_nu", "loss_actor", "objective", "grad_penalty"]
    actor_network: TensorDictModule
    actor_network_params: TensorDictParams
    target_actor_network_params: TensorDictParams
    nu_network: TensorDictModule
    nu_network_params: TensorDictParams
    target_nu_network_params: TensorDictParams

    def __init__(self, actor_network: TensorDictModule, nu_network: TensorDictModule, *, gamma: float = 0.99,
                 replay_regularization: float = 0.1, grad_penalty_coef: float = 10.0):
        if not 0.0 <= replay_regularization < 1.0:
            raise ValueError(f"replay_regularization must be in [0, 1), got {replay_regularization}")
        super().__init__()
        self.gamma, self.alpha, self.gp_coef = float(gamma), float(replay_regularization), float(grad_penalty_coef)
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

    def _objective(self, expert, policy, nu_params, actor_params) -> torch.Tensor:
        k = self.tensor_keys
        g = self.gamma

        def diff(side):
            s, a, s2 = side.get(k.observation), side.get(k.action), side.get(("next", k.observation))
            not_done = 1.0 - side.get(("next", k.terminated)).reshape(side.shape).float()
            return self._nu(s, a, nu_params) - g * not_done * self._nu(s2, self._act(s2, actor_params), nu_params)

        d_e, d_r = diff(expert), diff(policy)
        s0 = expert.get(k.observation)
        linear = ((1 - self.alpha) * (1 - g) * self._nu(s0, self._act(s0, actor_params), nu_params).mean()
                  + self.alpha * d_r.mean())
        # log of the (1 − α, α)-weighted mean of exp(diff), computed stably
        log_w = torch.cat([torch.full_like(d_e, math.log(1 - self.alpha) - math.log(d_e.numel())),
                           torch.full_like(d_r, (math.log(self.alpha) if self.alpha > 0 else -math.inf)
                                           - math.log(d_r.numel()))])
        nonlinear = torch.logsumexp(log_w + torch.cat([d_e, d_r]), 0)
        return nonlinear - linear

    def _grad_penalty(self, expert, policy) -> torch.Tensor:
        k = self.tensor_keys
        pen = []
        with torch.no_grad():
            a2_e = self._act(expert.get(("next", k.observation)), self.actor_network_params.detach())
            a2_r = self._act(policy.get(("next", k.observation)), self.actor_network_params.detach())
        n = min(expert.numel(), policy.numel())
        for (se, ae), (sr, ar) in (((expert.get(k.observation)[:n], expert.get(k.action)[:n]),
                                     (policy.get(k.observation)[:n], policy.get(k.action)[:n])),
                                    ((expert.get(("next", k.observation))[:n], a2_e[:n]),
                                     (policy.get(("next", k.observation))[:n], a2_r[:n]))):
            eps = torch.rand(n, 1, device=se.device)
            s = (eps * se + (1 - eps) * sr).requires_grad_(True)
            a = (eps * ae + (1 - eps) * ar).requires_grad_(True)
            out = self._nu(s, a, self.nu_network_params)
            gs, ga = torch.autograd.grad(out.sum(), [s, a], create_graph=True)
            pen.append(((torch.cat([gs, ga], -1).norm(dim=-1) - 1) ** 2).mean())
        return sum(pen) / len(pen)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        k = self.tensor_keys
        needed = [k.observation, k.action, ("next", k.observation), ("next", k.terminated)]
        expert, policy = (transition_side(tensordict, key, needed, "ValueDICELoss") for key in (k.expert, k.policy))
        j_nu = self._objective(expert, policy, self.nu_network_params, self.actor_network_params.detach())
        j_pi = self._objective(expert, policy, self.nu_network_params.detach(), self.actor_network_params)
        gp = self._grad_penalty(expert, policy) if self.gp_coef > 0 else torch.zeros(())
        return TensorDict({"loss_nu": j_nu + self.gp_coef * gp, "loss_actor": -j_pi, "objective": j_nu.detach(),
                           "grad_penalty": gp.detach()}, batch_size=[])
