"""Loading and validating transition datasets into the canonical TorchRL "TED" TensorDict.

Canonical layout (``[N]``, float32 and bool)::

    observation [N, d]          action [N, a]          episode [N] (int64, where known)
    next: observation [N, d]    reward [N, 1] (true reward: evaluation / oracle only)
          terminated [N, 1]     truncated [N, 1]       done [N, 1]

Sources accepted by :func:`load_transitions`:

- a local folder written by :mod:`torchrl_mlirl.data.build` (``<cache>/<task>/<dataset>``), or a bare
  TensorDict memmap folder;
- ``"d4rl:<id>"`` (e.g. ``d4rl:hopper-medium-v2``) through ``torchrl.data.datasets.D4RLExperienceReplay``;
- ``"minari:<id>"`` (e.g. ``minari:mujoco/hopper/medium-v0``) through ``MinariExperienceReplay``, with the
  torchrl 0.15.0 all-zeros conversion bug worked around;
- a raw D4RL ``.hdf5`` file (``observations``, ``actions``, ``rewards``, ``terminals``, ``timeouts`` and
  optionally ``next_observations``), read with h5py.

D4RL quirks handled: torchrl zeroes ``("next", "observation")`` on every done step, so those rows (time-outs
and, by default, terminal steps) are dropped, since their next state is unknown; the shifted root
``reward``/``done`` entries are discarded (only the ``("next", ...)`` ones are kept).

Example:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> from torchrl_mlirl.data.datasets import validate_transitions
    >>> td = TensorDict(observation=torch.zeros(4, 11), action=torch.zeros(4, 3),
    ...     next=TensorDict(observation=torch.zeros(4, 11), reward=torch.zeros(4, 1),
    ...                     terminated=torch.zeros(4, 1, dtype=torch.bool), truncated=torch.zeros(4, 1, dtype=torch.bool),
    ...                     done=torch.zeros(4, 1, dtype=torch.bool), batch_size=[4]), batch_size=[4])
    >>> validate_transitions(td, task="hopper").shape
    torch.Size([4])
"""

from __future__ import annotations

import contextlib
import os
from pathlib import Path

import torch
from tensordict import TensorDict, TensorDictBase

from ..tasks import get_task

OBS, ACT = "observation", "action"
NEXT_OBS, REWARD = ("next", "observation"), ("next", "reward")
TERMINATED, TRUNCATED, DONE = ("next", "terminated"), ("next", "truncated"), ("next", "done")
REQUIRED_KEYS = (OBS, ACT, NEXT_OBS, TERMINATED)
ACTION_TOLERANCE = 1e-4
"""How far (float round-off) actions may stray outside ``[-1, 1]`` in :func:`validate_transitions`."""


def load_transitions(
    source: str | os.PathLike,
    task: str | None = None,
    *,
    root: str | os.PathLike | None = None,
    download: bool = True,
    keep_terminal: bool = False,
    load_from_local_minari: bool = False,
) -> TensorDict:
    """Load ``source`` into the canonical TED TensorDict and validate it (see the module docstring).

    Args:
        source: a local folder, ``"d4rl:<id>"``, ``"minari:<id>"`` or a raw D4RL ``.hdf5`` path.
        task: task name (or Gymnasium/D4RL/Minari id) to check the observation and action sizes against;
            inferred from a D4RL/Minari id when omitted.
        root: torchrl's dataset cache root for D4RL/Minari (torchrl's default when ``None``).
        download: let torchrl download a D4RL/Minari dataset that is not cached.
        keep_terminal: keep D4RL terminal rows, whose next observation torchrl has zeroed (off by default).
        load_from_local_minari: convert a dataset from ``$MINARI_DATASETS_PATH`` instead of downloading.
    """
    source = str(source)
    if source.startswith("d4rl:"):
        dataset_id = source.split(":", 1)[1]
        td = _load_d4rl(dataset_id, root, download, keep_terminal)
        task = task or dataset_id
    elif source.startswith("minari:"):
        dataset_id = source.split(":", 1)[1]
        td = _load_minari(dataset_id, root, download, load_from_local_minari)
        task = task or dataset_id
    elif source.endswith((".hdf5", ".h5")):
        td = load_d4rl_hdf5(source)
    else:
        td = _load_local(Path(source))
        if task is None and (Path(source) / "info.json").exists():
            import json

            task = json.loads((Path(source) / "info.json").read_text()).get("task")
    return validate_transitions(canonicalize(td), task=task)


def episode_ids(done: torch.Tensor) -> torch.Tensor:
    """Episode id of each row of a contiguous stream whose episodes end at ``done`` rows: ``[N]`` int64."""
    d = done.reshape(-1).long()
    return torch.cat([torch.zeros(1, dtype=torch.long, device=d.device), d.cumsum(0)[:-1]]) if d.numel() else d


# ------------------------------------------------------------------------------------------------ sources
def _load_local(path: Path) -> TensorDict:
    if not path.exists():
        raise FileNotFoundError(f"no dataset at {path}")
    data = path / "data" if (path / "data").is_dir() else path
    check_memmap_sizes(data)
    try:  # read-only (copy-on-write): a read never writes, grows or shrinks a file
        return TensorDict.load_memmap(data, mode="r").to_tensordict()
    except Exception as e:
        raise ValueError(f"{path} is not a TensorDict memmap dataset folder: {e}") from e


def check_memmap_sizes(folder: Path) -> None:
    """Check each ``<key>.memmap`` file of a TensorDict memmap ``folder`` (and its sub-folders) against the
    shape and dtype its ``meta.json`` records (a cut file would otherwise read as zeros); raise ``ValueError``
    naming the file, the expected and the actual size. A folder without ``meta.json`` is left to
    ``load_memmap``."""
    import json
    import math

    meta_file = Path(folder) / "meta.json"
    if not meta_file.exists():
        return
    for key, meta in json.loads(meta_file.read_text()).items():
        if not isinstance(meta, dict):
            continue
        if (Path(folder) / key / "meta.json").exists():
            check_memmap_sizes(Path(folder) / key)
            continue
        dtype = getattr(torch, str(meta.get("dtype", "")).removeprefix("torch."), None)
        if not isinstance(dtype, torch.dtype) or "shape" not in meta or meta.get("is_nested"):
            continue
        file = Path(folder) / f"{key}.memmap"
        expected = math.prod(meta["shape"]) * dtype.itemsize
        actual = file.stat().st_size if file.exists() else None
        if actual != expected:
            found = "the file is missing" if actual is None else f"it holds {actual} bytes"
            raise ValueError(f"{file} should hold {expected} bytes (shape {meta['shape']}, {dtype} in "
                             f"{meta_file}), but {found}: the dataset is truncated or corrupt; rebuild or "
                             f"re-copy it")


def _load_d4rl(dataset_id: str, root, download: bool, keep_terminal: bool) -> TensorDict:
    from torchrl.data.datasets import D4RLExperienceReplay

    kwargs = {"root": str(root)} if root is not None else {}
    ds = D4RLExperienceReplay(dataset_id, batch_size=1, download=download, direct_download=True, **kwargs)
    td = ds[:].exclude("index", "reward", "done", "terminated", "truncated")
    return _drop_unknown_next(td, keep_terminal)


def _drop_unknown_next(td: TensorDict, keep_terminal: bool) -> TensorDict:
    """Drop D4RL rows whose ``("next", "observation")`` torchrl zeroed (done steps)."""
    done = td.get(DONE).reshape(-1).bool()
    term = td.get(TERMINATED).reshape(-1).bool()
    drop = done & ~term if keep_terminal else done
    return td[~drop]


@contextlib.contextmanager
def fix_minari_memmap_like():
    """Work around torchrl 0.15.0's Minari converter, which writes a content-less ``memmap_like`` copy (all
    zeros) of the data it just filled: copy the content into the memmap after it is created."""
    from tensordict import TensorDictBase as _TDB

    orig = _TDB.memmap_like

    def patched(self, prefix=None, *args, **kwargs):
        out = orig(self, prefix, *args, **kwargs)
        out.update_(self)
        return out

    _TDB.memmap_like = patched
    try:
        yield
    finally:
        _TDB.memmap_like = orig


def _load_minari(dataset_id: str, root, download: bool, load_from_local_minari: bool) -> TensorDict:
    from torchrl.data.datasets import MinariExperienceReplay

    kwargs = {"root": str(root)} if root is not None else {}
    with fix_minari_memmap_like():
        ds = MinariExperienceReplay(dataset_id, batch_size=1, download=download,
                                    load_from_local_minari=load_from_local_minari, **kwargs)
    td = ds[:].exclude("index")
    if not bool(td.get(OBS).abs().sum()):
        raise ValueError(
            f"the Minari dataset {dataset_id} loaded as all zeros: a cached copy made by torchrl 0.15.0's buggy "
            f"converter; delete {Path(ds.root) / dataset_id} and load again"
        )
    return td


def load_d4rl_hdf5(path: str | os.PathLike) -> TensorDict:
    """Read a raw D4RL hdf5 file. With ``next_observations`` every row is kept; without it, the next state is
    the following row's observation, and done steps (followed by a reset state) and the last row are dropped.
    """
    import h5py

    with h5py.File(path, "r") as f:
        missing = [k for k in ("observations", "actions", "rewards", "terminals") if k not in f]
        if missing:
            raise ValueError(f"{path} is not a D4RL file: it lacks {missing}")
        obs = torch.as_tensor(f["observations"][:])
        act = torch.as_tensor(f["actions"][:])
        rew = torch.as_tensor(f["rewards"][:]).reshape(-1, 1)
        term = torch.as_tensor(f["terminals"][:]).bool().reshape(-1, 1)
        trunc = torch.as_tensor(f["timeouts"][:]).bool().reshape(-1, 1) if "timeouts" in f else torch.zeros_like(term)
        nxt = torch.as_tensor(f["next_observations"][:]) if "next_observations" in f else None
    n = obs.shape[0]
    keep = torch.ones(n, dtype=torch.bool)
    done = term | trunc
    if nxt is None:
        # The next state is the following row's observation, except after a done step (a reset state follows)
        # and at the very end: those next states are unknown and their rows are dropped.
        nxt = torch.cat([obs[1:], obs[-1:]])
        keep = ~done.squeeze(-1)
        keep[-1] = False
    td = TensorDict({OBS: obs, ACT: act, "episode": episode_ids(done),
                     "next": {"observation": nxt, "reward": rew, "terminated": term, "truncated": trunc, "done": done}},
                    batch_size=[n])
    return td[keep]


# ------------------------------------------------------------------------------------------------ canonical form
def canonicalize(td: TensorDictBase) -> TensorDict:
    """Select the canonical keys, cast floats to float32 and flags to bool ``[N, 1]``, fill ``truncated``/``done``
    when absent, and derive ``episode`` from ``done`` when absent."""
    keys = set(td.keys(include_nested=True, leaves_only=True))
    missing = [k for k in REQUIRED_KEYS if k not in keys]
    if missing:
        raise ValueError(f"transitions lack required keys {missing}; found {sorted(map(str, keys))}")
    n = td.shape[0] if td.batch_dims else 0
    out = TensorDict(batch_size=td.batch_size)
    for k in (OBS, ACT, NEXT_OBS):
        v = td.get(k)
        if not v.is_floating_point():
            raise ValueError(f"{k} must be floating point, got {v.dtype}")
        out.set(k, v.float())
    out.set(REWARD, td.get(REWARD).float().reshape(n, 1) if REWARD in keys else torch.full((n, 1), float("nan")))
    flags = {}
    for k in (TERMINATED, TRUNCATED):
        if k in keys:
            v = td.get(k)
            if v.dtype != torch.bool and not ((v == 0) | (v == 1)).all():
                raise ValueError(f"{k} must be boolean (or 0/1), got values outside {{0, 1}}")
            flags[k] = v.bool().reshape(n, 1)
        else:
            flags[k] = torch.zeros(n, 1, dtype=torch.bool)
    out.set(TERMINATED, flags[TERMINATED])
    out.set(TRUNCATED, flags[TRUNCATED])
    out.set(DONE, td.get(DONE).bool().reshape(n, 1) | flags[TERMINATED] if DONE in keys
            else flags[TERMINATED] | flags[TRUNCATED])
    if "episode" in keys:
        out.set("episode", td.get("episode").long().reshape(n))
    else:
        out.set("episode", episode_ids(out.get(DONE)))
    return out


def validate_transitions(td: TensorDictBase, task: str | None = None, obs_dim: int | None = None,
                         act_dim: int | None = None) -> TensorDictBase:
    """Check a canonical transition TensorDict and return it; raise ``ValueError`` naming the problem.

    Checks: required keys, a flat non-empty batch, dtypes (float32 observations, actions and next
    observations, bool ``terminated``/``truncated``/``done``), ``[N, d]`` shapes consistent across keys, sizes
    matching ``task`` (or ``obs_dim``/``act_dim``), no NaN/inf in observations, actions or next observations
    (the error says how many rows and which), and actions in ``[-1, 1]`` (the policy's range). A NaN reward is
    allowed (datasets without rewards).
    """
    keys = set(td.keys(include_nested=True, leaves_only=True))
    missing = [k for k in REQUIRED_KEYS if k not in keys]
    if missing:
        raise ValueError(f"transitions lack required keys {missing}")
    if td.batch_dims != 1:
        raise ValueError(f"transitions must have a flat batch [N], got {tuple(td.batch_size)}")
    if td.shape[0] == 0:
        raise ValueError("the dataset is empty")
    if task is not None:
        spec = get_task(task)
        obs_dim, act_dim = obs_dim or spec.obs_dim, act_dim or spec.act_dim
    o, a, o2 = td.get(OBS), td.get(ACT), td.get(NEXT_OBS)
    for name, v in ((OBS, o), (ACT, a), (NEXT_OBS, o2)):
        if v.dim() != 2:
            raise ValueError(f"{name} must be [N, D], got {tuple(v.shape)}")
        if not v.is_floating_point():
            raise ValueError(f"{name} must be floating point, got {v.dtype}")
        if v.dtype != torch.float32:
            raise ValueError(f"{name} is {v.dtype}, but float32 is expected: convert it with .float() "
                             f"(load_transitions does)")
    for name in (TERMINATED, TRUNCATED, DONE):
        if name in keys and td.get(name).dtype != torch.bool:
            raise ValueError(f"{name} is {td.get(name).dtype}, but bool is expected: convert it with .bool() "
                             f"(load_transitions does)")
    if o.shape != o2.shape:
        raise ValueError(f"observation {tuple(o.shape)} and next observation {tuple(o2.shape)} differ in shape")
    where = f" for {task}" if task else ""
    if obs_dim is not None and o.shape[-1] != obs_dim:
        raise ValueError(f"observation dim is {o.shape[-1]}, but the env{where} has {obs_dim}")
    if act_dim is not None and a.shape[-1] != act_dim:
        raise ValueError(f"action dim is {a.shape[-1]}, but the env{where} has {act_dim}")
    for name, v in ((OBS, o), (ACT, a), (NEXT_OBS, o2)):
        bad = ~torch.isfinite(v).all(-1)
        if bad.any():
            rows = bad.nonzero().squeeze(-1)
            raise ValueError(f"{int(bad.sum())} rows of {name} hold NaN/inf (first rows: {rows[:10].tolist()})")
    lo, hi = float(a.min()), float(a.max())
    if lo < -1 - ACTION_TOLERANCE or hi > 1 + ACTION_TOLERANCE:
        raise ValueError(f"actions lie in [{lo:.4g}, {hi:.4g}], but the policy's actions lie in [-1, 1] "
                         f"(the envs rescale actions to [-1, 1]): rescale the data's actions from the env's "
                         f"action bounds to [-1, 1]")
    return td
