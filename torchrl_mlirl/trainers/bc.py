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

import dataclasses
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import torch
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.objectives import BCLoss
from tqdm.auto import tqdm

from ..checkpoint import atomic_save, atomic_write_json, rng_state, safe_load, set_rng_state
from ..data.demos import ExpertDemos
from ..envs import make_real_env
from ..evaluation import evaluate_policy, run_summary
from ..metrics import percent_of
from ..modules import make_sac_actor
from ..optim import adam
from ..tasks import get_task


@dataclass
class BCConfig:
    task: str = "hopper"
    """Task name."""
    dataset: str = "demos"
    """Recorded in the summary (BC uses the demonstrations only)."""
    seed: int = 0
    """Seed of torch and the evaluation envs."""
    num_steps: int = 100_000
    """Gradient steps."""
    batch_size: int = 256
    """Minibatch of expert pairs."""
    lr: float = 1e-4
    """Adam learning rate."""
    weight_decay: float = 0.0
    """Adam (coupled L2) weight decay."""
    num_cells: tuple[int, ...] = (256, 256, 256)
    """Hidden widths of the actor (the same actor as ML-IRL's SAC)."""
    eval_every: int = 5_000
    """Gradient steps between real-env evaluations (and checkpoints)."""
    eval_episodes: int = 5
    """Deterministic episodes per evaluation."""
    extra: dict = field(default_factory=dict)
    """Free-form notes stored with the results."""


class BCTrainer:
    """Behaviour cloning of ``demos`` with a resumable state in ``workdir/checkpoint.pt``."""

    def __init__(self, config: BCConfig, demos: ExpertDemos, workdir: str | os.PathLike, resume: bool = True):
        self.cfg = cfg = config
        self.task = get_task(cfg.task)
        self.workdir = Path(workdir)
        self.workdir.mkdir(parents=True, exist_ok=True)
        torch.manual_seed(cfg.seed)
        self.demos = demos
        self.actor = make_sac_actor(self.task.obs_dim, self.task.act_dim, cfg.num_cells)
        self.loss = BCLoss(self.actor)  # no loss_function: the NLL of the expert action under the actor
        self.optim = adam(self.loss.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
        pairs = demos.transitions().select("observation", "action")
        pairs["action"] = pairs["action"].clamp(-1 + 1e-3, 1 - 1e-3)
        self.buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(pairs.shape[0]))
        self.buffer.extend(pairs)
        self.state = {"steps": 0, "history": [], "wall_clock_s": 0.0}
        self.ckpt_path = self.workdir / "checkpoint.pt"
        if resume and self.ckpt_path.exists():
            ck = safe_load(self.ckpt_path)
            self.loss.load_state_dict(ck["loss"])
            self.optim.load_state_dict(ck["optim"])
            set_rng_state(ck["rng"])
            self.state = ck["state"]

    def evaluate(self) -> dict:
        env = make_real_env(self.task.name, seed=self.cfg.seed + 7_000_000 + self.state["steps"])
        res = evaluate_policy(env, self.actor, self.cfg.eval_episodes, deterministic=True)
        env.close()
        return {"sac_updates": self.state["steps"], "gradient_steps": self.state["steps"], **res.as_dict(),
                "percent_of_demonstrator": percent_of(res.mean, self.demos.mean_return),
                "d4rl_normalized": self.task.d4rl_normalized(res.mean)}

    def train(self) -> dict:
        cfg, st = self.cfg, self.state
        bar = tqdm(total=cfg.num_steps, initial=st["steps"], desc=f"BC {self.task.name}", unit="step")
        t0 = time.perf_counter()
        try:
            while st["steps"] < cfg.num_steps:
                loss = self.loss(self.buffer.sample(cfg.batch_size))["loss_bc"]
                self.optim.zero_grad(set_to_none=True)
                loss.backward()
                self.optim.step()
                st["steps"] += 1
                bar.update(1)
                if st["steps"] % cfg.eval_every == 0 or st["steps"] == cfg.num_steps:
                    ev = self.evaluate()
                    st["history"].append(ev)
                    bar.set_postfix(ret=f"{ev['return_mean']:.0f}", nll=f"{loss.item():.2f}")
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
        return run_summary(self.task.name, self.cfg.dataset, "bc", self.cfg.seed, self.demos, self.state["history"],
                           sac_updates=0, gradient_steps=self.state["steps"], wall_clock_s=self.state["wall_clock_s"],
                           config=dataclasses.asdict(self.cfg))
