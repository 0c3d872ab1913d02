"""Data for a task without an expert actor, from a demonstrator the project trains itself: online SAC.

D4RL's recipe with the demonstrator in place of a given expert (it sits above ``torchrl_mlirl.data`` and
``torchrl_mlirl.trainers``, as ``dataset_builder`` does):

- the **demonstrator** is the actor of one online SAC run of ``sac_frames`` steps (``OnlineSACTrainer``, resumable,
  with an actor snapshot at every evaluation);
- ``expert``: ``expert_size`` steps of the stochastic demonstrator;
- ``medium``: ``medium_size`` steps of the stochastic **snapshot** of the same run whose evaluated (stochastic)
  return is closest to ``medium_fraction`` × the ``expert`` data's mean return (D4RL's "medium": a third of the
  expert), so that no second SAC run is needed;
- ``medium-replay``: the run's replay buffer up to that snapshot (D4RL: the buffer of the run that trained the
  medium policy);
- ``medium-expert``: ``medium`` ∪ ``expert``;
- ``demos``: ``num_demos`` episodes of the deterministic demonstrator from the demo seeds (``seed·1000 + i``,
  disjoint from the datasets' seeds, ``DATASET_SEED_BASE`` on).

Everything goes under one folder (``sac/``, one dataset folder per type, ``demos/``, ``build.json``), in the local
TED format every loader reads; the true reward is stored for scoring only. A rerun skips what exists and resumes
the SAC run. ``demonstrator.pt`` and ``medium_policy.pt`` (``state_dict``s, ``weights_only``-safe) are small
enough to keep beside the build report.

Example (tiny budgets):
    >>> import tempfile
    >>> from torchrl_mlirl.demonstrator_data import DemonstratorDataConfig, build_demonstrator_data
    >>> from torchrl_mlirl.trainers.sac import OnlineSACConfig
    >>> sac = OnlineSACConfig(init_random_frames=200, frames_per_batch=100, eval_every=200, eval_episodes=1,
    ...                       eval_max_steps=20, batch_size=32, num_cells=(16, 16), eval_every_near_target=None)
    >>> cfg = DemonstratorDataConfig(sac_frames=400, expert_size=300, medium_size=200, num_demos=2, sac=sac)
    >>> report = build_demonstrator_data("InvertedPendulum-v5", tempfile.mkdtemp(), cfg)  # doctest: +SKIP
    >>> sorted(report["datasets"])  # doctest: +SKIP
    ['expert', 'medium', 'medium-expert', 'medium-replay']
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import torch

from .checkpoint import atomic_save, atomic_write_json, safe_load
from .data.build import (
    DATASET_SEED_BASE,
    collect_episode,
    collect_transitions,
    concat_datasets,
    dataset_exists,
    episode_stats,
    read_dataset,
    torch_policy_fn,
    write_dataset,
)
from .data.datasets import episode_ids
from .data.demos import DEMO_SEED_LIMIT
from .dataset_builder import SEED_OFFSETS, episodes_from
from .modules.actor_critic import load_sac_actor
from .tasks import get_task
from .trainers.sac import OnlineSACConfig, OnlineSACTrainer

@dataclass
class DemonstratorDataConfig:
    sac_frames: int = 300_000
    """Environment steps of the demonstrator's online SAC run."""
    expert_size: int = 200_000
    """Transitions of the ``expert`` dataset (the stochastic demonstrator)."""
    medium_size: int = 200_000
    """Transitions of the ``medium`` dataset (the stochastic medium snapshot)."""
    medium_fraction: float = 1.0 / 3.0
    """The medium snapshot is the one whose evaluated return is closest to this fraction of the ``expert``
    data's mean return."""
    num_demos: int = 10
    """Episodes of the deterministic demonstrator in ``demos/`` (learn from the first few, hold out the rest)."""
    seed: int = 0
    """Base seed of the SAC run and of every episode's env seed."""
    sac: OnlineSACConfig = field(default_factory=lambda: OnlineSACConfig(eval_every_near_target=None))
    """The SAC run's settings (its ``total_frames``, ``target_return``, ``snapshots`` and ``seed`` are set here)."""


def build_demonstrator_data(task: str, out: str | os.PathLike, config: DemonstratorDataConfig | None = None
                            ) -> dict:
    """Train (or resume) the demonstrator of ``task`` (a task name or any Gymnasium id), build its datasets and
    demos under ``out``, and return the build report (also written to ``out/build.json``)."""
    cfg = config or DemonstratorDataConfig()
    spec = get_task(task)
    out = Path(out)
    demo_seeds = [cfg.seed * 1000 + i for i in range(cfg.num_demos)]
    if cfg.num_demos < 1 or max(demo_seeds) >= DEMO_SEED_LIMIT:
        raise ValueError(f"num_demos {cfg.num_demos} with seed {cfg.seed} leaves the demo seeds "
                         f"[0, {DEMO_SEED_LIMIT})")
    report_path = out / "build.json"
    report = (json.loads(report_path.read_text()) if report_path.exists()
              else {"task": spec.name, "env_id": spec.env_id, "datasets": {}, "stages": {}})
    report["config"] = asdict(cfg)

    def save():
        atomic_write_json(report, report_path)

    # the demonstrator: one SAC run, an actor snapshot at every evaluation
    t0 = time.perf_counter()
    sac_cfg = OnlineSACConfig(**{**asdict(cfg.sac), "total_frames": cfg.sac_frames, "target_return": None,
                                 "snapshots": True,
                                 "seed": DATASET_SEED_BASE + SEED_OFFSETS["sac"] + cfg.seed * 100_000})
    trainer = OnlineSACTrainer(spec.name, sac_cfg, out / "sac")
    st = trainer.train()
    if st["frames"] < cfg.sac_frames:
        raise RuntimeError(f"the SAC run stopped at {st['frames']} of {cfg.sac_frames} steps; rerun to resume")
    demonstrator_file = out / "demonstrator.pt"
    if not demonstrator_file.exists():
        atomic_save(trainer.actor.state_dict(), demonstrator_file)
    report["demonstrator"] = {"sac_frames": st["frames"], "sac_updates": st["updates"], **st["history"][-1],
                              "eval_history": st["history"]}
    report["stages"]["sac"] = {"wall_clock_s": st["wall_clock_s"]}
    save()

    def actor(path: Path) -> torch.nn.Module:
        return load_sac_actor(path, spec.obs_dim, spec.act_dim, sac_cfg.num_cells, spec.env_id)

    def stats(td) -> dict:  # episodes cut by the data's end count as incomplete
        return episode_stats(episodes_from(td, spec.max_episode_steps or 10**9))

    def rollout(name: str, policy: torch.nn.Module, size: int, extra: dict) -> None:
        if dataset_exists(out / name):
            return
        t = time.perf_counter()
        seed = DATASET_SEED_BASE + SEED_OFFSETS[name] + cfg.seed * 100_000
        torch.manual_seed(seed)  # the stochastic policy samples from torch's RNG: same seed, same data
        td, eps = collect_transitions(spec.env_id, torch_policy_fn(policy, True), size, seed,
                                      desc=f"{spec.name} {name}")
        info = {"task": spec.name, "dataset": name, "size": size, "env_seed_start": seed, **episode_stats(eps),
                **extra}
        write_dataset(td, out / name, {**info, "episodes": eps})
        report["datasets"][name] = info
        report["stages"][name] = {"wall_clock_s": time.perf_counter() - t}
        save()

    demonstrator = actor(demonstrator_file)
    rollout("expert", demonstrator, cfg.expert_size, {"policy": "demonstrator (stochastic)"})

    # the medium policy: the snapshot closest to medium_fraction × the expert data's return
    target = cfg.medium_fraction * report["datasets"]["expert"]["return_mean"]
    evals = [e for e in st["history"] if trainer.snapshot_path(e["frames"]).exists()]
    if not evals:
        raise RuntimeError(f"no actor snapshots in {out / 'sac' / 'snapshots'}")
    medium_eval = min(evals, key=lambda e: abs(e["return_stochastic"] - target))
    medium_file = out / "medium_policy.pt"
    if not medium_file.exists():
        atomic_save(safe_load(trainer.snapshot_path(medium_eval["frames"])), medium_file)
    report["medium_policy"] = {"target_return": target, "snapshot_frames": medium_eval["frames"],
                               "snapshot_return_stochastic": medium_eval["return_stochastic"],
                               "snapshot_return_deterministic": medium_eval["return_deterministic"]}
    save()
    rollout("medium", actor(medium_file), cfg.medium_size,
            {"policy": f"demonstrator's SAC run at {medium_eval['frames']} steps (stochastic)"})

    if not dataset_exists(out / "medium-replay"):
        td = trainer.transitions()[: medium_eval["frames"]].clone()
        td["episode"] = episode_ids(td["next", "done"])
        info = {"task": spec.name, "dataset": "medium-replay", "size": td.shape[0],
                "policy": f"the SAC run's replay buffer, its first {medium_eval['frames']} steps", **stats(td)}
        write_dataset(td, out / "medium-replay", info)
        report["datasets"]["medium-replay"] = info
        save()

    if not dataset_exists(out / "medium-expert"):
        td = concat_datasets([read_dataset(out / "medium"), read_dataset(out / "expert")])
        info = {"task": spec.name, "dataset": "medium-expert", "size": td.shape[0], "policy": "medium ∪ expert",
                **stats(td)}
        write_dataset(td, out / "medium-expert", info)
        report["datasets"]["medium-expert"] = info
        save()

    if not dataset_exists(out / "demos"):
        demos = concat_datasets([collect_episode(spec.env_id, torch_policy_fn(demonstrator, False), s)
                                 for s in demo_seeds])
        info = {"task": spec.name, "kind": "demos", "policy": "demonstrator (deterministic)", "seeds": demo_seeds,
                "returns": [e["return"] for e in episodes_from(demos)],
                "lengths": [e["length"] for e in episodes_from(demos)]}
        write_dataset(demos, out / "demos", info)
        report["demos"] = info
        save()
    report["stages"]["total_session_s"] = time.perf_counter() - t0
    save()
    return report
