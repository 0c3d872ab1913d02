"""Offline imitation baselines on the same data as ML-IRL: IQ-Learn and ValueDICE (``torchrl_mlirl.objectives``).

Each update samples an ``expert`` minibatch from the demos and a ``policy`` minibatch from the reward-free dataset
transitions (the true reward is dropped on entry), and takes one Adam step on ``loss_qvalue``/``loss_nu`` +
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

import dataclasses
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from tqdm.auto import tqdm

from ..checkpoint import atomic_save, atomic_write_json, rng_state, safe_load, set_rng_state
from ..data.datasets import validate_transitions
from ..data.demos import ExpertDemos
from ..envs import make_real_env
from ..evaluation import evaluate_policy, run_summary
from ..loggers import make_logger
from ..metrics import percent_of
from ..modules import make_qvalue, make_sac_actor
from ..objectives import IQLearnLoss, ValueDICELoss
from ..optim import adam
from ..tasks import get_task

METHODS = ("iqlearn", "valuedice")
_KEYS = ("observation", "action", ("next", "observation"), ("next", "terminated"))


@dataclass
class OfflineILConfig:
    task: str = "hopper"
    """Task name."""
    dataset: str = "medium-expert"
    """Dataset type (recorded in the summary)."""
    method: str = "iqlearn"
    """``iqlearn`` or ``valuedice``."""
    seed: int = 0
    """Seed of torch, the minibatches and the evaluation envs."""
    num_steps: int = 100_000
    """Gradient steps."""
    batch_size: int = 256
    """Minibatch size of each side (expert and dataset)."""
    actor_lr: float = 3e-5
    """Actor learning rate (IQ-Learn's offline setting 3e-5; ValueDICE's paper uses 1e-5)."""
    critic_lr: float = 3e-4
    """Q (IQ-Learn) or ν (ValueDICE, paper: 1e-3) learning rate."""
    gamma: float = 0.99
    """Discount."""
    alpha: float = 0.01
    """IQ-Learn's fixed entropy temperature."""
    chi2_coef: float | None = 0.5
    """IQ-Learn's χ² regulariser coefficient ``c`` (``None``: off)."""
    replay_regularization: float = 0.1
    """ValueDICE's weight α of the dataset pairs."""
    grad_penalty_coef: float = 10.0
    """ValueDICE's gradient-penalty coefficient."""
    num_cells: tuple[int, ...] = (256, 256, 256)
    """Hidden widths of actor and critic (as ML-IRL's SAC)."""
    eval_every: int = 5_000
    """Gradient steps between real-env evaluations (and checkpoints)."""
    eval_episodes: int = 5
    """Deterministic episodes per evaluation."""
    logger: str = "csv"
    """``csv``, ``tensorboard``, ``wandb`` or ``""``."""
    extra: dict = field(default_factory=dict)
    """Free-form notes stored with the results."""


class OfflineILTrainer:
    """IQ-Learn or ValueDICE on ``demos`` (expert side) and ``transitions`` (the offline dataset, reward unused)."""

    def __init__(self, config: OfflineILConfig, transitions: TensorDict, demos: ExpertDemos,
                 workdir: str | os.PathLike, resume: bool = True):
        self.cfg = cfg = config
        if cfg.method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, got {cfg.method!r}")
        self.task = get_task(cfg.task)
        validate_transitions(transitions, task=cfg.task)
        d, a = self.task.obs_dim, self.task.act_dim
        if demos.data["observation"].shape[-1] != d:
            raise ValueError(f"demos have obs dim {demos.data['observation'].shape[-1]}, task {cfg.task} has {d}")
        self.workdir = Path(workdir)
        self.workdir.mkdir(parents=True, exist_ok=True)
        torch.manual_seed(cfg.seed)
        self.demos = demos
        self.actor = make_sac_actor(d, a, cfg.num_cells)
        critic = make_qvalue(d, a, cfg.num_cells)
        if cfg.method == "iqlearn":
            self.loss = IQLearnLoss(self.actor, critic, gamma=cfg.gamma, alpha=cfg.alpha, chi2_coef=cfg.chi2_coef)
            self.critic_key, critic_params = "loss_qvalue", self.loss.qvalue_network_params
        else:
            self.loss = ValueDICELoss(self.actor, critic, gamma=cfg.gamma,
                                      replay_regularization=cfg.replay_regularization,
                                      grad_penalty_coef=cfg.grad_penalty_coef)
            self.critic_key, critic_params = "loss_nu", self.loss.nu_network_params
        self.optim = adam([{"params": list(self.loss.actor_network_params.values(True, True)), "lr": cfg.actor_lr},
                           {"params": list(critic_params.values(True, True)), "lr": cfg.critic_lr}], lr=cfg.critic_lr)
        expert = demos.transitions().select(*_KEYS)
        expert["action"] = expert["action"].clamp(-1 + 1e-3, 1 - 1e-3)  # tanh log-density finite (IQ-Learn's V)
        self.expert_buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(expert.shape[0]))
        self.expert_buffer.extend(expert)
        self.data_buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(transitions.shape[0]))
        self.data_buffer.extend(transitions.select(*_KEYS).clone())  # the true reward is left behind
        self.logger = make_logger(cfg.logger, str(self.workdir), cfg.method)
        self.state = {"steps": 0, "history": [], "wall_clock_s": 0.0}
        self.ckpt_path = self.workdir / "checkpoint.pt"
        if resume and self.ckpt_path.exists():
            ck = safe_load(self.ckpt_path)
            self.loss.load_state_dict(ck["loss"])
            self.optim.load_state_dict(ck["optim"])
            set_rng_state(ck["rng"])
            self.state = ck["state"]

    def update(self) -> TensorDict:
        """One gradient step on an expert and a dataset minibatch."""
        n = self.cfg.batch_size
        out = self.loss(TensorDict(expert=self.expert_buffer.sample(n).select(*_KEYS),
                                   policy=self.data_buffer.sample(n).select(*_KEYS)))
        loss = out[self.critic_key] + out["loss_actor"]
        self.optim.zero_grad(set_to_none=True)
        loss.backward()
        self.optim.step()
        self.state["steps"] += 1
        return out.detach()

    def evaluate(self) -> dict:
        env = make_real_env(self.task.name, seed=self.cfg.seed + 7_000_000 + self.state["steps"])
        res = evaluate_policy(env, self.actor, self.cfg.eval_episodes, deterministic=True)
        env.close()
        return {"sac_updates": self.state["steps"], "gradient_steps": self.state["steps"], **res.as_dict(),
                "percent_of_demonstrator": percent_of(res.mean, self.demos.mean_return),
                "d4rl_normalized": self.task.d4rl_normalized(res.mean)}

    def train(self) -> dict:
        cfg, st = self.cfg, self.state
        bar = tqdm(total=cfg.num_steps, initial=st["steps"], desc=f"{cfg.method} {self.task.name}", unit="step")
        t0 = time.perf_counter()
        try:
            while st["steps"] < cfg.num_steps:
                out = self.update()
                bar.update(1)
                if st["steps"] % cfg.eval_every == 0 or st["steps"] == cfg.num_steps:
                    ev = self.evaluate()
                    st["history"].append(ev)
                    if self.logger is not None:
                        for k, v in {**{k: float(v) for k, v in out.items()}, "eval_return": ev["return_mean"]}.items():
                            self.logger.log_scalar(k, v, step=st["steps"])
                    bar.set_postfix(ret=f"{ev['return_mean']:.0f}")
                    st["wall_clock_s"] += time.perf_counter() - t0
                    t0 = time.perf_counter()
                    atomic_save({"loss": self.loss.state_dict(), "optim": self.optim.state_dict(),
                                 "rng": rng_state(), "state": st}, self.ckpt_path)
        finally:
            bar.close()
        summary = self.summary()
        atomic_write_json(summary, self.workdir / "summary.json")
        return summary

    def summary(self) -> dict:
        return run_summary(self.task.name, self.cfg.dataset, self.cfg.method, self.cfg.seed, self.demos,
                           self.state["history"], sac_updates=0, gradient_steps=self.state["steps"],
                           wall_clock_s=self.state["wall_clock_s"], config=dataclasses.asdict(self.cfg))
