"""Offline imitation baselines on the same data as ML-IRL: IQ-Learn and ValueDICE (``torchrl_mlirl.objectives``).

Each update samples an ``expert`` minibatch from the demos and a ``policy`` minibatch from the reward-free dataset
transitions (the true reward is dropped on entry), or, with ``policy_data="demos"`` (``--method valuedice_demos``:
the paper's ValueDICE, "we only use the expert demonstrations to train their agents"), from the demos as well, and takes one Adam step on ``loss_qvalue``/``loss_nu`` +
``loss_actor`` (the losses detach what the other side owns, so one backward serves both; the actor and the critic
have their own learning rates). Scored with the same deterministic real-env evaluation as ML-IRL; resumable from
``workdir/checkpoint.pt``; writes ``summary.json`` with the shared fields (``reward_pearson`` stays null: neither
method is scored here on a recovered reward).

Example (tiny sizes):
    >>> import tempfile, numpy as np
    >>> from torchrl_mlirl.data.build import collect_transitions
    >>> from torchrl_mlirl.data.demos import ExpertDemos
    >>> from torchrl_mlirl.trainers.offline_il import OfflineILConfig, OfflineILTrainer
    >>> rng = np.random.default_rng(0)
    >>> td, _ = collect_transitions("Hopper-v5", lambda o: rng.uniform(-1, 1, 3), 300, seed=3, desc="doc")
    >>> demos = ExpertDemos.from_transitions(td, num_trajectories=2)
    >>> cfg = OfflineILConfig(task="hopper", method="valuedice", num_steps=10, eval_every=10, eval_episodes=1,
    ...                       num_cells=(32, 32), batch_size=32)
    >>> summary = OfflineILTrainer(cfg, td, demos, tempfile.mkdtemp()).train()
    >>> summary["method"], summary["gradient_steps"]
    ('valuedice', 10)
"""

from __future__ import annotations

import os
from dataclasses import dataclass

from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.objectives import SoftUpdate

from ..data.datasets import validate_transitions
from ..data.demos import ExpertDemos
from ..modules import make_qvalue, make_sac_actor
from ..objectives import IQLearnLoss, ValueDICELoss
from ..optim import adam
from .offline import OfflineConfig, OfflinePolicyTrainer

METHODS = ("iqlearn", "valuedice")
# (actor, critic) learning rates of each paper: IQ-Learn's offline setting; ValueDICE (Kostrikov et al., 2020)
PAPER_LRS = {"iqlearn": (3e-5, 3e-4), "valuedice": (1e-5, 1e-3)}
_KEYS = ("observation", "action", ("next", "observation"), ("next", "terminated"))


@dataclass
class OfflineILConfig(OfflineConfig):
    method: str = "iqlearn"
    """``iqlearn`` or ``valuedice``."""
    policy_data: str = "dataset"
    """Where the ``policy`` side (ValueDICE's replay, IQ-Learn's offline pairs) comes from: ``"dataset"``, the
    reward-free dataset; ``"demos"``, the demos themselves (the paper trains ValueDICE so; the run's method is then
    named ``<method>_demos``, and no dataset is read)."""
    actor_lr: float | None = None
    """Actor learning rate; ``None``: the method's paper value, set on construction (IQ-Learn 3e-5, ValueDICE 1e-5)."""
    critic_lr: float | None = None
    """Q (IQ-Learn) or ν (ValueDICE) learning rate; ``None``: the paper's (IQ-Learn 3e-4, ValueDICE 1e-3)."""
    gamma: float = 0.99
    """Discount."""
    alpha: float = 0.01
    """IQ-Learn's fixed entropy temperature."""
    chi2_coef: float | None = 0.5
    """IQ-Learn's χ² regulariser coefficient ``c`` (``None``: off)."""
    chi2_samples: str = "all"
    """IQ-Learn's χ² pairs: ``"all"`` (expert and dataset, the authors' offline setting) or ``"expert"``."""
    target_tau: float | None = None
    """IQ-Learn: bootstrap ``V(s')`` from a target critic, Polyak-averaged at this rate after each step (the
    authors' MuJoCo configs: ``use_target`` with τ 0.005); ``None``: from the live critic (the committed runs)."""
    replay_regularization: float = 0.1
    """ValueDICE's weight α of the dataset pairs."""
    grad_penalty_coef: float = 10.0
    """ValueDICE's gradient-penalty coefficient."""
    orthogonal_reg_coef: float = 0.0
    """ValueDICE's orthogonality penalty on the actor's weight matrices (the authors' 1e-4); 0: off."""

    def __post_init__(self):
        if self.method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, got {self.method!r}")
        if self.policy_data not in ("dataset", "demos"):
            raise ValueError(f"policy_data must be 'dataset' or 'demos', got {self.policy_data!r}")
        if self.target_tau is not None and (self.method != "iqlearn" or not 0 < self.target_tau <= 1):
            raise ValueError(f"target_tau is IQ-Learn's, in (0, 1]; got {self.target_tau!r} for {self.method}")
        actor_lr, critic_lr = PAPER_LRS[self.method]
        self.actor_lr = actor_lr if self.actor_lr is None else self.actor_lr
        self.critic_lr = critic_lr if self.critic_lr is None else self.critic_lr


class OfflineILTrainer(OfflinePolicyTrainer):
    """IQ-Learn or ValueDICE on ``demos`` (expert side) and ``transitions`` (the offline dataset, reward unused; with
    ``policy_data="demos"`` the demos again, and ``transitions`` may be ``None``)."""

    def __init__(self, config: OfflineILConfig, transitions: TensorDict | None, demos: ExpertDemos,
                 workdir: str | os.PathLike, resume: bool = True):
        cfg = config
        if cfg.policy_data == "dataset":
            if transitions is None:
                raise ValueError("policy_data='dataset' needs the dataset's transitions")
            validate_transitions(transitions, task=cfg.task)
        self.method = cfg.method if cfg.policy_data == "dataset" else f"{cfg.method}_demos"
        super().__init__(cfg, demos, workdir)
        d, a = self.task.obs_dim, self.task.act_dim
        self.actor = make_sac_actor(d, a, cfg.num_cells, obs_stats=self.obs_stats).to(self.device)
        critic = make_qvalue(d, a, cfg.num_cells, obs_stats=self.obs_stats).to(self.device)
        if cfg.method == "iqlearn":
            self.loss = IQLearnLoss(self.actor, critic, gamma=cfg.gamma, alpha=cfg.alpha, chi2_coef=cfg.chi2_coef,
                                    chi2_samples=cfg.chi2_samples, target_critic=cfg.target_tau is not None)
            self.critic_key, critic_params = "loss_qvalue", self.loss.qvalue_network_params
        else:
            self.loss = ValueDICELoss(self.actor, critic, gamma=cfg.gamma,
                                      replay_regularization=cfg.replay_regularization,
                                      grad_penalty_coef=cfg.grad_penalty_coef,
                                      orthogonal_reg_coef=cfg.orthogonal_reg_coef)
            self.critic_key, critic_params = "loss_nu", self.loss.nu_network_params
        self.loss.to(self.device)
        self.target_update = None if cfg.target_tau is None else SoftUpdate(self.loss, tau=cfg.target_tau)
        self.optim = adam([{"params": list(self.loss.actor_network_params.values(True, True)), "lr": cfg.actor_lr},
                           {"params": list(critic_params.values(True, True)), "lr": cfg.critic_lr}], lr=cfg.critic_lr)
        dev = self.device
        expert = demos.transitions().select(*_KEYS).to(dev)
        expert["action"] = expert["action"].clamp(-1 + 1e-3, 1 - 1e-3)  # tanh log-density finite (IQ-Learn's V)
        self.expert_buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(expert.shape[0], device=dev))
        self.expert_buffer.extend(expert)
        policy = expert if cfg.policy_data == "demos" else transitions.select(*_KEYS).to(dev).clone()
        self.data_buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(policy.shape[0], device=dev))
        self.data_buffer.extend(policy)  # the true reward is left behind
        self.maybe_resume(resume)

    def update(self) -> TensorDict:
        """One gradient step on an expert and a dataset minibatch."""
        n = self.cfg.batch_size
        out = self.loss(TensorDict(expert=self.expert_buffer.sample(n).select(*_KEYS),
                                   policy=self.data_buffer.sample(n).select(*_KEYS)))
        loss = out[self.critic_key] + out["loss_actor"]
        self.optim.zero_grad(set_to_none=True)
        loss.backward()
        self.optim.step()
        if self.target_update is not None:
            self.target_update.step()
        return out.detach()
