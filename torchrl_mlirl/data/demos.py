"""Expert demonstrations: N trajectories of variable length with explicit boundaries.

The reference code assumes every expert trajectory has 1000 steps and indexes them by a fixed stride; hopper and
walker experts fall, so here each trajectory keeps its own length. Stored padded as a TensorDict ``[N, T_max]``
with a boolean ``mask``; true returns are kept for scoring only (never for training).

Demos come from an expert rolled out in the env (:meth:`ExpertDemos.from_expert`), a saved file
(:meth:`ExpertDemos.load`) or any dataset :func:`~torchrl_mlirl.data.datasets.load_transitions` reads,
split at its episode boundaries (:meth:`ExpertDemos.from_source`, :meth:`ExpertDemos.from_transitions`). A
reward-free source trains as well; its demonstrator return is NaN (``has_returns`` is false): it cannot score.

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
from .datasets import episode_ids

DEMO_SEED_LIMIT = 1_000_000
"""Demonstration episodes use env seeds below this; dataset episodes (``data.build``) use seeds above it."""


class ExpertDemos:
    """N expert trajectories.

    Attributes:
        data: TensorDict ``[N, T_max]`` with ``observation``, ``action``, ``mask`` and
            ``("next", "observation")``, ``("next", "reward")`` (true reward: scoring only).
        lengths: ``[N]`` steps of each trajectory.
        returns: ``[N]`` true undiscounted return of each trajectory (scoring only; NaN without rewards).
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
    def has_returns(self) -> bool:
        """Whether every demo has a true return (no NaN reward): only then can the demos score a run."""
        return bool(torch.isfinite(self.returns).all())

    @property
    def mean_return(self) -> float:
        """The demonstrator's return (mean over the demos), the reference of ``percent_of_demonstrator``;
        NaN (never a partial mean) when a demo has no return (a reward-free source, see ``has_returns``)."""
        return float(self.returns.mean()) if self.has_returns else float("nan")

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
    def from_transitions(cls, td: TensorDict, num_trajectories: int | None = None, complete_only: bool = True,
                         *, min_trajectories: int | None = None, source: str = "the dataset") -> ExpertDemos:
        """Take the first ``num_trajectories`` episodes (all when ``None``) of a dataset, in order.

        Episodes (see :func:`episode_spans`) may have any length; ``complete_only`` skips incomplete ones.
        Raises ``ValueError`` naming ``source`` and its complete/incomplete counts when fewer than
        ``min_trajectories`` (default ``num_trajectories``, at least 1) are there.
        """
        if num_trajectories is not None and num_trajectories < 1:
            raise ValueError(f"num_trajectories must be at least 1 (or None for all), got {num_trajectories}")
        need = num_trajectories if min_trajectories is None else min_trajectories
        need = 1 if need is None else need
        if need < 1 or (num_trajectories is not None and need > num_trajectories):
            raise ValueError(f"min_trajectories must lie in [1, num_trajectories], got {min_trajectories}")
        starts, lengths, complete = episode_spans(td)
        rows = (complete if complete_only else torch.ones_like(complete)).nonzero().squeeze(-1).tolist()
        if len(rows) < need:
            n_full = int(complete.sum())
            kind = "complete " if complete_only else ""
            raise ValueError(
                f"{source} holds {len(rows)} {kind}episodes ({len(complete) - n_full} incomplete, cut by the "
                f"end of the data), {need} asked"
                + ("" if n_full else ": an episode is complete when it ends terminated or truncated"))
        rows = rows[:num_trajectories]
        return cls.from_episodes([td[int(starts[i]) : int(starts[i] + lengths[i])] for i in rows])

    @classmethod
    def from_source(cls, source: str | os.PathLike, task: str | None = None,
                    num_trajectories: int | None = None, *, min_trajectories: int | None = None,
                    root: str | os.PathLike | None = None, download: bool = True) -> ExpertDemos:
        """Demos from a saved demos file (:meth:`save`) or anything
        :func:`~torchrl_mlirl.data.datasets.load_transitions` reads (a local dataset folder, a raw D4RL
        ``.hdf5`` file, ``d4rl:<id>``, ``minari:<id>``; ``root`` and ``download`` are its options), split by
        :meth:`from_transitions`. ``task`` checks the observation and action sizes; errors name ``source``.

        The D4RL loaders drop done steps whose next state is unknown (``d4rl:`` its time-outs, as its terminal
        steps are kept here with the zero next observation torchrl gives them; a ``.hdf5`` file without
        ``next_observations`` every done step): such an episode ends one step early, where the stream jumps,
        and counts as truncated there (:func:`end_at_gaps`).
        """
        from .datasets import load_transitions, validate_transitions

        name = str(source)
        hdf5, d4rl = name.endswith((".hdf5", ".h5")), name.startswith("d4rl:")
        saved = os.path.isfile(name) and not hdf5
        try:
            if saved:
                demos = cls.load(name)
                validate_transitions(demos.transitions(), task=task)
            else:
                td = load_transitions(name, task=task, root=root, download=download,
                                      **({"keep_terminal": True} if d4rl else {}))
        except ValueError as e:
            raise ValueError(f"{name}: {e}") from e
        if saved:
            return demos.take(num_trajectories, min_trajectories, name)
        if d4rl or (hdf5 and not _has_next_observations(name)):
            td = end_at_gaps(td)
        return cls.from_transitions(td, num_trajectories, min_trajectories=min_trajectories, source=name)

    def take(self, num: int | None, at_least: int | None = None, source: str = "the demos") -> ExpertDemos:
        """The first ``num`` trajectories (all when ``None``, fewer when only ``at_least`` are there)."""
        need = (num or 1) if at_least is None else at_least
        if self.num_trajectories < need:
            raise ValueError(f"{source} holds {self.num_trajectories} trajectories, {need} asked")
        return self if num is None or num >= self.num_trajectories else self.subset(num)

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


# ------------------------------------------------------------------------------------------------- episodes
def episode_spans(td: TensorDict) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``(start, length, complete)`` of each episode of a dataset, in order of appearance.

    Episodes are split at changes of the ``episode`` key (without one, after each done = terminated |
    truncated step). An episode is complete when its last step is terminated or truncated (a time-limit end is
    a whole demo of the task's horizon, whatever its length). The dataset's last episode is incomplete with
    neither flag, and also when truncated but shorter than the longest episode: ``data.build`` flags the
    episode it cuts at the dataset's size truncated, while a time limit ends one at the horizon, which no
    episode exceeds.
    """
    keys = td.keys(include_nested=True)
    n = td.shape[0]
    term = td.get(("next", "terminated")).reshape(n).bool()
    trunc = td.get(("next", "truncated")).reshape(n).bool() if ("next", "truncated") in keys else term & False
    ids = td.get("episode").reshape(n) if "episode" in keys else episode_ids(term | trunc)
    _, lengths = torch.unique_consecutive(ids, return_counts=True)
    ends = lengths.cumsum(0) - 1
    complete = term[ends] | trunc[ends]
    if lengths.numel() and not term[ends[-1]] and lengths[-1] < lengths.max():
        complete[-1] = False
    return ends - lengths + 1, lengths, complete


def end_at_gaps(td: TensorDict) -> TensorDict:
    """End an episode wherever the stream jumps (a step's next observation is not the next row's
    observation) after a step with neither flag: a loader dropped the done step there, so that step is marked
    truncated, and the ``episode`` ids are renumbered from the flags."""
    obs, nxt = td.get("observation"), td.get(("next", "observation"))
    term = td.get(("next", "terminated")).reshape(-1)
    trunc = td.get(("next", "truncated")).reshape(-1).clone()
    gap = ~torch.isclose(nxt[:-1], obs[1:], rtol=1e-5, atol=1e-6).all(-1)
    trunc[:-1] |= gap & ~term[:-1]
    td = td.clone()
    td.set(("next", "truncated"), trunc.reshape(-1, 1))
    td.set(("next", "done"), (term | trunc).reshape(-1, 1))
    td.set("episode", episode_ids(term | trunc))
    return td


def _has_next_observations(path: str) -> bool:
    import h5py

    with h5py.File(path, "r") as f:
        return "next_observations" in f
