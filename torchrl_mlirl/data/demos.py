"""Expert demonstrations: N trajectories of variable length with explicit boundaries.

The reference code assumes every expert trajectory has 1000 steps and indexes them by a fixed stride; hopper and
walker experts fall, so here each trajectory keeps its own length. Stored padded as a TensorDict ``[N, T_max]``
with a boolean ``mask``; true returns are kept for scoring only (never for training).

Example:
    >>> import torch
    >>> from torchrl_mlirl.data.demos import ExpertDemos
    >>> from torchrl_mlirl.data.build import collect_transitions
    >>> import numpy as np
    >>> rng = np.random.default_rng(0)
    >>> td, _ = collect_transitions("Hopper-v5", lambda o: rng.uniform(-1, 1, 3), 300, seed=7, desc="doc")
    >>> demos = ExpertDemos.from_transitions(td, num_trajectories=3)
    >>> demos.num_trajectories, demos.trajectories().shape[0], demos.initial_states().shape
    (3, 3, torch.Size([3, 11]))
    >>> bool((demos.lengths == demos.trajectories()["mask"].sum(-1)).all())
    True
"""

from __future__ import annotations

import os
from collections.abc import Callable

import numpy as np
import torch
from tensordict import TensorDict

from ..checkpoint import atomic_save, safe_load

DEMO_SEED_LIMIT = 1_000_000
"""Demonstration episodes use env seeds below this; dataset episodes (``data.build``) use seeds above it."""


class ExpertDemos:
    """N expert trajectories.

    Attributes:
        data: TensorDict ``[N, T_max]`` with ``observation``, ``action``, ``mask`` and
            ``("next", "observation")``, ``("next", "reward")`` (true reward: scoring only).
        lengths: ``[N]`` steps of each trajectory.
        returns: ``[N]`` true undiscounted return of each trajectory (scoring only).
        terminated: ``[N]`` whether the trajectory ended by termination (a fall) rather than the time limit.
        seeds: env seed of each trajectory (``-1`` when unknown).
    """

    def __init__(self, data: TensorDict, lengths: torch.Tensor, returns: torch.Tensor, terminated: torch.Tensor,
                 seeds: torch.Tensor | None = None):
        if data.batch_dims != 2:
            raise ValueError(f"demo data must be [N, T], got {tuple(data.shape)}")
        if 0 in data.shape:  # [0, T] or [N, 0]
            raise ValueError(f"demos hold no transitions (data {tuple(data.shape)}): give at least one "
                             f"non-empty trajectory")
        self.data, self.lengths = data, lengths.long()
        self.returns, self.terminated = returns.float(), terminated.bool()
        self.seeds = seeds.long() if seeds is not None else torch.full_like(self.lengths, -1)
        if not torch.equal(self.data["mask"].sum(-1).long(), self.lengths):
            raise ValueError("demo mask and lengths disagree")
        empty = (self.lengths < 1).nonzero().squeeze(-1)
        if empty.numel():
            raise ValueError(f"demo trajectories {empty.tolist()} have zero length: each needs a step or more")

    @property
    def num_trajectories(self) -> int:
        return self.data.shape[0]

    @property
    def mean_return(self) -> float:
        """The demonstrator's return (mean over the demos), the reference of ``percent_of_demonstrator``."""
        return float(self.returns.mean())

    def trajectories(self) -> TensorDict:
        """``[N, T_max]`` observation/action/mask, for the trajectory estimator of ``MLIRLRewardLoss``."""
        return self.data.select("observation", "action", "mask")

    def transitions(self, max_steps: int | None = None) -> TensorDict:
        """All valid transitions (optionally only the first ``max_steps`` of each trajectory), flat ``[M]``, with
        ``("next", "terminated")`` true on the last step of each trajectory that ended by termination."""
        mask = self.data["mask"]
        if max_steps is not None:
            mask = mask & (torch.arange(mask.shape[1]) < max_steps)
        term = torch.zeros(*self.data.shape, 1, dtype=torch.bool)
        rows = torch.nonzero(self.terminated).squeeze(-1)
        term[rows, self.lengths[rows] - 1] = True
        data = self.data.clone()
        data["next", "terminated"] = term
        return data[mask].exclude("mask")

    def initial_states(self) -> torch.Tensor:
        """``[N, d]`` first observation of each trajectory (start states of the reward step's model rollouts)."""
        return self.data["observation"][:, 0]

    def subset(self, num: int) -> ExpertDemos:
        """The first ``num`` trajectories."""
        if not 0 < num <= self.num_trajectories:
            raise ValueError(f"asked for {num} demos, have {self.num_trajectories}")
        T = int(self.lengths[:num].max())
        return ExpertDemos(self.data[:num, :T].clone(), self.lengths[:num], self.returns[:num],
                           self.terminated[:num], self.seeds[:num])

    def split(self, num: int) -> tuple["ExpertDemos", "ExpertDemos | None"]:
        """The first ``num`` trajectories, and the rest (held out, e.g. for the reward metric) or ``None``."""
        head = self.subset(num)
        if num == self.num_trajectories:
            return head, None
        rest = ExpertDemos(self.data[num:], self.lengths[num:], self.returns[num:], self.terminated[num:],
                           self.seeds[num:])
        return head, rest

    # --------------------------------------------------------------------------------------------- building
    @classmethod
    def from_episodes(cls, episodes: list[TensorDict], seeds: list[int] | None = None) -> ExpertDemos:
        """Pad a list of flat episode TensorDicts (TED layout) into demos."""
        if not episodes:
            raise ValueError("no episodes given")
        empty = [i for i, e in enumerate(episodes) if e.shape[0] == 0]
        if empty:
            raise ValueError(f"episodes {empty} have zero length: each needs at least one step")
        T = max(e.shape[0] for e in episodes)
        rows = []
        for e in episodes:
            e = e.select("observation", "action", ("next", "observation"), ("next", "reward"),
                         ("next", "terminated"))
            pad = T - e.shape[0]
            row = torch.cat([e, e[-1:].expand(pad).clone().zero_()]) if pad else e
            row["mask"] = torch.arange(T) < e.shape[0]
            rows.append(row)
        data = torch.stack(rows)
        lengths = torch.tensor([e.shape[0] for e in episodes])
        returns = torch.stack([e["next", "reward"].sum() for e in episodes])
        term = torch.stack([e["next", "terminated"][-1].reshape(()) for e in episodes])
        data = data.exclude(("next", "terminated"))
        return cls(data, lengths, returns, term, torch.tensor(seeds) if seeds is not None else None)

    @classmethod
    def from_transitions(cls, td: TensorDict, num_trajectories: int | None = None,
                         complete_only: bool = True) -> ExpertDemos:
        """Take trajectories from a dataset split by its ``episode`` ids (in order of appearance).

        ``complete_only`` skips episodes that were cut (neither terminated nor reaching the 1000-step limit).
        """
        if num_trajectories is not None and num_trajectories < 1:
            raise ValueError(f"num_trajectories must be at least 1 (or None for all), got {num_trajectories}")
        if "episode" not in td.keys():
            raise ValueError("transitions need an 'episode' key to be split into demos")
        _, counts = torch.unique_consecutive(td["episode"], return_counts=True)
        episodes, start = [], 0
        for c in counts.tolist():
            e = td[start : start + c]
            start += c
            done_by_itself = bool(e["next", "terminated"][-1]) or bool(e["next", "truncated"][-1]) and c >= 1000
            if complete_only and not done_by_itself:
                continue
            episodes.append(e)
            if num_trajectories is not None and len(episodes) == num_trajectories:
                break
        if num_trajectories is not None and len(episodes) < num_trajectories:
            raise ValueError(f"dataset holds only {len(episodes)} usable episodes, {num_trajectories} asked")
        return cls.from_episodes(episodes)

    @classmethod
    def from_policy(cls, task: str, act: Callable[[np.ndarray], np.ndarray], num_trajectories: int,
                    seed: int = 0, max_steps: int = 1000) -> ExpertDemos:
        """Roll out ``act`` (numpy obs → numpy action) for ``num_trajectories`` episodes of the real env.

        Episode i uses env seed ``seed * 1000 + i`` (below ``DEMO_SEED_LIMIT``, disjoint from dataset seeds).
        """
        from ..tasks import get_task
        from .build import collect_episode

        if num_trajectories < 1:
            raise ValueError(f"num_trajectories must be at least 1, got {num_trajectories}")
        spec = get_task(task)
        seeds = [seed * 1000 + i for i in range(num_trajectories)]
        if max(seeds) >= DEMO_SEED_LIMIT:
            raise ValueError(f"demo seeds must stay below {DEMO_SEED_LIMIT}; use a smaller seed")
        episodes = [collect_episode(spec.env_id, act, s, max_steps) for s in seeds]
        return cls.from_episodes(episodes, seeds)

    @classmethod
    def from_expert(cls, expert_path: str | os.PathLike, task: str, num_trajectories: int, seed: int = 0,
                    stochastic: bool = False) -> ExpertDemos:
        """Demos of the ``.npz`` expert actor of ``task`` (deterministic by default)."""
        from .build import torch_policy_fn
        from .experts import load_expert

        actor = load_expert(expert_path, task, stochastic=stochastic)
        return cls.from_policy(task, torch_policy_fn(actor, stochastic), num_trajectories, seed)

    # --------------------------------------------------------------------------------------------- files
    def save(self, path: str | os.PathLike) -> None:
        atomic_save({"data": self.data.to_dict(), "shape": list(self.data.shape), "lengths": self.lengths,
                     "returns": self.returns, "terminated": self.terminated, "seeds": self.seeds}, path)

    @classmethod
    def load(cls, path: str | os.PathLike) -> ExpertDemos:
        ck = safe_load(path)
        return cls(TensorDict(ck["data"], batch_size=ck["shape"]), ck["lengths"], ck["returns"], ck["terminated"],
                   ck["seeds"])

    def summary(self) -> dict:
        return {"num_trajectories": self.num_trajectories, "lengths": self.lengths.tolist(),
                "returns": self.returns.tolist(), "mean_return": self.mean_return,
                "terminated": int(self.terminated.sum()), "seeds": self.seeds.tolist()}
