"""Scoring a policy in the real MuJoCo environment (the true reward is used here, and only here).

Example:
    >>> from torchrl_mlirl.envs.real_env import make_real_env
    >>> from torchrl_mlirl.modules import make_sac_actor
    >>> from torchrl_mlirl.evaluation import evaluate_policy
    >>> env = make_real_env("hopper", seed=0)
    >>> res = evaluate_policy(env, make_sac_actor(11, 3), num_episodes=2, max_steps=50)
    >>> len(res.returns)
    2

A trained run's policy is scored again, e.g. with more episodes, by ``load_actor(run_folder)`` (the
``scripts/evaluate_policy.py`` command); ``load_reward(run_folder)`` gives the reward it learned.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type

from .checkpoint import recorded_commits
from .config import upgrade_config
from .protocol import final_window_score, model_selection


@dataclass
class EvalResult:
    returns: list[float]
    """Undiscounted return of each episode."""
    lengths: list[int]
    """Number of steps of each episode."""
    extra: dict = field(default_factory=dict)

    @property
    def mean(self) -> float:
        return float(np.mean(self.returns))

    @property
    def std(self) -> float:
        return float(np.std(self.returns))

    def as_dict(self) -> dict:
        return {
            "return_mean": self.mean,
            "return_std": self.std,
            "return_min": float(np.min(self.returns)),
            "return_max": float(np.max(self.returns)),
            "length_mean": float(np.mean(self.lengths)),
            "num_episodes": len(self.returns),
        }


@torch.no_grad()
def evaluate_policy(
    env: EnvBase,
    policy,
    num_episodes: int = 10,
    deterministic: bool = True,
    max_steps: int = 1000,
    keep_rollouts: bool = False,
) -> EvalResult:
    """Run ``num_episodes`` episodes of ``policy`` in the real ``env``: unbatched, one episode after another, or
    batched (``make_real_env(..., num_envs=n)``, batch size ``[n]``): rounds of ``n`` episodes stepped together, one
    policy call per step for all (an episode ends at its first ``done``; a round at ``max_steps`` or when all its
    episodes have ended), the first ``num_episodes`` kept; its ``policy`` runs on the env's device
    (:func:`torchrl_mlirl.device.cpu_policy`).

    ``deterministic=True`` uses the distribution's mode (``tanh(loc)`` for the SAC actor). A ``policy`` of
    ``None`` samples uniformly from the action spec (the random-policy reference). ``keep_rollouts=True`` also
    returns each episode's TensorDict ``[T]`` in ``extra["rollouts"]`` (for diagnostics on the states visited).
    """
    mode = ExplorationType.DETERMINISTIC if deterministic else ExplorationType.RANDOM
    returns, lengths, rollouts = [], [], []
    with set_exploration_type(mode):
        while len(returns) < num_episodes:
            if env.batch_size:
                ret, length, tds = _batched_round(env, policy, max_steps, keep_rollouts)
            else:
                td = env.rollout(max_steps, policy, break_when_any_done=True, auto_cast_to_device=True)
                ret, length, tds = [float(td["next", "reward"].double().sum())], [int(td.shape[-1])], [td]
            returns += ret
            lengths += length
            rollouts += tds if keep_rollouts else []
    n = num_episodes
    return EvalResult(returns[:n], lengths[:n], extra={"rollouts": rollouts[:n]} if keep_rollouts else {})


def _batched_round(env: EnvBase, policy, max_steps: int, keep_rollouts: bool):
    """One episode in each copy of the batched ``env``: returns, lengths and (``keep_rollouts``) each copy's
    TensorDict ``[T_i]``, up to and including its first ``done``."""
    n = env.batch_size[0]
    ret = torch.zeros(n, dtype=torch.float64)
    length = torch.zeros(n, dtype=torch.long)
    alive = torch.ones(n, dtype=torch.bool)
    steps = []
    td = env.reset()
    for _ in range(max_steps):
        td = env.rand_action(td) if policy is None else policy(td)
        td, next_td = env.step_and_maybe_reset(td)
        ret += td["next", "reward"].reshape(n).double() * alive
        length += alive
        alive &= ~td["next", "done"].reshape(n)
        if keep_rollouts:
            steps.append(td)
        if not alive.any():
            break
        td = next_td
    tds = []
    if keep_rollouts:
        stacked = torch.stack(steps, dim=1)
        tds = [stacked[i, : int(length[i])] for i in range(n)]
    return ret.tolist(), length.tolist(), tds


EVAL_SEED_OFFSET = 7_000_000
"""Env seeds of a training run's evaluations start here, above the datasets' (from ``DATASET_SEED_BASE`` =
1,000,000) and the demos' (below it): :func:`evaluation_seed`."""

EVAL_SEED_STRIDE = 2**20
"""Evaluation steps per run seed that get initial states of their own (:func:`evaluation_seed`)."""


def evaluation_seed(seed: int, step: int, episodes: int) -> int:
    """The env seed of the first of a training evaluation's ``episodes`` (episode ``i`` has this ``+ i``): runs of
    different seeds, and one run's evaluations at different ``step``s (< ``EVAL_SEED_STRIDE``), never share an
    initial state."""
    return EVAL_SEED_OFFSET + (seed * EVAL_SEED_STRIDE + step) * episodes


def training_evaluation(task, policy, demonstrator_return: float, seed: int, step: int, episodes: int) -> dict:
    """The evaluation every trainer logs: ``episodes`` deterministic real-env episodes of ``policy``, stepped
    together (``make_real_env(..., num_envs=episodes)``, seeded :func:`evaluation_seed`), as
    ``EvalResult.as_dict`` plus ``percent_of_demonstrator`` and ``d4rl_normalized``. ``task``: a ``TaskSpec``. A
    policy on another device is scored through a CPU copy (the real env's tensors are CPU tensors)."""
    from .device import cpu_policy
    from .envs import make_real_env
    from .metrics import percent_of

    env = make_real_env(task.name, seed=evaluation_seed(seed, step, episodes), num_envs=episodes)
    try:
        res = evaluate_policy(env, cpu_policy(policy), episodes, deterministic=True)
    finally:
        env.close()
    return {**res.as_dict(), "percent_of_demonstrator": percent_of(res.mean, demonstrator_return),
            "d4rl_normalized": task.d4rl_normalized(res.mean)}


def run_summary(task: str, dataset: str, method: str, seed: int, demos, history: list[dict], window: int,
                unit: int, budget: dict, workdir: str | os.PathLike | None = None, **fields) -> dict:
    """The fields every run's ``summary.json`` shares (the benchmark tables read them), from its evaluation
    ``history`` (one dict per evaluation with ``return_mean``, ``percent_of_demonstrator``, ``d4rl_normalized``).

    The score is L10 (``l10_*``: the mean of the evaluations after each of the final ``window`` iterations of
    ``unit`` gradient steps, :func:`torchrl_mlirl.protocol.final_window_score`); ``budget`` is the run's fixed
    length as its config set it. The last and the best evaluation and ``last_k_mean`` (the mean return of the last
    ``last_k`` ≤ 3 evaluations) are kept as secondary figures, and so is the offline selection
    (``model_selected_*``, :func:`torchrl_mlirl.protocol.model_selection`) of runs that log a world-model
    estimate. ``git_commit`` and ``git_commits`` are the commits the run was started on and every commit it was
    started or resumed on (``workdir/git_commits.json``, :func:`torchrl_mlirl.checkpoint.record_commit`).
    ``fields`` adds or overrides method-specific ones."""
    final = history[-1] if history else {}
    out = {"task": task, "dataset": dataset, "method": method, "seed": seed, "num_demos": demos.num_trajectories,
           "final_return": final.get("return_mean"),
           "best_return": max((h["return_mean"] for h in history), default=None),
           "demonstrator_return": demos.mean_return,
           "percent_of_demonstrator": final.get("percent_of_demonstrator"),
           "d4rl_normalized": final.get("d4rl_normalized"), "reward_pearson": None,
           "last_k_mean": float(np.mean([h["return_mean"] for h in history[-3:]])) if history else None,
           "last_k": min(3, len(history)), **final_window_score(history, window, unit),
           **model_selection(history, window, unit), "budget": budget}
    commits = [] if workdir is None else recorded_commits(workdir)
    out.update(git_commit=commits[0] if commits else None, git_commits=commits)
    out.update(fields)
    out["curve"] = history
    return out


def load_actor(run: str | os.PathLike, task: str | None = None, which: str = "final") -> tuple[torch.nn.Module, dict]:
    """The deterministic-evaluation actor of a finished or running run, and its config.

    ``run`` is a run folder (``checkpoint.pt``, and ``summary.json`` for runs whose checkpoint has no config) or a
    checkpoint file of any trainer here (ML-IRL, oracle, transfer, BC, IQ-Learn, ValueDICE): their loss modules all
    keep the actor's parameters under ``actor_network_params``; a run with ``actor_ema`` gives its moving average
    (checkpoint entry ``actor_ema``), the policy it evaluated. ``which="selected"``: instead, the policy of the
    final window's evaluation with the highest world-model estimate (checkpoint entry ``selected_policy``;
    ML-IRL, oracle and transfer runs with ``model_eval_rollouts``), the one to deploy without access to the env.
    The task comes from the run's config unless given.
    Returns ``(actor, config)``; the actor maps ``observation [*B, obs_dim]`` to ``action [*B, act_dim]``.

    Example (a checkpoint written by hand; trainers write ``workdir/checkpoint.pt``):
        >>> import tempfile, torch
        >>> from tensordict import TensorDict
        >>> from torchrl_mlirl.checkpoint import atomic_save
        >>> from torchrl_mlirl.modules import make_sac_actor
        >>> run = tempfile.mkdtemp()
        >>> trained = make_sac_actor(11, 3, (32,))
        >>> atomic_save({"loss": {f"actor_network_params.{k}": v for k, v in trained.state_dict().items()},
        ...              "config": {"task": "hopper", "num_cells": [32]}}, f"{run}/checkpoint.pt")
        >>> actor, config = load_actor(run)
        >>> actor(TensorDict(observation=torch.zeros(4, 11), batch_size=[4]))["action"].shape
        torch.Size([4, 3])
    """
    from .modules import make_sac_actor

    ckpt, ck, config, spec = _read_run(run, task)
    loss_state = ck.get("sac_loss", ck.get("loss"))
    if loss_state is None:
        raise ValueError(f"{ckpt} holds no loss state ('sac_loss' or 'loss'): not a checkpoint of this library")
    prefix = "actor_network_params."
    weights = {k[len(prefix):]: v for k, v in loss_state.items() if k.startswith(prefix)}
    if not weights:
        raise ValueError(f"{ckpt}: no actor parameters (keys {prefix}*) in its loss state")
    # a baseline with obs_norm keeps its standardiser's statistics in its weights: placeholders until they load
    stats = (torch.zeros(spec.obs_dim), torch.ones(spec.obs_dim)) if config.get("obs_norm") else None
    actor = make_sac_actor(spec.obs_dim, spec.act_dim, tuple(config.get("num_cells", (256, 256, 256))),
                           obs_stats=stats)
    if which not in ("final", "selected"):
        raise ValueError(f"which must be 'final' or 'selected', got {which!r}")
    if which == "selected":
        if "selected_policy" not in ck:
            raise ValueError(f"{ckpt} holds no selected policy: the run logged no world-model estimate in its final "
                             "window (model_eval_rollouts=0, a baseline without a world model, or not there yet)")
        weights = ck["selected_policy"]
    elif "actor_ema" in ck:
        weights = ck["actor_ema"]
    return _restored(actor, weights, "actor", "num_cells", ckpt, config, spec), config


def load_reward(run: str | os.PathLike, task: str | None = None) -> tuple[torch.nn.Module, dict]:
    """The reward r_θ a run learned (ML-IRL or CLARE; a transfer run's frozen copy), and the run's config.

    ``run`` is a run folder or its ``checkpoint.pt``. r_θ is the network as trained; with ``reward_std`` the
    policy saw it rescaled by ``c = reward_std / std(r_θ)`` over dataset pairs (a positive factor: the same
    ranking of (s, a)). Returns ``(reward, config)``; ``reward`` maps ``observation [*B, obs_dim]`` and
    ``action [*B, act_dim]`` to ``learned_reward [*B, 1]``, in eval mode.

    Example (a checkpoint written by hand; trainers write ``workdir/checkpoint.pt``):
        >>> import tempfile, torch
        >>> from tensordict import TensorDict
        >>> from torchrl_mlirl.checkpoint import atomic_save
        >>> from torchrl_mlirl.modules import make_reward_model
        >>> run = tempfile.mkdtemp()
        >>> atomic_save({"reward": make_reward_model(11, 3, (32,)).state_dict(),
        ...              "config": {"task": "hopper", "reward_hidden": [32]}}, f"{run}/checkpoint.pt")
        >>> reward, config = load_reward(run)
        >>> reward(TensorDict(observation=torch.zeros(4, 11), action=torch.zeros(4, 3), batch_size=[4])
        ...        )["learned_reward"].shape
        torch.Size([4, 1])
    """
    from .modules import make_reward_model

    ckpt, ck, config, spec = _read_run(run, task)
    if "reward" not in ck or config.get("method") == "oracle":  # the oracle's r_θ is never trained
        raise ValueError(f"{ckpt}: a {config.get('method', 'baseline')} run holds no learned reward (ML-IRL, CLARE "
                         "and transfer runs do)")
    reward = make_reward_model(spec.obs_dim, spec.act_dim, tuple(config.get("reward_hidden", (256, 256))),
                               output_clamp=config.get("reward_clamp"),
                               output_activation=config.get("reward_output"))
    return _restored(reward, ck["reward"], "reward", "reward_hidden", ckpt, config, spec), config


def _read_run(run: str | os.PathLike, task: str | None) -> tuple[Path, dict, dict, object]:
    """``(checkpoint file, its contents, the run's config under today's field names, its task's spec)`` of a run
    folder or checkpoint file; the config comes from the checkpoint, else ``summary.json`` beside it; ``task``
    overrides."""
    from .checkpoint import safe_load
    from .tasks import get_task

    path = Path(run)
    ckpt = path / "checkpoint.pt" if path.is_dir() else path
    if not ckpt.exists():
        raise FileNotFoundError(f"no checkpoint at {ckpt}")
    ck = safe_load(ckpt)
    config = ck.get("config")
    if config is None and (ckpt.parent / "summary.json").exists():
        config = json.loads((ckpt.parent / "summary.json").read_text()).get("config")
    config = dict(upgrade_config(config) or {})  # under today's field names
    if task is not None:
        config["task"] = task
    if "task" not in config:
        raise ValueError(f"{ckpt}: the run's config (checkpoint or summary.json) is missing; pass task=")
    return ckpt, ck, config, get_task(config["task"])


def _restored(module: torch.nn.Module, weights: dict, name: str, widths: str, ckpt: Path, config: dict,
              spec) -> torch.nn.Module:
    """``module`` with ``weights`` loaded, in eval mode; weights of another shape raise a ``ValueError`` naming the
    task's sizes and the config's ``widths`` field."""
    try:
        module.load_state_dict(weights)
    except RuntimeError as e:
        raise ValueError(f"{ckpt}: its {name} does not match task {spec.name!r} (obs {spec.obs_dim}, act "
                         f"{spec.act_dim}) and {widths} {config.get(widths)}: {e}") from None
    return module.eval()
