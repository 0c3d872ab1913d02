"""The benchmark tasks: Gymnasium ids, sizes, termination functions and D4RL reference returns.

Example:
    >>> from torchrl_mlirl.tasks import get_task
    >>> t = get_task("hopper")
    >>> t.env_id, t.obs_dim, t.act_dim
    ('Hopper-v5', 11, 3)
    >>> round(t.d4rl_normalized(3234.3), 1)
    100.0
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class TaskSpec:
    name: str
    """Short task name used in configs, dataset folders and result files (``hopper``)."""
    env_id: str
    """Gymnasium id of the real environment (``Hopper-v5``)."""
    obs_dim: int
    """Observation size of the v5 env."""
    act_dim: int
    """Action size of the v5 env (actions live in ``[-1, 1]``)."""
    termination: str
    """Name of the termination function (see ``torchrl_mlirl.envs.termination``)."""
    d4rl_random: float | None = None
    """D4RL's random-policy reference return (for the normalised score), ``None`` if D4RL has none."""
    d4rl_expert: float | None = None
    """D4RL's expert reference return."""

    def d4rl_normalized(self, ret: float) -> float | None:
        """``100 · (R − R_random) / (R_expert − R_random)``, or ``None`` without references."""
        if self.d4rl_random is None or self.d4rl_expert is None:
            return None
        return 100.0 * (ret - self.d4rl_random) / (self.d4rl_expert - self.d4rl_random)


TASKS: dict[str, TaskSpec] = {
    "hopper": TaskSpec("hopper", "Hopper-v5", 11, 3, "hopper", -20.272305, 3234.3),
    "halfcheetah": TaskSpec("halfcheetah", "HalfCheetah-v5", 17, 6, "halfcheetah", -280.178953, 12135.0),
    "walker2d": TaskSpec("walker2d", "Walker2d-v5", 17, 6, "walker2d", 1.629008, 4592.3),
    # The quick-start task of scripts/train_mlirl.py (actions rescaled from [-3, 3] to [-1, 1]).
    "inverted_pendulum": TaskSpec("inverted_pendulum", "InvertedPendulum-v5", 4, 1, "inverted_pendulum"),
}


def make_gym(env_id: str):
    """``gymnasium.make(env_id)`` with actions rescaled to ``[-1, 1]`` where the env's box differs."""
    import gymnasium as gym
    import numpy as np

    env = gym.make(env_id)
    box = env.action_space
    if not (np.allclose(box.low, -1.0) and np.allclose(box.high, 1.0)):
        one = np.ones(box.shape, dtype=np.float32)
        env = gym.wrappers.RescaleAction(env, -one, one)
    return env


def get_task(name_or_env_id: str) -> TaskSpec:
    """Find a task by short name (``hopper``), Gymnasium id (``Hopper-v5``) or D4RL/Minari id
    (``hopper-medium-v2``, ``mujoco/hopper/medium-v0``)."""
    key = name_or_env_id.lower().replace("mujoco/", "").replace("invertedpendulum", "inverted_pendulum")
    for name, spec in TASKS.items():
        if key == name or key == spec.env_id.lower() or key.startswith(name + "-") or key.startswith(name + "/"):
            return spec
    raise ValueError(f"unknown task {name_or_env_id!r}; known: {sorted(TASKS)}")
