"""Atomic, ``weights_only``-safe checkpoint files.

Everything written here is a nested dict of tensors, numbers, strings, lists and ``None``, so it loads with
``torch.load(path, weights_only=True)``. Writes go to a temporary file in the same folder that is then renamed,
so an interruption never leaves a half-written checkpoint.

Example:
    >>> import tempfile, os, torch
    >>> from torchrl_mlirl.checkpoint import atomic_save, safe_load
    >>> p = os.path.join(tempfile.mkdtemp(), "ck.pt")
    >>> atomic_save({"w": torch.ones(2), "step": 3}, p)
    >>> safe_load(p)["step"]
    3
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import pickle
import random
import re
import subprocess
import tempfile
import time
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import torch


def atomic_save(obj: Any, path: str | os.PathLike) -> None:
    """``torch.save`` to ``path`` through a temporary file and an atomic rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name + ".", suffix=".tmp")
    os.close(fd)
    try:
        torch.save(obj, tmp)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


@contextlib.contextmanager
def file_lock(path: str | os.PathLike):
    """Hold an exclusive lock on ``path`` (created if missing) for the ``with`` block; another process asking
    for it waits until it is released (also when the holder dies: the OS drops the lock with the process).

    Seeds run side by side that share one world-model fit take it around the fit, so the first one fits and
    the others wait and then reuse its file instead of fitting the same model again into the same checkpoint.

    >>> import tempfile, os
    >>> with file_lock(os.path.join(tempfile.mkdtemp(), "fit.lock")):
    ...     pass
    """
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def atomic_write_text(text: str, path: str | os.PathLike) -> None:
    """Write a text file atomically (JSON results, manifests, Markdown tables)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name + ".", suffix=".tmp")
    with os.fdopen(fd, "w") as f:
        f.write(text)
    os.replace(tmp, path)


def atomic_write_json(obj: Any, path: str | os.PathLike) -> None:
    atomic_write_text(json.dumps(obj, indent=2, sort_keys=False) + "\n", path)


#: The temporary files of :func:`atomic_save` and :func:`atomic_write_text`: ``<name>.<8 random chars>.tmp``
#: (``tempfile.mkstemp`` with prefix ``<name>.`` and suffix ``.tmp``).
_TMP_NAME = re.compile(r"(?P<target>.+)\.[a-z0-9_]{8}\.tmp")


def remove_stale_tmp(folder: str | os.PathLike, min_age_s: float = 0.0) -> list[Path]:
    """Delete the temporaries that interrupted :func:`atomic_save`/:func:`atomic_write_text` calls left in
    ``folder`` (a ``kill -9`` mid-write leaves ``<name>.<random>.tmp``); returns the paths removed.

    Only files named as those functions name them are touched, and only those not modified for ``min_age_s``
    seconds: in a folder that other processes write to (a shared world-model cache), a young temporary may be
    another run's write in progress.

    Example:
        >>> d = Path(tempfile.mkdtemp())
        >>> for name in ("ck.pt.a1b2c3d4.tmp", "notes.tmp", "ck.pt"):
        ...     _ = (d / name).write_text("x")
        >>> [p.name for p in remove_stale_tmp(d)], sorted(p.name for p in d.iterdir())
        (['ck.pt.a1b2c3d4.tmp'], ['ck.pt', 'notes.tmp'])
    """
    folder = Path(folder)
    if not folder.is_dir():
        return []
    removed, now = [], time.time()
    for p in sorted(folder.iterdir()):
        if not _TMP_NAME.fullmatch(p.name) or p.is_symlink() or not p.is_file():
            continue
        try:
            if now - p.stat().st_mtime >= min_age_s:
                p.unlink()
                removed.append(p)
        except FileNotFoundError:  # its writer renamed or removed it meanwhile
            pass
    return removed


#: Config fields that do not change a run's result (but for floating-point rounding): logging, threads,
#: checkpoint cadence, compilation, the device.
NOT_RESULT_FIELDS = frozenset({"logger", "num_threads", "checkpoint_every", "sac_compile", "device"})
#: Config fields a resumed run may change: its length and evaluation schedule, and :data:`NOT_RESULT_FIELDS`.
RESUMABLE_CHANGES = NOT_RESULT_FIELDS | {"num_iters", "num_steps", "eval_every", "eval_last",
                                           "eval_episodes", "model_eval_rollouts"}


def config_diff(saved: dict, current: dict, aside=frozenset(), defaults: dict | None = None,
                now: str = "now") -> list[str]:
    """The fields in which a recorded config ``saved`` differs from ``current``, one ``"field: a there, b now"``
    each (``now`` names the second side), compared as JSON (tuples equal lists), the fields in ``aside`` left out.
    A field ``saved`` lacks (added to the config after it was written) counts as its value in ``defaults``, the
    config class's defaults, which keep the behaviour of before; without ``defaults`` it is left out.

    >>> config_diff({"lr": 1e-3, "num_cells": [64]}, {"lr": 3e-4, "num_cells": (64,), "seed": 1}, aside={"seed"})
    ['lr: 0.001 there, 0.0003 now']
    >>> config_diff({}, {"lr_schedule": "cosine"}, defaults={"lr_schedule": "constant"})
    ["lr_schedule: 'constant' there, 'cosine' now"]
    """
    saved, current = json.loads(json.dumps(saved)), json.loads(json.dumps(current))
    if defaults is not None:
        saved = {**{k: v for k, v in json.loads(json.dumps(defaults)).items() if k not in saved}, **saved}
    return [f"{k}: {saved.get(k)!r} there, {current.get(k)!r} {now}" for k in sorted(saved.keys() | current.keys())
            if k not in aside and (k in saved or defaults is not None) and saved.get(k) != current.get(k)]


def check_resume_config(saved: dict | None, current: dict, path: str | os.PathLike,
                        defaults: dict | None = None) -> None:
    """Refuse to resume the checkpoint at ``path``, written under config ``saved``, with other settings.

    A run resumed with, say, another penalty or learning rate would mix two configurations under the summary of
    the second; only the fields in :data:`RESUMABLE_CHANGES` may differ. ``saved=None`` (a checkpoint that stores
    no config) passes. A field that ``saved`` lacks (added to the config after the checkpoint was written)
    counts as its value in ``defaults``, the config class's defaults, which keep the behaviour of before.

    Example:
        >>> check_resume_config({"lr": 1e-3, "num_iters": 100}, {"lr": 1e-3, "num_iters": 300}, "ck.pt")
        >>> check_resume_config({"lr": 1e-3}, {"lr": 3e-4}, "ck.pt")
        Traceback (most recent call last):
        ...
        ValueError: ck.pt was written with other settings (lr: 0.001 there, 0.0003 now); resume with the same \
settings (only the run length and the evaluation, logging and checkpoint cadence may change) or start over in \
another workdir (train_mlirl.py: --no-resume)
        >>> check_resume_config({"lr": 1e-3}, {"lr": 1e-3, "new_field": 0}, "ck.pt", defaults={"new_field": 0})
        >>> check_resume_config({"lr_schedule": "cosine", "num_iters": 100}, {"lr_schedule": "cosine", "num_iters": 300},
        ...                     "ck.pt")  # doctest: +ELLIPSIS
        Traceback (most recent call last):
        ...
        ValueError: ck.pt was written with other settings (num_iters: 100 there, 300 now); ...
    """
    if saved is None:
        return
    # under an annealed learning rate (lr_schedule, reward_lr_schedule) the budget shapes every update, not only the
    # run's length
    annealed = any(cfg.get(k, "constant") != "constant" for cfg in (saved, current)
                   for k in ("lr_schedule", "reward_lr_schedule"))
    diff = config_diff(saved, current, RESUMABLE_CHANGES - {"num_iters"} if annealed else RESUMABLE_CHANGES,
                       defaults or {})
    if diff:
        may = ("the evaluation, logging and checkpoint cadence may change; the run length may not, as it sets the "
               "learning-rate schedule's curve" if annealed
               else "the run length and the evaluation, logging and checkpoint cadence may change")
        raise ValueError(f"{path} was written with other settings ({'; '.join(diff)}); resume with the same "
                         f"settings (only {may}) or start over in another workdir (train_mlirl.py: --no-resume)")


def safe_load(path: str | os.PathLike) -> Any:
    """``torch.load(path, weights_only=True)`` on CPU.

    A damaged file (empty, truncated, corrupted: an interrupted copy, a full disk) raises a ``ValueError``
    that names it and says what to do. An intact file that holds pickled code is refused by
    ``weights_only=True`` with torch's own ``pickle.UnpicklingError``, unchanged; a missing file raises
    ``FileNotFoundError``.
    """
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except (RuntimeError, EOFError, OSError, pickle.UnpicklingError, ValueError, KeyError, IndexError) as e:
        if not _is_damaged(path, e):
            raise
        size = os.path.getsize(path)
        reason = str(e).split(". ")[0] or "unexpected end of file"
        raise ValueError(
            f"{path} is damaged or truncated ({size} bytes{': empty' if not size else ''}; "
            f"{type(e).__name__}: {reason}), so it cannot be loaded (an interrupted copy, a full disk?). "
            "Start the run over (train_mlirl.py --no-resume) or delete the file: a world-model fit state "
            "(*.fit.pt) or a cached world model is then fitted again"
        ) from e


def _is_damaged(path: str | os.PathLike, err: BaseException) -> bool:
    """Whether ``torch.load`` failed with ``err`` because the file at ``path`` is broken (not refused, not
    absent)."""
    if isinstance(err, (FileNotFoundError, IsADirectoryError, NotADirectoryError, PermissionError)):
        return False
    if not os.path.isfile(path):
        return False
    if isinstance(err, (EOFError, OSError)):
        return True
    if isinstance(err, RuntimeError) and "PytorchStreamReader" in str(err):  # torch's zip reader
        return True
    with open(path, "rb") as f:
        head = f.read(4)
    if not head:
        return True
    if not b"PK\x03\x04".startswith(head):  # not torch's zip format (a legacy file): keep torch's error
        return False
    try:  # torch's zip format: pickled code is refused in an intact archive, damage breaks the archive
        with zipfile.ZipFile(path) as z:
            return z.testzip() is not None
    except Exception:  # noqa: BLE001 - whatever stops zipfile from reading the archive, it is broken
        return True


def rng_state() -> dict:
    """The torch (CPU, and CUDA once it is in use), numpy and python RNG states as ``weights_only``-safe
    values."""
    return {
        "torch": torch.get_rng_state(),
        **({"cuda": torch.cuda.get_rng_state_all()} if torch.cuda.is_available() and torch.cuda.is_initialized()
           else {}),
        "numpy": torch.from_numpy(np.frombuffer(_np_state_bytes(), dtype=np.uint8).copy()),
        "python": torch.tensor(random.getstate()[1], dtype=torch.int64),
        "python_version": random.getstate()[0],
        "python_gauss": random.getstate()[2],
    }


def seed_everything(seed: int) -> None:
    """Seed torch, numpy and python's ``random`` with ``seed``.

    Called before any module is built (the world-model ensemble, the networks of a trainer), so that the same
    seed gives the same initial weights, fit and run on the same machine.

    Example:
        >>> seed_everything(3); a = torch.rand(2)
        >>> seed_everything(3); bool((torch.rand(2) == a).all())
        True
    """
    torch.manual_seed(seed)
    np.random.seed(seed % 2**32)
    random.seed(seed)


def set_rng_state(state: dict) -> None:
    """Restore :func:`rng_state`'s states (the CUDA ones where this machine has as many GPUs: a run resumed on
    another device draws from its own generators)."""
    torch.set_rng_state(state["torch"].cpu())
    cuda = state.get("cuda")
    if cuda is not None and torch.cuda.is_available() and len(cuda) == torch.cuda.device_count():
        torch.cuda.set_rng_state_all([s.cpu() for s in cuda])
    _np_set_state_bytes(state["numpy"].numpy().tobytes())
    random.setstate((state["python_version"], tuple(state["python"].tolist()), state["python_gauss"]))


def _np_state_bytes() -> bytes:
    name, keys, pos, has_gauss, cached = np.random.get_state()
    header = np.array([pos, has_gauss], dtype=np.int64).tobytes() + np.array([cached], dtype=np.float64).tobytes()
    return header + keys.astype(np.uint32).tobytes()


def _np_set_state_bytes(b: bytes) -> None:
    pos, has_gauss = np.frombuffer(b[:16], dtype=np.int64)
    cached = np.frombuffer(b[16:24], dtype=np.float64)[0]
    keys = np.frombuffer(b[24:], dtype=np.uint32)
    np.random.set_state(("MT19937", keys, int(pos), int(has_gauss), float(cached)))


# ------------------------------------------------------------------------------------- provenance
def git_commit() -> str | None:
    """The HEAD commit of the repository this package lives in (``None`` outside a git checkout)."""
    try:
        return subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, check=True,
                              cwd=Path(__file__).resolve().parent).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return None


def recorded_commits(workdir: str | Path) -> list[str]:
    """The commits a run was started or resumed on (``workdir/git_commits.json``), oldest first."""
    path = Path(workdir) / "git_commits.json"
    return json.loads(path.read_text()) if path.exists() else []


def record_commit(workdir: str | Path) -> None:
    """Append HEAD to ``workdir/git_commits.json`` when a run starts or resumes on a commit not yet listed last."""
    commits, head = recorded_commits(workdir), git_commit()
    if head and (not commits or commits[-1] != head):
        Path(workdir).mkdir(parents=True, exist_ok=True)
        atomic_write_json([*commits, head], Path(workdir) / "git_commits.json")
