"""SAC actor and Q-networks in TorchRL form, shaped as in the ML-IRL reference code: 3 hidden
layers of 256 ReLU units for the actor and each critic, a tanh-Gaussian actor with log-std clamped to [−20, 2].

Example:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> from torchrl_mlirl.modules import make_sac_actor, make_qvalue
    >>> actor = make_sac_actor(obs_dim=11, act_dim=3)
    >>> q = make_qvalue(obs_dim=11, act_dim=3)
    >>> td = actor(TensorDict(observation=torch.randn(4, 11), batch_size=[4]))
    >>> td["action"].shape, td["action_log_prob"].shape
    (torch.Size([4, 3]), torch.Size([4]))
    >>> q(td)["state_action_value"].shape
    torch.Size([4, 1])
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.data import Bounded
from torchrl.envs.utils import ExplorationType
from torchrl.modules import MLP, ProbabilisticActor, TanhNormal, ValueOperator

LOG_STD_MIN, LOG_STD_MAX = -20.0, 2.0


class TanhGaussianParams(nn.Module):
    """Split ``[..., 2A]`` into ``loc [..., A]`` and ``scale = exp(clamp(log_std, -20, 2)) [..., A]``.

    The reference clamps the log-std; TorchRL's ``NormalParamExtractor`` uses a biased softplus instead.
    """

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        loc, log_std = x.chunk(2, dim=-1)
        return loc, log_std.clamp(LOG_STD_MIN, LOG_STD_MAX).exp()


def make_sac_actor(
    obs_dim: int,
    act_dim: int,
    num_cells: Sequence[int] = (256, 256, 256),
    observation_key: str = "observation",
) -> ProbabilisticActor:
    """A tanh-Gaussian SAC actor: ``observation [*B, obs_dim]`` → ``action [*B, act_dim]`` in [-1, 1].

    Writes ``loc``, ``scale``, ``action`` and ``action_log_prob``. Exploration type RANDOM by default;
    under ``set_exploration_type(ExplorationType.DETERMINISTIC)`` the action is ``tanh(loc)``.
    """
    net = nn.Sequential(
        MLP(in_features=obs_dim, out_features=2 * act_dim, num_cells=list(num_cells), activation_class=nn.ReLU),
        TanhGaussianParams(),
    )
    spec = Bounded(-1.0, 1.0, (act_dim,))
    return ProbabilisticActor(
        TensorDictModule(net, in_keys=[observation_key], out_keys=["loc", "scale"]),
        in_keys=["loc", "scale"],
        spec=spec,
        distribution_class=TanhNormal,
        # numbers, not tensors: TanhNormal makes them on the device of each call's loc (the actor may move)
        distribution_kwargs={"low": -1.0, "high": 1.0, "tanh_loc": False},
        return_log_prob=True,
        default_interaction_type=ExplorationType.RANDOM,
    )


def load_sac_actor(path, obs_dim: int, act_dim: int, num_cells: Sequence[int], name: str = "the task"
                   ) -> ProbabilisticActor:
    """A :func:`make_sac_actor` with the ``state_dict`` saved at ``path`` (read with ``weights_only=True``); a
    clear error, naming ``name`` (e.g. the env id), if the weights belong to other sizes."""
    actor = make_sac_actor(obs_dim, act_dim, num_cells)
    try:
        actor.load_state_dict(torch.load(path, weights_only=True))
    except RuntimeError as e:
        raise ValueError(f"{path} does not fit the SAC actor of {name} (obs {obs_dim}, act {act_dim}, hidden "
                         f"{tuple(num_cells)}): {e}") from None
    return actor


def make_qvalue(
    obs_dim: int,
    act_dim: int,
    num_cells: Sequence[int] = (256, 256, 256),
    observation_key: str = "observation",
    layer_norm: bool = False,
) -> ValueOperator:
    """A Q-network ``(observation, action) → state_action_value [*B, 1]`` (ReLU MLP).

    ``layer_norm=True`` puts a ``LayerNorm`` after each hidden linear layer (before the ReLU), which bounds the
    features and so how far Q can extrapolate on out-of-distribution actions (RLPD, Ball et al. 2023; used by
    offline model-based SAC variants to keep the critic from diverging on model states)."""
    norm = {"norm_class": nn.LayerNorm, "norm_kwargs": [{"normalized_shape": n} for n in num_cells]} if layer_norm else {}
    net = MLP(in_features=obs_dim + act_dim, out_features=1, num_cells=list(num_cells), activation_class=nn.ReLU,
              **norm)
    return ValueOperator(net, in_keys=[observation_key, "action"])
