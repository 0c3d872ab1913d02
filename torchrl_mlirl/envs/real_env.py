"""The real Gymnasium MuJoCo environment in TorchRL form (used for online SAC and evaluation only).

Example:
    >>> from torchrl_mlirl.envs.real_env import make_real_env
    >>> env = make_real_env("hopper", seed=0)
    >>> env.rollout(3)["next", "observation"].shape
    torch.Size([3, 11])
    >>> make_real_env("hopper", seed=0, num_envs=4).rollout(3)["next", "observation"].shape
    torch.Size([4, 3, 11])
"""

from __future__ import annotations

from functools import partial

from torchrl.envs import DoubleToFloat, GymWrapper, TransformedEnv

from ..tasks import get_task, make_gym


def make_real_env(task: str, seed: int | None = None, device: str = "cpu",
                  num_envs: int | None = None) -> TransformedEnv:
    """The task's Gymnasium env (actions in ``[-1, 1]``) wrapped for TorchRL, with float32 observations and
    rewards; the v5 TimeLimit of 1000 steps sets ``truncated``.

    ``num_envs``: that many copies stepped together (a Gymnasium ``SyncVectorEnv``, batch size ``[num_envs]``,
    one policy call per step for all of them). Gymnasium's auto-reset is off: TorchRL resets the copies that are
    done (``step_and_maybe_reset``). Copy ``i`` is seeded ``seed + i``, so its first episode is the one
    ``make_real_env(task, seed + i)`` starts with."""
    env_id = get_task(task).env_id
    if num_envs is None:
        base = GymWrapper(make_gym(env_id), device=device)
    else:
        if num_envs < 1:
            raise ValueError(f"num_envs must be at least 1, got {num_envs}")
        import gymnasium as gym

        vec = gym.vector.SyncVectorEnv([partial(make_gym, env_id)] * num_envs,
                                       autoreset_mode=gym.vector.AutoresetMode.DISABLED)
        base = GymWrapper(vec, device=device)
    env = TransformedEnv(base, DoubleToFloat())
    if seed is not None:
        env.set_seed(seed)
    return env
