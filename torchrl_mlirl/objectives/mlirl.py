"""``MLIRLRewardLoss``: the upper-level (reward) step of Offline ML-IRL as a TorchRL ``LossModule``.

The maximum-likelihood gradient is ``E_expert[∇θ r_θ] − E_agent[∇θ r_θ]``; minimising

    loss_reward = E_agent[h(τ)] − E_expert[h(τ)]

follows it. Two estimators of ``h``:

- ``"mean"`` (the reference code): ``h`` is the mean of r_θ over all (valid) state-action pairs of each side.
  Sub-TensorDicts may have any batch shape; an optional boolean ``mask`` marks valid rows.
- ``"trajectory"`` (the paper, Alg. 1): each side is ``[N, T]`` (trajectories × time) with a ``mask``
  ``[N, T]``; ``h(τ) = Σ_t γ^t r_θ(s_t, a_t)`` over the valid steps, averaged over the N trajectories, so
  trajectories of different lengths are handled exactly.

Optional regularisers (own ``loss_*`` terms, so that the sum of the ``loss_*`` entries is the objective):
``l2_coef · mean(r²)`` over both sides and ``grad_penalty_coef · mean ‖∇_{(s,a)} r_θ‖²`` at both sides' inputs
(a zero-centred gradient penalty). Weight decay belongs in the optimiser.

Example:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> from torchrl_mlirl.modules import make_reward_model
    >>> from torchrl_mlirl.objectives import MLIRLRewardLoss
    >>> reward = make_reward_model(11, 3)
    >>> loss_fn = MLIRLRewardLoss(reward)
    >>> side = lambda n: TensorDict(observation=torch.randn(n, 11), action=torch.randn(n, 3), batch_size=[n])
    >>> out = loss_fn(TensorDict(expert=side(64), agent=side(32)))
    >>> sorted(k for k in out.keys() if k.startswith("loss"))
    ['loss_reward']
    >>> out["loss_reward"].backward()
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictParams
from tensordict.utils import NestedKey
from torchrl.objectives import LossModule

ESTIMATORS = ("mean", "trajectory")


class MLIRLRewardLoss(LossModule):
    """The ML-IRL reward loss.

    Args:
        reward_network: a ``TensorDictModule`` ``(observation, action) → reward`` (its parameters stay shared
            with the env/replay-buffer transforms that use it).
        estimator: ``"mean"`` or ``"trajectory"`` (see the module docstring).
        gamma: discount of the trajectory estimator.
        l2_coef: coefficient of ``mean(r²)`` over both sides.
        grad_penalty_coef: coefficient of ``mean ‖∇_{(s,a)} r‖²`` at the inputs of both sides.

    Input: a TensorDict with sub-TensorDicts ``expert`` and ``agent`` (keys configurable with ``set_keys``).
    Output: ``loss_reward`` (and ``loss_reward_l2``, ``loss_reward_gp`` when enabled), plus the detached
    ``reward_expert``, ``reward_agent`` (mean r_θ per pair) and ``reward_gap`` (``h_expert − h_agent``).
    """

    @dataclass
    class _AcceptedKeys:
        """Keys read by the loss.

        Attributes:
            expert: sub-TensorDict of expert pairs.
            agent: sub-TensorDict of agent pairs.
            observation: observation key inside each side.
            action: action key inside each side.
            reward: output key of the reward network.
            mask: optional boolean validity mask inside each side (required by ``"trajectory"``).
        """

        expert: NestedKey = "expert"
        agent: NestedKey = "agent"
        observation: NestedKey = "observation"
        action: NestedKey = "action"
        reward: NestedKey = "learned_reward"
        mask: NestedKey = "mask"

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys
    reward_network: TensorDictModule
    reward_network_params: TensorDictParams
    target_reward_network_params: TensorDictParams
    out_keys = ["loss_reward", "reward_expert", "reward_agent", "reward_gap"]

    def __init__(
        self,
        reward_network: TensorDictModule,
        *,
        estimator: str = "mean",
        gamma: float = 0.99,
        l2_coef: float = 0.0,
        grad_penalty_coef: float = 0.0,
    ):
        if estimator not in ESTIMATORS:
            raise ValueError(f"unknown estimator {estimator!r}; choose from {ESTIMATORS}")
        super().__init__()
        self._set_in_keys()
        self.estimator, self.gamma = estimator, float(gamma)
        self.l2_coef, self.grad_penalty_coef = float(l2_coef), float(grad_penalty_coef)
        self.convert_to_functional(reward_network, "reward_network", create_target_params=False)

    def _set_in_keys(self):
        k = self.tensor_keys
        self.in_keys = [(side, key) if isinstance(side, str) else (*side, key)
                        for side in (k.expert, k.agent) for key in (k.observation, k.action)]

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        self._set_in_keys()

    def _side(self, td: TensorDictBase, side_key: NestedKey, name: str) -> TensorDictBase:
        side = td.get(side_key, None)
        if side is None:
            raise KeyError(f"MLIRLRewardLoss needs a {name!r} sub-TensorDict at key {side_key!r}")
        keys = self.tensor_keys
        missing = [k for k in (keys.observation, keys.action) if k not in side.keys(include_nested=True)]
        if missing:
            raise KeyError(f"{name} batch lacks {missing}")
        if side.numel() == 0:
            raise ValueError(f"{name} batch is empty")
        if self.estimator == "trajectory":
            if side.batch_dims != 2:
                raise ValueError(f"the trajectory estimator needs [N, T] {name} batches, got {tuple(side.shape)}")
        for k in (keys.observation, keys.action):
            if not torch.isfinite(side.get(k)).all():
                raise ValueError(f"{name} {k} holds NaN/inf values")
        return side

    def _mask(self, side: TensorDictBase) -> torch.Tensor:
        m = side.get(self.tensor_keys.mask, None)
        if m is None:
            if self.estimator == "trajectory":
                return torch.ones(side.shape, dtype=torch.bool, device=side.device)
            return None
        return m.reshape(side.shape).bool()

    def _h(self, r: torch.Tensor, mask: torch.Tensor | None) -> torch.Tensor:
        """The per-side objective: mean reward per pair, or mean discounted return per trajectory."""
        r = r.reshape(r.shape[: -1] if r.shape[-1:] == (1,) else r.shape)
        if self.estimator == "mean":
            if mask is None:
                return r.mean()
            return (r * mask).sum() / mask.sum().clamp_min(1)
        T = r.shape[-1]
        disc = self.gamma ** torch.arange(T, dtype=r.dtype, device=r.device)
        return (r * mask * disc).sum(-1).mean()

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        keys = self.tensor_keys
        sides = {name: self._side(tensordict, key, name) for name, key in (("expert", keys.expert), ("agent", keys.agent))}
        need_grad_inputs = self.grad_penalty_coef > 0
        out, h, mean_r, gp_terms, l2_terms = {}, {}, {}, [], []
        with self.reward_network_params.to_module(self.reward_network):
            for name, side in sides.items():
                inp = side.select(keys.observation, keys.action).copy()
                if need_grad_inputs:
                    for k in (keys.observation, keys.action):
                        inp.set(k, inp.get(k).detach().requires_grad_(True))
                r = self.reward_network(inp).get(keys.reward)
                mask = self._mask(side)
                h[name] = self._h(r, mask)
                flat_r = r.reshape(side.shape)
                valid = flat_r if mask is None else flat_r[mask]
                mean_r[name] = valid.detach().mean()
                if self.l2_coef > 0:
                    l2_terms.append(valid.pow(2).mean())
                if need_grad_inputs:
                    grads = torch.autograd.grad(r.sum(), [inp.get(keys.observation), inp.get(keys.action)],
                                                create_graph=True)
                    sq = sum(g.pow(2).sum(-1) for g in grads)
                    gp_terms.append(sq.mean() if mask is None else sq[mask].mean())
        out["loss_reward"] = h["agent"] - h["expert"]
        if l2_terms:
            out["loss_reward_l2"] = self.l2_coef * sum(l2_terms) / len(l2_terms)
        if gp_terms:
            out["loss_reward_gp"] = self.grad_penalty_coef * sum(gp_terms) / len(gp_terms)
        out["reward_expert"] = mean_r["expert"]
        out["reward_agent"] = mean_r["agent"]
        out["reward_gap"] = (h["expert"] - h["agent"]).detach()
        return TensorDict(out, batch_size=[])
