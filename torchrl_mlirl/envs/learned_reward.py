"""``LearnedReward``: the reward of an env step, or of a sampled transition, is set to r_θ(s, a).

On an env (``TransformedEnv``), ``_step`` sees the root TensorDict (``s_t``, ``a_t``) and writes the reward of
the next TensorDict. On a replay buffer (``ReplayBuffer(transform=...)``), ``forward`` relabels
``("next", "reward")`` of sampled transitions with the *current* θ: stored rewards would go stale as θ changes.
The reward module is held by reference, so it shares its parameters with the loss that trains it.

Put it before :class:`UncertaintyPenalty` (``reward = r_θ − λ·U``). With ``scale`` (a 0-dim tensor, also held by
reference), the reward set is ``scale · r_θ``: the trainer's ``reward_std`` option keeps r_θ's spread over the data
fixed this way while the reward loss trains the unscaled r_θ.

Example:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> from torchrl_mlirl.modules import make_reward_model
    >>> from torchrl_mlirl.envs import LearnedReward
    >>> t = LearnedReward(make_reward_model(11, 3))
    >>> td = TensorDict(observation=torch.randn(4, 11), action=torch.randn(4, 3),
    ...                 next=TensorDict(reward=torch.full((4, 1), 123.0), batch_size=[4]), batch_size=[4])
    >>> bool((t(td)["next", "reward"] != 123.0).all())
    True
    >>> half = LearnedReward(t.reward_module, scale=torch.tensor(0.5))  # [4, 1] rewards, half of r_θ
    >>> torch.allclose(half(td.clone())["next", "reward"], 0.5 * t(td.clone())["next", "reward"])
    True
"""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import Transform


class LearnedReward(Transform):
    """Set ``reward`` to r_θ(observation, action), without gradient into θ.

    Args:
        reward_module: a ``TensorDictModule`` reading ``observation``/``action`` and writing ``reward_module_key``.
        reward_module_key: the reward module's output key (``"learned_reward"``).
        reward_key: the reward entry to set (``"reward"``; ``("next", "reward")`` on the replay-buffer path).
        add: add r_θ to the existing reward instead of replacing it.
        scale: a 0-dim tensor that multiplies r_θ, read at each call (update it in place); ``None``: 1.
    """

    def __init__(self, reward_module: TensorDictModuleBase, reward_module_key: str = "learned_reward",
                 reward_key: str = "reward", add: bool = False, scale: torch.Tensor | None = None):
        super().__init__(in_keys=["observation", "action"], out_keys=[reward_key])
        self.reward_module = reward_module
        self.reward_module_key = reward_module_key
        self.reward_key = reward_key
        self.add = add
        self.scale = scale

    @torch.no_grad()
    def _reward(self, td: TensorDictBase) -> torch.Tensor:
        missing = [k for k in ("observation", "action") if k not in td.keys()]
        if missing:
            raise KeyError(f"LearnedReward needs {missing} in the TensorDict")
        out = self.reward_module(td.select("observation", "action").copy())
        r = out.get(self.reward_module_key).reshape(*td.shape, 1)
        return r if self.scale is None else r * self.scale

    def _set(self, target: TensorDictBase, r: torch.Tensor) -> None:
        if self.add:
            r = target.get(self.reward_key) + r
        target.set(self.reward_key, r)

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        self._set(next_tensordict, self._reward(tensordict))
        return next_tensordict

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """Replay-buffer path: relabel ``("next", reward_key)`` of stored transitions."""
        self._set(tensordict.get("next"), self._reward(tensordict))
        return tensordict
