"""``CLARERewardLoss``: the reward step of CLARE (Yue et al., "CLARE: Conservative Model-Based Reward Learning for
Offline Inverse Reinforcement Learning", ICLR 2023) as a TorchRL ``LossModule``, and its data weights.

CLARE learns the reward from the expert demos ``D_E``, the offline dataset ``D = D_B ∪ D_E`` and model rollouts of
the policy. Each pair of ``D`` carries a weight ``β(s, a)`` set once from the world model's uncertainty
(:func:`clare_weights`); the loss is

    loss_reward     = Z · E_agent[r_θ] − E_D[β · r_θ] − E_expert[r_θ]
    loss_reward_reg = c · Z · mean(r_θ²) over the agent and D pairs,        Z = 1 + mean_D β

so r_θ is pushed up on the expert pairs and on the model-certain pairs of ``D``, and down on the policy's model
rollouts. With the weights of :func:`clare_weights` the positive side is the expert occupancy with the mass of the
expert pairs the model is unsure of moved, evenly, onto the pairs of ``D`` it is sure of (``Σ_D β = 0``, so
``Z = 1``): conservatism lies in which data the reward may rise on. The form follows the authors' code
(github.com/shaunyue/clare, ``offlinerl/algo/modelbase/clare.py``).

In ``MLIRLTrainer`` (``method="clare"``, ``--method clare``) CLARE shares everything with ML-IRL but the
reward step, so that the two methods compare on their reward learning alone. Choices, against the authors' code:

- the policy phase is the project's (SAC on model rollouts of the cell's horizon from dataset states, the cell's
  real-data share, the task's termination), rewarded by r_θ alone: λ = 0, as theirs (``METHOD_SETTINGS``; under
  the cell's λ the policy falls at once, see ``benchmarks/results/mlirl_vs_clare/``); theirs: horizon 5 from
  expert states, no penalty, no
  termination, a behaviour-cloning term (weight 0.25) in the actor loss, and a critic target without bootstrapping
  (``r + done·γ·Q'`` with ``done ≡ 0``, a bug we do not copy);
- ``D`` is the whole dataset plus the demos (theirs: 10k pairs sampled from each); β uses ``max_aleatoric`` over the
  elites, normalised by its maximum over ``D``, threshold 0.5 (``MLIRLConfig.clare_*``);
- the agent side is a sample of the model buffer (the last ``model_retain_iters`` iterations' rollouts; theirs: a
  replay of every past policy's); each reward step draws ``clare_batch_size`` = 5000 pairs per side;
- the reward net is ML-IRL's; its optimiser is theirs (Adam 5e-5, weight decay 1e-5), one step per 2,000 SAC
  updates (``config.METHOD_SETTINGS``).

Example:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> from torchrl_mlirl.modules import make_reward_model
    >>> from torchrl_mlirl.objectives import CLARERewardLoss, clare_weights
    >>> u, is_expert = torch.rand(300), torch.arange(300) >= 200        # D: 200 dataset + 100 expert pairs
    >>> beta, z = clare_weights(u, is_expert, threshold=0.5)
    >>> round(z, 4)                                                     # the weights sum to 0 over D
    1.0
    >>> side = lambda n: TensorDict(observation=torch.randn(n, 11), action=torch.randn(n, 3), batch_size=[n])
    >>> data = side(300).set("weight", beta)
    >>> loss_fn = CLARERewardLoss(make_reward_model(11, 3), normalizer=z)
    >>> out = loss_fn(TensorDict(expert=side(64), agent=side(64), data=data))
    >>> sorted(k for k in out.keys() if k.startswith("loss"))
    ['loss_reward', 'loss_reward_reg']
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictParams
from tensordict.utils import NestedKey
from torchrl.objectives import LossModule


def clare_weights(uncertainty: torch.Tensor, is_expert: torch.Tensor, threshold: float = 0.5
                  ) -> tuple[torch.Tensor, float]:
    """CLARE's weights ``β [N]`` of the pairs of ``D = D_B ∪ D_E`` and the normaliser ``Z = 1 + mean β``.

    ``uncertainty [N]``: the world model's ``U(s, a)`` on each pair (``≥ 0``); ``is_expert [N]``: the pairs of
    ``D_E``. With ``ū = U / max_D U`` and ``n_E↑`` expert pairs above ``threshold``, ``n_D↓`` pairs of ``D`` below:

    - ``β = (|D| / |D_E|) · n_E↑ / n_D↓`` on every pair with ``ū < threshold`` (model-certain);
    - ``β = −|D| / |D_E|`` on expert pairs with ``ū > threshold`` (their expert term cancels);
    - ``β = 0`` on the other dataset pairs.

    >>> beta, z = clare_weights(torch.tensor([0.1, 0.2, 0.9, 1.0]), torch.tensor([False, True, True, False]))
    >>> beta.tolist(), z
    ([1.0, 1.0, -2.0, 0.0], 1.0)
    """
    u = torch.as_tensor(uncertainty, dtype=torch.float64).reshape(-1)
    expert = torch.as_tensor(is_expert, dtype=torch.bool).reshape(-1)
    if u.shape != expert.shape:
        raise ValueError(f"uncertainty {tuple(u.shape)} and is_expert {tuple(expert.shape)} must match")
    if not torch.isfinite(u).all() or (u < 0).any():
        raise ValueError("the uncertainty holds NaN/inf or negative values: check the world model")
    if not expert.any():
        raise ValueError("D holds no expert pair (is_expert is all False)")
    if not 0 < threshold < 1:
        raise ValueError(f"threshold is a share of the largest uncertainty, in (0, 1); got {threshold}")
    u_bar = u / u.max().clamp_min(torch.finfo(u.dtype).tiny)
    certain = u_bar < threshold
    n_expert_uncertain = int((expert & (u_bar > threshold)).sum())
    n_certain = int(certain.sum())
    if n_certain == 0:
        raise ValueError(f"no pair of D is below the uncertainty threshold {threshold}: raise it")
    scale = u.numel() / int(expert.sum())
    beta = torch.zeros_like(u)
    beta[certain] = scale * n_expert_uncertain / n_certain
    beta[expert & (u_bar > threshold)] = -scale
    return beta.float(), 1.0 + float(beta.mean())


class CLARERewardLoss(LossModule):
    """The CLARE reward loss.

    Args:
        reward_network: a ``TensorDictModule`` ``(observation, action) → reward`` (its parameters stay shared
            with the env/replay-buffer transforms that use it).
        normalizer: ``Z = 1 + mean_D β`` (from :func:`clare_weights`, over all of ``D``, not a batch).
        reg_coef: ``c``, the coefficient of ``mean(r²)`` over the agent and ``D`` pairs (the authors': 1).

    Input: a TensorDict with flat sub-TensorDicts ``expert`` ``[B_E]``, ``agent`` ``[B_A]`` and ``data`` ``[B_D]``
    (``data`` also holds ``weight`` ``[B_D]``, β); keys configurable with ``set_keys``.
    Output: ``loss_reward`` and ``loss_reward_reg`` (when ``reg_coef > 0``), plus the detached mean rewards
    ``reward_expert``, ``reward_agent``, ``reward_data`` and ``reward_gap`` (``reward_expert − reward_agent``).
    """

    @dataclass
    class _AcceptedKeys:
        """Keys read by the loss.

        Attributes:
            expert: sub-TensorDict of expert pairs.
            agent: sub-TensorDict of the policy's model-rollout pairs.
            data: sub-TensorDict of pairs of ``D = D_B ∪ D_E``, with their weights.
            observation: observation key inside each side.
            action: action key inside each side.
            weight: β inside ``data``.
            reward: output key of the reward network.
        """

        expert: NestedKey = "expert"
        agent: NestedKey = "agent"
        data: NestedKey = "data"
        observation: NestedKey = "observation"
        action: NestedKey = "action"
        weight: NestedKey = "weight"
        reward: NestedKey = "learned_reward"

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys
    reward_network: TensorDictModule
    reward_network_params: TensorDictParams
    target_reward_network_params: TensorDictParams
    out_keys = ["loss_reward", "loss_reward_reg", "reward_expert", "reward_agent", "reward_data", "reward_gap"]

    def __init__(self, reward_network: TensorDictModule, *, normalizer: float = 1.0, reg_coef: float = 1.0):
        if reg_coef < 0:
            raise ValueError(f"reg_coef must be ≥ 0, got {reg_coef}")
        super().__init__()
        self._set_in_keys()
        self.normalizer, self.reg_coef = float(normalizer), float(reg_coef)
        self.convert_to_functional(reward_network, "reward_network", create_target_params=False)

    def _set_in_keys(self):
        k = self.tensor_keys
        self.in_keys = [(side, key) if isinstance(side, str) else (*side, key)
                        for side in (k.expert, k.agent, k.data) for key in (k.observation, k.action)]
        self.in_keys.append((k.data, k.weight) if isinstance(k.data, str) else (*k.data, k.weight))

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        self._set_in_keys()

    def _side(self, td: TensorDictBase, side_key: NestedKey, name: str, extra: tuple = ()) -> TensorDictBase:
        side = td.get(side_key, None)
        if side is None:
            raise KeyError(f"CLARERewardLoss needs a {name!r} sub-TensorDict at key {side_key!r}")
        keys = (self.tensor_keys.observation, self.tensor_keys.action, *extra)
        missing = [k for k in keys if k not in side.keys(include_nested=True)]
        if missing:
            raise KeyError(f"{name} batch lacks {missing}")
        if side.batch_dims != 1 or side.numel() == 0:
            raise ValueError(f"the {name} batch must be flat and non-empty, got shape {tuple(side.shape)}")
        for k in keys:
            if not torch.isfinite(side.get(k)).all():
                raise ValueError(f"{name} {k} holds NaN/inf values")
        return side

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        k = self.tensor_keys
        sides = {"expert": self._side(tensordict, k.expert, "expert"),
                 "agent": self._side(tensordict, k.agent, "agent"),
                 "data": self._side(tensordict, k.data, "data", (k.weight,))}
        r = {}
        with self.reward_network_params.to_module(self.reward_network):
            for name, side in sides.items():
                out = self.reward_network(side.select(k.observation, k.action).copy()).get(k.reward)
                r[name] = out.reshape(side.shape)  # [B]: a weight [B] must not broadcast against [B, 1]
        beta = sides["data"].get(k.weight).reshape(sides["data"].shape)
        z = self.normalizer
        out = {"loss_reward": z * r["agent"].mean() - (beta * r["data"]).mean() - r["expert"].mean()}
        if self.reg_coef > 0:
            squares = torch.cat([r["agent"], r["data"]]).pow(2)
            out["loss_reward_reg"] = self.reg_coef * z * squares.mean()
        mean = {name: v.detach().mean() for name, v in r.items()}
        out.update(reward_expert=mean["expert"], reward_agent=mean["agent"], reward_data=mean["data"],
                   reward_gap=mean["expert"] - mean["agent"])
        return TensorDict(out, batch_size=[])
