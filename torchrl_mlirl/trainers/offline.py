"""``OfflinePolicyTrainer``: the loop shared by the model-free offline baselines (BC, IQ-Learn, ValueDICE).

A subclass builds ``self.loss`` (a TorchRL ``LossModule`` holding the actor ``self.actor``) and ``self.optim`` and
implements ``update() -> TensorDict`` (one gradient step). This base runs ``num_steps`` of them with a tqdm bar,
evaluates the deterministic actor in the real env every ``eval_every`` steps and after each of the final
``eval_last`` iterations of 1000 steps (the same evaluation and L10 score as ML-IRL's, ``torchrl_mlirl.protocol``),
logs through TorchRL's loggers, checkpoints atomically (``weights_only``-safe), resumes, and writes
``summary.json`` with the fields every run shares. ``OfflineConfig`` holds the settings every such run has; each
method's config (``BCConfig``, ``OfflineILConfig``) extends it.
"""

from __future__ import annotations

import dataclasses
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import torch
from tensordict import TensorDict
from tqdm.auto import tqdm

from ..checkpoint import (
    atomic_save,
    atomic_write_json,
    check_resume_config,
    rng_state,
    safe_load,
    seed_everything,
    set_rng_state,
)
from ..config import upgrade_config
from ..data.demos import ExpertDemos
from ..device import resolve_device
from ..evaluation import run_summary, training_evaluation
from ..loggers import log_metrics, make_logger, rewind_logger
from ..modules.actor_critic import observation_stats
from ..protocol import OFFLINE_ITERATION, is_eval_iteration
from ..tasks import get_task


@dataclass
class OfflineConfig:
    """The settings every model-free offline baseline run has (``BCConfig`` and ``OfflineILConfig`` extend it)."""

    task: str = "hopper"
    """Task name."""
    dataset_type: str = "medium-expert"
    """The cell's dataset type (recorded in the summary)."""
    seed: int = 0
    """Seed of torch, the minibatches and the evaluation envs."""
    num_steps: int = 100_000
    """Gradient steps."""
    batch_size: int = 256
    """Minibatch size (of each side, expert and policy, where a method has two)."""
    num_cells: tuple[int, ...] = (256, 256, 256)
    """Hidden widths of the networks (the actor is the same as ML-IRL's SAC actor)."""
    obs_norm: bool = False
    """Standardise observations by the demos' per-dimension mean and std (+ 1e-3) in front of the actor and the
    critic (the ValueDICE reference's ``normalize_states``; ``modules.Standardized``): the actor keeps the
    statistics and takes raw observations. ``False``: raw observations (IQ-Learn's and ValueDICE's default, not
    yet measured with it; ``BCConfig`` turns it on)."""
    eval_every: int = 5_000
    """Gradient steps between real-env evaluations (and checkpoints)."""
    eval_last: int = 10
    """Also evaluate after each of the final this many iterations of ``protocol.OFFLINE_ITERATION`` (1000)
    gradient steps: the run's score, L10, is their mean (``torchrl_mlirl.protocol``)."""
    eval_episodes: int = 10
    """Deterministic episodes per evaluation."""
    logger: str = "csv"
    """``csv``, ``tensorboard``, ``wandb`` or ``""``."""
    device: str = "cpu"
    """Where the networks, their data and the updates live (``cpu``, ``cuda``, …); evaluation runs on the CPU."""
    extra: dict = field(default_factory=dict)
    """Free-form notes stored with the results."""


class OfflinePolicyTrainer:
    """Base of the offline baselines; ``config`` is an ``OfflineConfig`` (``self.device``: where a subclass builds
    its networks and buffers); ``method`` names the run in its summary."""

    method: str = ""
    actor: torch.nn.Module
    loss: torch.nn.Module
    optim: torch.optim.Optimizer

    def __init__(self, config, demos: ExpertDemos, workdir: str | os.PathLike):
        self.cfg = config
        self.task = get_task(config.task)
        if demos.data["observation"].shape[-1] != self.task.obs_dim:
            raise ValueError(f"demos have obs dim {demos.data['observation'].shape[-1]}, task {config.task} has "
                             f"{self.task.obs_dim}")
        self.demos = demos
        # the actor's and critic's standardiser (obs_norm): the demos' statistics, fixed for the run
        self.obs_stats = observation_stats(demos.transitions()["observation"]) if config.obs_norm else None
        self.device = resolve_device(config.device)
        self.workdir = Path(workdir)
        self.workdir.mkdir(parents=True, exist_ok=True)
        seed_everything(config.seed)
        self.logger = make_logger(config.logger, str(self.workdir), self.method)
        self.state = {"steps": 0, "history": [], "wall_clock_s": 0.0}
        self.ckpt_path = self.workdir / "checkpoint.pt"

    def maybe_resume(self, resume: bool) -> None:
        """Call at the end of the subclass's ``__init__`` (once ``loss`` and ``optim`` exist)."""
        if resume and self.ckpt_path.exists():
            ck = safe_load(self.ckpt_path)
            check_resume_config(upgrade_config(ck.get("config")), dataclasses.asdict(self.cfg), self.ckpt_path,
                                defaults=dataclasses.asdict(type(self.cfg)()))
            self.loss.load_state_dict(ck["loss"])
            self.optim.load_state_dict(ck["optim"])
            set_rng_state(ck["rng"])
            self.state = ck["state"]
            rewind_logger(self.logger, self.state["steps"])

    def update(self) -> TensorDict:
        raise NotImplementedError

    def _is_eval_step(self, step: int) -> bool:
        """Every ``eval_every`` steps, at the end of each of the final ``eval_last`` iterations of
        ``OFFLINE_ITERATION`` steps, and at the last step."""
        cfg, unit = self.cfg, OFFLINE_ITERATION
        in_window = step % unit == 0 and is_eval_iteration(step // unit, -(-cfg.num_steps // unit), 10**12,
                                                           cfg.eval_last)
        return step % cfg.eval_every == 0 or in_window or step == cfg.num_steps

    def evaluate(self) -> dict:
        step = self.state["steps"]
        return {"sac_updates": step, "gradient_steps": step,
                **training_evaluation(self.task, self.actor, self.demos.mean_return, self.cfg.seed, step,
                                      self.cfg.eval_episodes)}

    def train(self) -> dict:
        cfg, st = self.cfg, self.state
        bar = tqdm(total=cfg.num_steps, initial=st["steps"], desc=f"{self.method} {self.task.name}", unit="step")
        t0 = time.perf_counter()
        try:
            while st["steps"] < cfg.num_steps:
                out = self.update()
                st["steps"] += 1
                bar.update(1)
                if self._is_eval_step(st["steps"]):
                    ev = self.evaluate()
                    st["history"].append(ev)
                    log_metrics(self.logger, {**{k: float(v) for k, v in out.items()},
                                              "eval_return": ev["return_mean"]}, st["steps"])
                    bar.set_postfix(ret=f"{ev['return_mean']:.0f}")
                    st["wall_clock_s"] += time.perf_counter() - t0
                    t0 = time.perf_counter()
                    atomic_save({"loss": self.loss.state_dict(), "optim": self.optim.state_dict(),
                                 "rng": rng_state(), "state": st, "config": dataclasses.asdict(self.cfg)},
                                self.ckpt_path)
        finally:
            bar.close()
        summary = self.summary()
        atomic_write_json(summary, self.workdir / "summary.json")
        return summary

    def summary(self) -> dict:
        return run_summary(self.task.name, self.cfg.dataset_type, self.method, self.cfg.seed, self.demos,
                           self.state["history"], window=self.cfg.eval_last, unit=OFFLINE_ITERATION, workdir=self.workdir,
                           budget={"gradient_steps": self.cfg.num_steps}, sac_updates=0, gradient_steps=self.state["steps"],
                           wall_clock_s=self.state["wall_clock_s"], config=dataclasses.asdict(self.cfg))
