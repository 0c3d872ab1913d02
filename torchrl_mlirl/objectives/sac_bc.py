"""``SACBCLoss``: TorchRL's ``SACLoss`` plus a behaviour-cloning term on the dataset's rows of each minibatch.

TD3+BC's regulariser (Fujimoto & Gu, "A Minimalist Approach to Offline Reinforcement Learning", 2021) for the
model-based SAC of the policy phase: on the rows whose action is the dataset's (a boolean mask, key ``real``), the
deterministic action ``tanh(loc(s))`` is pulled towards the dataset's ``a``,

    loss_bc = coef · |loss_actor| · Σ_i m_i ‖tanh(loc(s_i)) − a_i‖²/|A| / Σ_i m_i     (|loss_actor| detached)

TD3+BC scales its critic term by ``α / mean|Q|`` (α = 2.5) and leaves the BC term at weight 1; multiplying
through by ``mean|Q| / α`` (its BC term is ``F.mse_loss``, a mean over rows and action dims) gives the same balance with SAC's actor loss left as it is, and ``|loss_actor|``
(``mean(α_SAC·log π − min Q)`` ≈ ``−mean Q``) stands for ``mean|Q|``: ``coef = 1/α = 0.4`` is TD3+BC's weight, at
any scale of the reward. The model rows (the policy's own actions) carry no BC term. Everything else is
``SACLoss``'s: its keys, its ``loss_actor``/``loss_qvalue``/``loss_alpha`` and their gradients.

Example:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> from torchrl.objectives import SACLoss
    >>> from torchrl_mlirl.modules import make_qvalue, make_sac_actor
    >>> from torchrl_mlirl.objectives import SACBCLoss
    >>> actor, qvalue = make_sac_actor(3, 1, (8,)), make_qvalue(3, 1, (8,))
    >>> sac = SACLoss(actor, qvalue, action_spec=actor.spec)
    >>> loss = SACBCLoss(sac, coef=0.4)
    >>> n = 6
    >>> td = TensorDict(observation=torch.randn(n, 3), action=torch.rand(n, 1) * 2 - 1,
    ...                 real=torch.arange(n) < 3, next=TensorDict(observation=torch.randn(n, 3),
    ...                 reward=torch.randn(n, 1), done=torch.zeros(n, 1, dtype=torch.bool),
    ...                 terminated=torch.zeros(n, 1, dtype=torch.bool), batch_size=[n]), batch_size=[n])
    >>> sorted(k for k in loss(td).keys() if k.startswith("loss"))
    ['loss_actor', 'loss_alpha', 'loss_bc', 'loss_qvalue']
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.objectives import LossModule, SACLoss


class SACBCLoss(LossModule):
    """``SACLoss`` with TD3+BC's behaviour-cloning term on the masked rows.

    Args:
        sac_loss: the ``SACLoss`` (its actor is a :func:`~torchrl_mlirl.modules.make_sac_actor` whose first module
            writes ``loc``; the target updater and optimiser keep tracking ``sac_loss`` itself).
        coef: the weight of the BC term relative to ``|loss_actor|`` (TD3+BC's ``1/α``: 0.4); ``> 0``.

    Input: ``SACLoss``'s keys plus ``real`` ``[B]`` (bool: the rows whose action is the dataset's).
    Output: ``SACLoss``'s entries plus ``loss_bc`` and the detached ``bc_mse`` (the masked mean squared difference, per
    action dim, between the deterministic and the dataset's action).
    """

    @dataclass
    class _AcceptedKeys:
        """Keys read by the BC term.

        Attributes:
            observation: the observation the actor reads.
            action: the dataset's action.
            mask: bool ``[B]``, the rows the BC term applies to.
            loc: the pre-tanh mean the actor's first module writes.
        """

        observation: NestedKey = "observation"
        action: NestedKey = "action"
        mask: NestedKey = "real"
        loc: NestedKey = "loc"

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys
    out_keys = ["loss_actor", "loss_qvalue", "loss_alpha", "loss_bc", "bc_mse"]

    def __init__(self, sac_loss: SACLoss, *, coef: float = 0.4):
        if not coef > 0:
            raise ValueError(f"SACBCLoss needs a coef > 0, got {coef} (without the term, use the SACLoss itself)")
        super().__init__()
        self._set_in_keys()
        self.sac_loss, self.coef = sac_loss, float(coef)
        self.loc_module = sac_loss.actor_network.module[0]  # observation -> loc, scale (shares the actor's params)

    def _set_in_keys(self):
        self._in_keys = [self.tensor_keys.observation, self.tensor_keys.action, self.tensor_keys.mask]

    def _forward_value_estimator_keys(self, **kwargs) -> None:
        pass

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        keys = self.tensor_keys
        mask = tensordict.get(keys.mask, None)
        if mask is None:
            raise KeyError(f"SACBCLoss needs {keys.mask!r}, the mask of the rows whose action is the dataset's")
        out = self.sac_loss(tensordict)
        m = mask.reshape(-1).to(torch.float32)
        if m.sum() == 0:
            raise ValueError("SACBCLoss got a minibatch without dataset rows (the mask is all False): set real_ratio > 0")
        # SACLoss's actor loss writes the (grad-carrying) loc of these observations into the batch: reuse it rather
        # than run the actor a second time; a batch it did not write into gets its own forward
        loc = tensordict.get(keys.loc, None)
        if loc is None or not loc.requires_grad:
            loc = self.loc_module(tensordict.select(keys.observation)).get(keys.loc)
        sq = (torch.tanh(loc) - tensordict.get(keys.action)).pow(2).mean(-1).reshape(-1)
        mse = (sq * m).sum() / m.sum()
        out.set("loss_bc", self.coef * out.get("loss_actor").detach().abs() * mse)
        out.set("bc_mse", mse.detach())
        return out
