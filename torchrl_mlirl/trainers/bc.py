"""Behaviour cloning on the expert demonstrations (the paper's BC baseline: demos only), with TorchRL ``BCLoss``.

The actor is the same tanh-Gaussian SAC actor as ML-IRL's; the loss is its negative log-likelihood of the expert
actions (clamped to ``±(1 − 1e-3)``, where the tanh log-density is finite). Scored with the same deterministic
real-env evaluation as ML-IRL, and resumable in the same way.

Example (tiny sizes):
    >>> import tempfile, numpy as np
    >>> from torchrl_mlirl.data.build import collect_transitions
    >>> from torchrl_mlirl.data.demos import ExpertDemos
    >>> from torchrl_mlirl.trainers.bc import BCConfig, BCTrainer
    >>> rng = np.random.default_rng(0)
    >>> td, _ = collect_transitions("Hopper-v5", lambda o: rng.uniform(-1, 1, 3), 200, seed=3, desc="doc")
    >>> demos = ExpertDemos.from_transitions(td, num_trajectories=2)
    >>> cfg = BCConfig(task="hopper", num_steps=20, eval_every=20, eval_episodes=1, num_cells=(32, 32))
    >>> summary = BCTrainer(cfg, demos, tempfile.mkdtemp()).train()
    >>> summary["method"], summary["gradient_steps"]
    ('bc', 20)
"""

from __future__ import annotations

import os
from dataclasses import dataclass

from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.objectives import BCLoss

from ..data.demos import ExpertDemos
from ..modules import make_sac_actor
from ..optim import adam
from .offline import OfflineConfig, OfflinePolicyTrainer


@dataclass
class BCConfig(OfflineConfig):
    dataset_type: str = "demos"
    """The cell's dataset type, recorded in the summary (BC learns from the demonstrations only)."""
    lr: float = 1e-4
    """Adam learning rate."""
    weight_decay: float = 0.0
    """Adam (coupled L2) weight decay."""
    obs_norm: bool = True
    """Standardise observations by the demos' per-dimension mean and std (+ 1e-3) in front of the actor (see
    ``OfflineConfig.obs_norm``). On by default for BC: on hopper medium-expert (5 demos, 50k steps, 3 seeds) BC
    scores L10 94.4 ± 15.4% of the demonstrator with it and 30.8 ± 2.6% on raw observations
    (``benchmarks/results/``, ``benchmarks/results/earlier/bc_raw/``)."""


class BCTrainer(OfflinePolicyTrainer):
    """Behaviour cloning of ``demos`` with a resumable state in ``workdir/checkpoint.pt``."""

    method = "bc"

    def __init__(self, config: BCConfig, demos: ExpertDemos, workdir: str | os.PathLike, resume: bool = True):
        super().__init__(config, demos, workdir)
        cfg = config
        self.actor = make_sac_actor(self.task.obs_dim, self.task.act_dim, cfg.num_cells,
                                    obs_stats=self.obs_stats).to(self.device)
        self.loss = BCLoss(self.actor).to(self.device)  # no loss_function: the NLL of the expert action under the actor
        self.optim = adam(self.loss.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
        pairs = demos.transitions().select("observation", "action").to(self.device)
        pairs["action"] = pairs["action"].clamp(-1 + 1e-3, 1 - 1e-3)
        self.buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(pairs.shape[0], device=self.device))
        self.buffer.extend(pairs)
        self.maybe_resume(resume)

    def update(self) -> TensorDict:
        out = self.loss(self.buffer.sample(self.cfg.batch_size))
        self.optim.zero_grad(set_to_none=True)
        out["loss_bc"].backward()
        self.optim.step()
        return out.detach()
