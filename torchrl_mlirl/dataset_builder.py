"""The D4RL-style dataset builder for the Gymnasium v5 MuJoCo tasks (it trains SAC for the medium policy, so it sits
above ``torchrl_mlirl.data`` and ``torchrl_mlirl.trainers``).

D4RL's recipe (Fu et al. 2020), rebuilt here because nothing can be downloaded on this project's machines:

- ``expert``: rollouts of the (stochastic) expert actor.
- ``medium-replay``: the replay buffer of an online SAC run stopped when its return is confirmed within ±15% of a
  target (default one third of the expert dataset's mean return; 10 evaluation episodes, then 50 to confirm).
- ``medium``: rollouts of that stochastic medium policy.
- ``medium-expert``: ``medium`` ∪ ``expert``.
- ``random``: a uniform-random policy.

Every dataset carries the true reward (for scoring and the oracle baseline only), ``terminated``/``truncated``/
``done`` flags and an ``episode`` id, and is written atomically as a TensorDict memmap folder; a rerun skips what
exists and resumes the SAC run from its checkpoint. ``manifest.json`` records sizes, returns, seeds, versions and
the wall-clock of each stage.

The SAC run is the expensive stage (hours on 2 cores); its product, the medium actor, is small (~300 KB). The
builder copies it next to the manifest as ``<task>_medium_policy.pt`` (a ``state_dict``, loaded with
``weights_only=True``), and ``BuildConfig.medium_policy`` rolls out such a file instead of training SAC, so that
``medium`` and ``medium-expert`` are rebuilt in minutes on a fresh machine (``medium-replay``, the SAC run's replay
buffer, needs the SAC run itself: built later, next to such a ``medium``, it keeps the policy that made ``medium``
and records whether the redone run reproduced it, ``same_run_as_medium``). Rollouts seed torch's RNG from their env seed, so a rebuild from the same policy
file reproduces the same data.

Seeds: dataset episodes use env seeds ``>= DATASET_SEED_BASE`` (``torchrl_mlirl.data.build``), disjoint from the
demonstrations'.

Example (tiny budgets):
    >>> import tempfile
    >>> from torchrl_mlirl.dataset_builder import BuildConfig, build_task   # doctest: +SKIP
    >>> cfg = BuildConfig(expert_size=2000, medium_size=1000, random_size=1000, sac_total_frames=2000)  # doctest: +SKIP
    >>> manifest = build_task("hopper", "../shared/experts", tempfile.mkdtemp(), cfg)  # doctest: +SKIP
"""

from __future__ import annotations

import json
import os
import shutil
import time
import warnings
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDict

from .checkpoint import atomic_save, atomic_write_json
from .data.build import (
    DATASET_SEED_BASE,
    collect_transitions,
    concat_datasets,
    dataset_exists,
    default_cache_dir,
    episode_stats,
    read_dataset,
    torch_policy_fn,
    write_dataset,
)
from .data.datasets import episode_ids
from .data.experts import load_expert
from .modules.actor_critic import load_sac_actor
from .tasks import get_task
from .trainers.sac import OnlineSACConfig, OnlineSACTrainer

DATASET_TYPES = ("random", "expert", "medium-replay", "medium", "medium-expert")
SEED_OFFSETS = {"expert": 0, "medium": 1_000_000, "random": 2_000_000, "sac": 3_000_000}
"""Env-seed offset of each stage's episodes (and of the SAC run), above ``DATASET_SEED_BASE``."""


@dataclass
class BuildConfig:
    expert_size: int = 200_000
    """Transitions in the ``expert`` dataset (D4RL: 1M)."""
    medium_size: int = 200_000
    """Transitions in the ``medium`` dataset (D4RL: 1M)."""
    random_size: int = 200_000
    """Transitions in the ``random`` dataset (D4RL: 1M)."""
    target_fraction: float = 1.0 / 3.0
    """The SAC run stops when its return is confirmed close to this fraction of the expert dataset's mean return
    (``sac.target_tolerance``, ``sac.confirm_episodes``)."""
    target_return: float | None = None
    """An explicit SAC target return (overrides ``target_fraction``)."""
    sac_total_frames: int = 1_000_000
    """Upper bound of the SAC run's environment steps."""
    sac: OnlineSACConfig = field(default_factory=OnlineSACConfig)
    """Settings of the online SAC run (its ``target_return``, ``total_frames`` and ``seed`` are set here)."""
    seed: int = 0
    """Base seed: SAC, env seeds of every dataset's episodes."""
    stages: tuple[str, ...] = DATASET_TYPES
    """Which datasets to build (a subset of ``DATASET_TYPES``; ``medium-expert`` needs both parts)."""
    medium_policy: str | None = None
    """A medium actor ``state_dict`` written by an earlier build (``<task>_medium_policy.pt``, or the folder
    holding it) to roll out instead of training SAC; ``medium-replay`` is then skipped."""


def _versions() -> dict:
    import gymnasium
    import mujoco
    import tensordict
    import torchrl

    return {"torch": torch.__version__, "torchrl": torchrl.__version__, "tensordict": tensordict.__version__,
            "gymnasium": gymnasium.__version__, "mujoco": mujoco.__version__}


# --------------------------------------------------------------------------------------------------- pipeline
def build_task(
    task: str,
    expert_path: str | os.PathLike,
    cache_dir: str | os.PathLike | None = None,
    config: BuildConfig | None = None,
    manifest_dir: str | os.PathLike | None = None,
) -> dict:
    """Build (or complete) the datasets of ``task`` under ``cache_dir/<task>/`` and return the manifest.

    ``manifest_dir``, if given, receives a copy of ``manifest.json`` as ``<task>.json`` (for committing).
    """
    cfg = config or BuildConfig()
    spec = get_task(task)
    root = Path(cache_dir or default_cache_dir()) / spec.name
    root.mkdir(parents=True, exist_ok=True)
    manifest_path = root / "manifest.json"
    manifest = _read_json(manifest_path) or {"task": spec.name, "env_id": spec.env_id, "datasets": {}, "stages": {}}
    manifest.update(seed=cfg.seed, versions=_versions(), config=asdict(cfg), expert_path=str(expert_path))
    unknown = set(cfg.stages) - set(DATASET_TYPES)
    if unknown:
        raise ValueError(f"unknown dataset types {sorted(unknown)}; known: {DATASET_TYPES}")

    def save_manifest():
        atomic_write_json(manifest, manifest_path)
        if manifest_dir is not None:
            atomic_write_json(manifest, Path(manifest_dir) / f"{spec.name}.json")

    for name in DATASET_TYPES:  # datasets on disk whose record the manifest lost (e.g. it was deleted)
        if dataset_exists(root / name) and name not in manifest["datasets"]:
            info = _read_json(root / name / "info.json")
            manifest["datasets"][name] = {k: v for k, v in info.items() if k not in ("episodes", "wall_clock_s")}
            if "wall_clock_s" in info:
                manifest["stages"].setdefault(name, {"wall_clock_s": info["wall_clock_s"]})

    def finish_stage(name: str, td: TensorDict, info: dict, eps: list[dict], t0: float) -> None:
        """Write the dataset (its info.json also keeps the stage's wall-clock) and record it in the manifest."""
        wall = time.perf_counter() - t0
        write_dataset(td, root / name, {**info, "episodes": eps, "wall_clock_s": wall})
        manifest["datasets"][name] = info
        manifest["stages"][name] = {"wall_clock_s": wall}
        save_manifest()

    def rollout_stage(name: str, act, size: int, extra: dict | None = None):
        if dataset_exists(root / name):
            return
        t0 = time.perf_counter()
        seed = DATASET_SEED_BASE + SEED_OFFSETS[name] + cfg.seed * 100_000
        torch.manual_seed(seed)  # stochastic policies sample from torch's RNG: same seed, same data
        td, eps = collect_transitions(spec.env_id, act, size, seed, desc=f"{spec.name} {name}")
        info = {"task": spec.name, "dataset": name, "size": size, "env_seed_start": seed,
                **episode_stats(eps), **(extra or {})}
        finish_stage(name, td, info, eps, t0)

    need = set(cfg.stages)
    if "medium-expert" in need:
        need |= {"medium", "expert"}
    if "medium" in need or "medium-replay" in need:
        need |= {"expert"}  # the SAC target is a fraction of the expert dataset's return

    if "random" in need:
        rng = np.random.default_rng(cfg.seed)
        rollout_stage("random", lambda o: rng.uniform(-1, 1, spec.act_dim), cfg.random_size, {"policy": "uniform"})
    if "expert" in need:
        expert = load_expert(expert_path, spec.name, stochastic=True)
        rollout_stage("expert", torch_policy_fn(expert, True), cfg.expert_size, {"policy": "expert (stochastic)"})

    if "medium-replay" in need and dataset_exists(root / "medium-replay"):
        built_utd = _read_json(root / "medium-replay" / "info.json").get("sac_utd", 1.0)  # earlier builds: 1
        if built_utd != cfg.sac.utd:
            raise ValueError(f"{root / 'medium-replay'} is the buffer of a SAC run with utd {built_utd}, not the "
                             f"{cfg.sac.utd} asked for: build this variant under another cache_dir")
    policy_file = medium_policy_file(cfg.medium_policy, spec.name) if cfg.medium_policy else None
    if policy_file is not None and "medium-replay" in need:
        need.discard("medium-replay")
        if "medium-replay" not in manifest["datasets"]:
            print(f"{spec.name}: medium-replay skipped (it is the SAC run's replay buffer; {policy_file} replaces "
                  "the SAC run)", flush=True)

    if "medium" in need or "medium-replay" in need:
        expert_ret = manifest["datasets"]["expert"]["return_mean"]
        target = cfg.target_return if cfg.target_return is not None else cfg.target_fraction * expert_ret
        sac_cfg = OnlineSACConfig(**{**asdict(cfg.sac), "target_return": target, "total_frames": cfg.sac_total_frames,
                                     "seed": DATASET_SEED_BASE + SEED_OFFSETS["sac"] + cfg.seed * 100_000})
        sac_dir = root / "sac"
        if policy_file is not None and not (sac_dir / "medium_policy.pt").exists():
            load_sac_actor(policy_file, spec.obs_dim, spec.act_dim, sac_cfg.num_cells, spec.env_id)
            sac_dir.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(policy_file, sac_dir / "medium_policy.pt")
            record = (_read_json(policy_file.parent / f"{spec.name}.json") or {}).get("medium_policy", {})
            manifest["medium_policy"] = {**record, "source": str(policy_file)}
            save_manifest()
        elif (("medium-replay" in need and not dataset_exists(root / "medium-replay"))
              or ("medium" in need and not dataset_exists(root / "medium")
                  and not (sac_dir / "medium_policy.pt").exists())):
            # SAC only for a missing replay buffer, or for a medium policy that is nowhere yet. medium-replay
            # alone, next to a medium dataset rolled out from a recorded policy: the SAC run is redone for its
            # replay buffer, and the recorded policy (which made medium) stays as it is
            t0 = time.perf_counter()
            kept = (torch.load(sac_dir / "medium_policy.pt", weights_only=True)
                    if dataset_exists(root / "medium") and (sac_dir / "medium_policy.pt").exists() else None)
            trainer = OnlineSACTrainer(spec.name, sac_cfg, sac_dir)
            st = trainer.train()
            if not st["reached_target"]:
                manifest["stages"]["sac"] = {"status": "target not reached", "frames": st["frames"], "target": target}
                save_manifest()
                raise RuntimeError(
                    f"SAC on {spec.env_id} did not reach {target:.1f} in {st['frames']} steps; raise "
                    f"sac_total_frames and rerun (it resumes from {sac_dir / 'checkpoint.pt'})"
                )
            weights = trainer.actor.state_dict()
            last = st["history"][-1]
            run = {"sac_frames": st["frames"], "sac_updates": st["updates"], "sac_utd": sac_cfg.utd,
                   "eval_history": st["history"]}
            if kept is None:
                atomic_save(weights, sac_dir / "medium_policy.pt")
                if manifest_dir is not None:
                    atomic_save(weights, Path(manifest_dir) / f"{spec.name}_medium_policy.pt")
                if last.get("overshoot"):
                    warnings.warn(f"{spec.name}: the medium policy's confirmed return {last['confirmed_return']:.1f} "
                                  f"is above the target {target:.1f} + {100 * sac_cfg.target_tolerance:.0f}%: "
                                  "evaluate more often (--sac-eval-every-near-target) and rebuild", stacklevel=2)
                manifest["medium_policy"] = {"target_return": target, "expert_return": expert_ret, **last, **run}
                replay_run = {}
            else:
                same = kept.keys() == weights.keys() and all(torch.equal(kept[k], weights[k]) for k in kept)
                replay_run = {"same_run_as_medium": same, **run, "stop_evaluation": last}
                if not same:
                    warnings.warn(f"{spec.name}: the SAC run redone for medium-replay stopped at a policy other than "
                                  f"the one that made the medium dataset ({sac_dir / 'medium_policy.pt'}, kept): "
                                  "medium-replay is the replay buffer of a run like medium's, not of the same run "
                                  "(manifest: same_run_as_medium false)", stacklevel=2)
            manifest["stages"]["sac"] = {"wall_clock_s": st["wall_clock_s"],
                                         "session_wall_clock_s": time.perf_counter() - t0}
            if not dataset_exists(root / "medium-replay"):
                td = trainer.transitions()
                td["episode"] = episode_ids(td["next", "done"])
                eps = episodes_from(td)
                info = {"task": spec.name, "dataset": "medium-replay", "size": td.shape[0],
                        "policy": "SAC replay buffer", "sac_utd": sac_cfg.utd, **episode_stats(eps), **replay_run}
                write_dataset(td, root / "medium-replay", {**info, "episodes": eps})
                manifest["datasets"]["medium-replay"] = info
            save_manifest()
        if "medium" in need and not dataset_exists(root / "medium"):
            actor = load_sac_actor(sac_dir / "medium_policy.pt", spec.obs_dim, spec.act_dim, sac_cfg.num_cells,
                                   spec.env_id)
            rollout_stage("medium", torch_policy_fn(actor, True), cfg.medium_size, {"policy": "SAC medium (stochastic)"})

    if "medium-expert" in need and not dataset_exists(root / "medium-expert"):
        t0 = time.perf_counter()
        td = concat_datasets([read_dataset(root / "medium"), read_dataset(root / "expert")])
        eps = episodes_from(td)
        info = {"task": spec.name, "dataset": "medium-expert", "size": td.shape[0], "policy": "medium ∪ expert",
                **episode_stats(eps)}
        finish_stage("medium-expert", td, info, eps, t0)
    save_manifest()
    return manifest


def datasets_table(manifest_dir: str | os.PathLike) -> str:
    """A Markdown table of every ``<task>.json`` manifest in ``manifest_dir`` (sizes, returns, stage times)."""
    rows = ["| task | dataset | transitions | episodes | return mean ± std [min, max] | build wall-clock (s) |",
            "|---|---|---|---|---|---|"]
    notes = []
    for f in sorted(Path(manifest_dir).glob("*.json")):
        m = json.loads(f.read_text())
        stages = m.get("stages", {})
        for name in DATASET_TYPES:
            d = m.get("datasets", {}).get(name)
            if d is None:
                continue
            wall = stages.get("sac" if name == "medium-replay" else name, {}).get("wall_clock_s")
            rows.append(f"| {m['task']} | {name} | {d['size']} | {d['num_episodes']} | {d['return_mean']:.1f} ± "
                        f"{d['return_std']:.1f} [{d['return_min']:.1f}, {d['return_max']:.1f}] | "
                        f"{'' if wall is None else f'{wall:.0f}'} |")
        mp = m.get("medium_policy")
        if mp:
            got = m["datasets"].get("medium", {}).get("return_mean")
            confirmed = (f", confirmed {mp['confirmed_return']:.1f} over {mp['confirmed_episodes']} episodes"
                         if "confirmed_return" in mp else "")
            utd = mp.get("sac_utd", 1.0)  # manifests written before the option: 1
            notes.append(f"- {m['task']}: SAC stopped after {mp['sac_frames']} steps"
                         + (f" ({utd} updates per step)" if utd != 1.0 else "") + " when its stochastic evaluation "
                         f"({mp['return_stochastic']:.1f}{confirmed}; deterministic {mp['return_deterministic']:.1f}) "
                         f"reached the target {mp['target_return']:.1f} (1/3 of the expert dataset's "
                         f"{mp['expert_return']:.1f})"
                         + (f"; the medium dataset's episodes average {got:.1f} "
                            f"({100 * got / mp['target_return']:.0f}% of the target)" if got is not None else ""))
        replay = m.get("datasets", {}).get("medium-replay", {})
        if "same_run_as_medium" in replay:
            notes.append(f"- {m['task']}: medium-replay was built later, from the SAC run redone ({replay['sac_frames']} "
                         "steps): " + ("it reproduced the policy that made medium, bit for bit" if replay["same_run_as_medium"]
                                       else "it stopped at another policy than the one that made medium (kept), so "
                                            "medium-replay is the buffer of a run like medium's, not of the same run"))
    return "\n".join(rows + [""] + notes) + "\n"


def manifest_differences(built: dict, reference: dict, rtol: float = 0.01) -> list[str]:
    """How a build's manifest differs from a reference one (e.g. the committed ``benchmarks/datasets/<task>.json``):
    package versions, and per dataset both hold its transitions, episodes and mean return (beyond ``rtol``).

    The same recipe, seeds and policy files reproduce the data bit for bit only under the same MuJoCo build: walker2d
    rebuilt under MuJoCo 4.2.0 from the files a 4.0.1 build committed has 214 expert episodes of mean return 4146.0
    against 220 and 4005.8. Data that differ train a new world model, so runs on them do not share the earlier
    runs' fit. Empty when nothing differs.

    Example:
        >>> a = {"versions": {"mujoco": "4.0.1"},
        ...      "datasets": {"expert": {"size": 10, "num_episodes": 2, "return_mean": 5.0}}}
        >>> b = {"versions": {"mujoco": "4.2.0"},
        ...      "datasets": {"expert": {"size": 10, "num_episodes": 3, "return_mean": 5.0}}}
        >>> manifest_differences(b, a)
        ['mujoco 4.2.0 (reference 4.0.1)', 'expert: num_episodes 3 (reference 2)']
    """
    out = []
    ref_versions = reference.get("versions", {})
    for pkg, version in built.get("versions", {}).items():
        if pkg in ref_versions and ref_versions[pkg] != version:
            out.append(f"{pkg} {version} (reference {ref_versions[pkg]})")
    ref_data = reference.get("datasets", {})
    for name in DATASET_TYPES:
        got, ref = built.get("datasets", {}).get(name), ref_data.get(name)
        if got is None or ref is None:
            continue
        for key in ("size", "num_episodes", "return_mean"):
            a, b = got.get(key), ref.get(key)
            if a is None or b is None:
                continue
            if (abs(a - b) > rtol * abs(b)) if key == "return_mean" else a != b:
                out.append(f"{name}: {key} {a:.1f} (reference {b:.1f})" if key == "return_mean"
                           else f"{name}: {key} {a} (reference {b})")
    return out


def medium_policy_file(path: str | os.PathLike, task: str) -> Path:
    """``path`` itself, or ``path/<task>_medium_policy.pt`` if ``path`` is a folder; raises if it does not exist."""
    path = Path(path)
    file = path / f"{task}_medium_policy.pt" if path.is_dir() else path
    if not file.is_file():
        raise FileNotFoundError(f"no medium policy for {task!r} at {file} (an earlier build writes "
                                f"<manifest-dir>/{task}_medium_policy.pt)")
    return file


def episodes_from(td: TensorDict, max_episode_steps: int = 1000) -> list[dict]:
    """Per-episode records of a dataset; an episode is complete if it terminated or hit the time limit."""
    ep = td["episode"]
    rew = td["next", "reward"].reshape(-1)
    term = td["next", "terminated"].reshape(-1)
    ids, counts = torch.unique_consecutive(ep, return_counts=True)
    out, start = [], 0
    for i, c in zip(ids.tolist(), counts.tolist()):
        sl = slice(start, start + c)
        out.append({"episode": i, "length": c, "return": float(rew[sl].sum()), "terminated": bool(term[sl][-1]),
                    "complete": bool(term[sl][-1]) or c >= max_episode_steps})
        start += c
    return out


def _read_json(path: Path) -> dict | None:
    return json.loads(path.read_text()) if path.exists() else None
