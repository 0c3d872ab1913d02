"""The learned reward r_θ(s, a) as a ``TensorDictModule``.

Example:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> from torchrl_mlirl.modules import make_reward_model
    >>> r = make_reward_model(obs_dim=11, act_dim=3)
    >>> td = TensorDict(observation=torch.randn(5, 11), action=torch.randn(5, 3), batch_size=[5])
    >>> r(td)["learned_reward"].shape
    torch.Size([5, 1])
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.modules import MLP


class RewardMLP(nn.Module):
    """``(obs [*B, d], action [*B, a]) → r [*B, 1]``: an MLP on ``[obs, action]`` (or on ``obs`` alone).

    Args:
        obs_dim, act_dim: input sizes.
        num_cells: hidden widths ((256, 256) by default).
        activation: hidden activation class (ReLU).
        output_clamp: clamp the output to ``[-c, c]`` (the reference uses 10; a clamped output passes no
            gradient). ``None``: no clamp.
        state_only: ignore the action (r(s)).
        output_activation: ``None`` (a linear output, as the reference) or ``"softplus"``: a positive reward.
            The ML-IRL loss does not identify the reward's level, but an RL agent in a task whose episodes
            terminate (hopper, walker, inverted pendulum) prefers to end them early when rewards are negative;
            a positive reward carries a survival bias instead (as GAIL's ``-log(1 - D)``).
    """

    def __init__(self, obs_dim: int, act_dim: int, num_cells: Sequence[int] = (256, 256),
                 activation: type[nn.Module] = nn.ReLU, output_clamp: float | None = None, state_only: bool = False,
                 output_activation: str | None = None):
        super().__init__()
        if output_activation not in (None, "softplus"):
            raise ValueError(f"output_activation must be None or 'softplus', got {output_activation!r}")
        self.output_activation = output_activation
        self.state_only = state_only
        in_dim = obs_dim + (0 if state_only else act_dim)
        self.net = MLP(in_features=in_dim, out_features=1, num_cells=list(num_cells), activation_class=activation)
        self.output_clamp = output_clamp

    def forward(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        x = obs if self.state_only else torch.cat([obs, action], -1)
        r = self.net(x)
        if self.output_activation == "softplus":
            r = nn.functional.softplus(r)
        if self.output_clamp is not None:
            r = r.clamp(-self.output_clamp, self.output_clamp)
        return r


def make_reward_model(obs_dim: int, act_dim: int, num_cells: Sequence[int] = (256, 256),
                      activation: type[nn.Module] = nn.ReLU, output_clamp: float | None = None,
                      state_only: bool = False, out_key: str = "learned_reward",
                      output_activation: str | None = None) -> TensorDictModule:
    """r_θ as a ``TensorDictModule``: ``(observation, action) → out_key [*B, 1]`` (see :class:`RewardMLP`)."""
    net = RewardMLP(obs_dim, act_dim, num_cells, activation, output_clamp, state_only, output_activation)
    return TensorDictModule(net, in_keys=["observation", "action"], out_keys=[out_key])
