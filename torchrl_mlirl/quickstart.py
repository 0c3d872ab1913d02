"""The offline quick start of ``scripts/train_mlirl.py`` (no arguments): the whole pipeline on a small task.

On a fresh machine with nothing but the repository it

1. builds a demonstrator for ``InvertedPendulum-v5`` itself: a linear controller found by random search (about a
   second), since no expert can be downloaded;
2. builds a D4RL-style dataset without rewards for training: episodes of the controller with several levels of
   action noise plus uniform-random episodes (the true reward is kept for evaluation only);
3. records expert demonstrations (and held-out expert episodes for the reward-recovery metric), with seeds
   disjoint from the dataset's;
4. fits the world model (``world_model.get_world_model``, as every run), runs ML-IRL, and scores the learned policy, the demonstrator and a random policy in the
   real MuJoCo env.

Example:
    >>> from torchrl_mlirl.data.controllers import find_linear_controller
    >>> K = find_linear_controller("InvertedPendulum-v5", seed=0)   # doctest: +SKIP
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import torch

from .checkpoint import atomic_write_json, record_commit
from .config import load_config
from .data.build import controller_dataset
from .data.controllers import find_linear_controller
from .data.demos import ExpertDemos
from .envs.real_env import make_real_env
from .evaluation import evaluate_policy
from .plotting import plot_curve
from .tasks import get_task
from .trainers import MLIRLTrainer
from .world_model import get_world_model

TASK = "inverted_pendulum"


def quickstart_data(seed: int = 0) -> tuple:
    """Steps 1–3: ``(dataset, demos, K)``; 7 noiseless-controller demos (5 to learn from, 2 held out)."""
    spec = get_task(TASK)
    K = find_linear_controller(spec.env_id, seed)
    data = controller_dataset(TASK, lambda obs: K @ obs, seed=seed)
    demos = ExpertDemos.from_policy(TASK, lambda obs: np.clip(K @ obs, -1, 1), 7, seed=seed)
    return data, demos, K


def run_quickstart(workdir: str | Path = "runs/quickstart", seed: int = 0, overrides: dict | None = None) -> dict:
    """Run the quick start in ``workdir``; returns (and writes) ``quickstart.json``."""
    workdir = Path(workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    torch.manual_seed(seed)
    spec = get_task(TASK)
    print(f"[1/5] demonstrator for {spec.env_id}: a linear controller found by random search", flush=True)
    print("[2/5] dataset: noisy-controller and random episodes (true reward kept for scoring only)", flush=True)
    print(f"[3/5] {5} demonstrations of the controller (+2 held out for the reward metric)", flush=True)
    data, demos_all, K = quickstart_data(seed)
    demos, held_out = demos_all.split(5)
    cfg = load_config(TASK, "quickstart", overrides={"seed": seed, **(overrides or {})})
    print(f"[4/5] world model: {cfg.num_members} members on {data.shape[0]} transitions", flush=True)
    wm = get_world_model(data, cfg, workdir / "world_model.pt", workdir / "world_model_fit.pt")
    print(f"[5/5] ML-IRL: {cfg.num_iters} iterations × {cfg.sac_updates_per_iter} SAC updates", flush=True)
    record_commit(workdir / "mlirl")  # the summary's git_commit, as for runs of scripts/train_mlirl.py
    trainer = MLIRLTrainer(cfg, data, demos, wm, workdir / "mlirl", eval_expert=held_out.transitions())
    summary = trainer.train()
    trainer.close()
    plot_curve(summary, workdir / "curve.png")
    env = make_real_env(TASK, seed=seed + 8_000_000)  # the same 10 evaluation episodes for all three policies
    scores = {name: evaluate_policy(env, policy, 10).mean
              for name, policy in (("learned", trainer.policy), ("demonstrator", _ControllerPolicy(K)), ("random", None))}
    out = {"task": spec.env_id, "learned_return": scores["learned"], "demonstrator_return": scores["demonstrator"],
           "random_return": scores["random"], "last_training_eval": summary["final_return"],
           "best_training_eval": summary["best_return"],
           **{k: summary[k] for k in SUMMARY_FIELDS},
           "wall_clock_s": time.perf_counter() - t0, "workdir": str(workdir)}
    atomic_write_json(out, workdir / "quickstart.json")
    return out


SUMMARY_FIELDS = ("l10_return", "l10_percent_of_demonstrator", "l10_window", "l10_within_std", "l10_steps",
                  "l10_episodes", "reward_pearson", "sac_updates", "budget", "git_commit", "curve")
"""The run summary's fields ``quickstart.json`` carries: the L10 score, the budget fixed before the run, the commit,
and the learning curve (every evaluation with its episode count), so that the score can be checked from the file."""


class _ControllerPolicy(torch.nn.Module):
    """The linear controller as a TorchRL policy (``observation`` → ``action``)."""

    def __init__(self, K: np.ndarray):
        super().__init__()
        self.register_buffer("K", torch.as_tensor(K, dtype=torch.float32))

    def forward(self, td):
        td.set("action", (td.get("observation") @ self.K.T).clamp(-1, 1))
        return td
