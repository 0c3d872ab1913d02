"""The real Gymnasium MuJoCo environment in TorchRL form (used for online SAC and evaluation only).

Example:
    >>> from torchrl_mlirl.envs.real_env import make_real_env
    >>> env = make_real_env("hopper", seed=0)
    >>> env.rollout(3)["next", "observation"].shape
    torch.Size([3, 11])
"""

from __future__ import annotations

from torchrl.envs import DoubleToFloat, GymWrapper, TransformedEnv

from ..tasks import get_task, make_gym


def make_real_env(task: str, seed: int | None = None, device: str = "cpu") -> TransformedEnv:
    """The task's Gymnasium env (actions in ``[-1, 1]``) wrapped for TorchRL, with float32 observations and
    rewards; the v5 TimeLimit of 1000 steps sets ``truncated``."""
    env = TransformedEnv(GymWrapper(make_gym(get_task(task).env_id), device=device), DoubleToFloat())
    if seed is not None:
        env.set_seed(seed)
    return env
