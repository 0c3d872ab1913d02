"""Expert actors stored as plain ``.npz`` weights (the ``shared/experts`` layout).

Layout (PyTorch ``nn.Linear`` convention, float32): ``l1.weight [256, obs]``, ``l1.bias``, ``l2.weight
[256, 256]``, ``l2.bias``, ``mu.weight [act, 256]``, ``mu.bias``, ``log_std.weight [act, 256]``,
``log_std.bias``. Deterministic action ``tanh(mu(relu(l2(relu(l1(obs))))))``; stochastic
``tanh(u), u ~ N(mu, exp(clamp(log_std, -20, 2)))``.

Example:
    >>> import numpy as np, tempfile, os, torch
    >>> from torchrl_mlirl.data.experts import NpzExpertActor
    >>> rng = np.random.default_rng(0); f = lambda *s: rng.normal(size=s).astype("float32")
    >>> p = os.path.join(tempfile.mkdtemp(), "toy.npz")
    >>> np.savez(p, **{"l1.weight": f(256, 11), "l1.bias": f(256), "l2.weight": f(256, 256), "l2.bias": f(256),
    ...                "mu.weight": f(3, 256), "mu.bias": f(3), "log_std.weight": f(3, 256), "log_std.bias": f(3)})
    >>> actor = NpzExpertActor.from_npz(p)
    >>> actor(torch.zeros(5, 11)).shape
    torch.Size([5, 3])
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import torch
from tensordict.nn import TensorDictModule
from torch import nn

_KEYS = ("l1.weight", "l1.bias", "l2.weight", "l2.bias", "mu.weight", "mu.bias", "log_std.weight", "log_std.bias")


class NpzExpertActor(nn.Module):
    """A tanh-Gaussian MLP actor, ``obs [*B, obs_dim] → action [*B, act_dim]``.

    ``stochastic=False`` returns ``tanh(mu)``; ``stochastic=True`` samples (as D4RL's expert datasets do).
    """

    def __init__(self, weights: dict[str, torch.Tensor], stochastic: bool = False):
        super().__init__()
        missing = [k for k in _KEYS if k not in weights]
        if missing:
            raise KeyError(f"expert weights lack {missing}")
        self.l1 = nn.Linear(*weights["l1.weight"].T.shape)
        self.l2 = nn.Linear(*weights["l2.weight"].T.shape)
        self.mu = nn.Linear(*weights["mu.weight"].T.shape)
        self.log_std = nn.Linear(*weights["log_std.weight"].T.shape)
        self.load_state_dict({k: torch.as_tensor(weights[k], dtype=torch.float32) for k in _KEYS})
        self.requires_grad_(False)
        self.stochastic = stochastic

    @classmethod
    def from_npz(cls, path: str | os.PathLike, stochastic: bool = False) -> NpzExpertActor:
        with np.load(path) as z:
            return cls({k: torch.from_numpy(z[k]) for k in z.files}, stochastic=stochastic)

    @property
    def obs_dim(self) -> int:
        return self.l1.in_features

    @property
    def act_dim(self) -> int:
        return self.mu.out_features

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        h = torch.relu(self.l2(torch.relu(self.l1(obs))))
        mu = self.mu(h)
        if not self.stochastic:
            return torch.tanh(mu)
        std = self.log_std(h).clamp(-20.0, 2.0).exp()
        return torch.tanh(mu + std * torch.randn_like(mu))

    def as_policy(self) -> TensorDictModule:
        """The actor as a TorchRL policy (``observation`` → ``action``)."""
        return TensorDictModule(self, in_keys=["observation"], out_keys=["action"])


def load_expert(path: str | os.PathLike, task: str, stochastic: bool = False) -> NpzExpertActor:
    """Load the expert of ``task`` from a ``.npz`` file, or from a folder holding ``<task>_*.npz``.

    Raises if the expert's sizes do not match the task's observation and action sizes.
    """
    from ..tasks import get_task

    spec = get_task(task)
    path = Path(path)
    if path.is_dir():
        found = sorted(path.glob(f"{spec.name}_*.npz")) or sorted(path.glob(f"{spec.name}*.npz"))
        if not found:
            raise FileNotFoundError(f"no expert file for {spec.name!r} in {path} (expected {spec.name}_*.npz)")
        path = found[0]
    actor = NpzExpertActor.from_npz(path, stochastic=stochastic)
    if (actor.obs_dim, actor.act_dim) != (spec.obs_dim, spec.act_dim):
        raise ValueError(
            f"expert {path} has obs/act dims {(actor.obs_dim, actor.act_dim)}, but {spec.env_id} has "
            f"{(spec.obs_dim, spec.act_dim)}"
        )
    return actor
