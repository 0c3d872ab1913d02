"""``rollout_until_done``: play a policy in a batched env until every row has ended, without resetting any row.

TorchRL's ``env.rollout(break_when_any_done=False)`` resets a row where it ends and plays on; in the model env a
reset draws fresh start states from the env's generator, which would move the model noise every later rollout
meets. The reward step's agent side, the model's estimated return and the diagnostics want each row's first
episode only, with a mask of its valid steps: this steps the env from the given states, stops once every row has
ended (or after ``max_steps``) and marks each row's steps up to and including its first ``done``. A row that has
ended is still stepped (a batched env steps all rows) but its later steps are masked out.

Example:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> from torchrl_mlirl.modules import GaussianEnsemble
    >>> from torchrl_mlirl.envs import EnsembleModelEnv, rollout_until_done
    >>> model = GaussianEnsemble(11, 3, num_members=3, num_elites=2, hidden=(32, 32))
    >>> starts = torch.randn(8, 11) * 0.1 + 1.0
    >>> env = EnsembleModelEnv(model, start_states=starts, batch_size=[8], termination="hopper")
    >>> td = env.reset(TensorDict(observation=starts, batch_size=[8]), set_state=True)
    >>> out = rollout_until_done(env, env.rand_action, td, max_steps=5)
    >>> out["mask"].shape == out["observation"].shape[:2] == out["next", "reward"].shape[:2]
    True
    >>> bool(out["mask"][:, 0].all())  # every row's first step is valid
    True
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.envs import EnvBase


def rollout_until_done(env: EnvBase, policy: Callable[[TensorDictBase], TensorDictBase],
                       tensordict: TensorDictBase, max_steps: int,
                       carry: Sequence[NestedKey] = ("observation",)) -> TensorDictBase:
    """Step ``env`` (batch ``[N]``) with ``policy`` from ``tensordict`` for at most ``max_steps`` steps, stopping
    once every row has ended; no row is reset.

    Args:
        env: a batched env with a one-dimensional batch ``[N]`` (the model env).
        policy: called on each step's input (its exploration type is the caller's context).
        tensordict: the first step's input ``[N]``, e.g. ``env.reset(td, set_state=True)``.
        max_steps: the most steps played.
        carry: the keys a step's ``next`` hands to the following step (the env's state).

    Returns:
        The steps stacked along a new dim 1, ``[N, T]`` (``T ≤ max_steps``), each with the ``carry`` keys, what
        ``policy`` wrote and the step's ``next``; and ``mask [N, T]``: True at a row's steps up to and including
        its first ``done``.
    """
    if len(env.batch_size) != 1:
        raise ValueError(f"rollout_until_done needs an env with a one-dimensional batch, got {tuple(env.batch_size)}")
    n = env.batch_size[0]
    live = torch.ones(n, dtype=torch.bool, device=env.device)
    td = tensordict.select(*carry)
    steps = []
    for _ in range(max_steps):
        td = env.step(policy(td))
        td["mask"] = live  # live is rebound below, never changed in place
        steps.append(td)
        live = live & ~td["next", "done"].reshape(n)
        if not live.any():
            break
        td = td["next"].select(*carry)
    return torch.stack(steps, dim=1)
