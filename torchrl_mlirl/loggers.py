"""TorchRL loggers with a fixed experiment name, so that a resumed run appends to the same files.

A run killed after logging a step but before its next checkpoint logs that step again when it resumes;
:func:`rewind_logger` drops what was logged after the checkpoint first, so that each step is in the logs once.

Example:
    >>> import tempfile
    >>> from torchrl_mlirl.loggers import make_logger
    >>> logger = make_logger("csv", tempfile.mkdtemp(), "run")
    >>> logger.log_scalar("x", 1.0, step=0)
    >>> log_metrics(logger, {"loss": 0.5, "eval_return": None, "nan": float("nan")}, step=1)  # logs "loss" only
    >>> logger = make_logger("csv", logger.log_dir, "run")  # a resume from a checkpoint taken at step 0
    >>> rewind_logger(logger, step=0)
    >>> sorted(p.name for p in (Path(logger.experiment.log_dir) / "scalars").iterdir())
    ['loss.csv', 'x.csv']
    >>> (Path(logger.experiment.log_dir) / "scalars" / "loss.csv").read_text()
    ''
"""

from __future__ import annotations

import math
from pathlib import Path

from torchrl.record.loggers import Logger

from .checkpoint import atomic_write_text


def make_logger(kind: str | None, log_dir: str, exp_name: str) -> Logger | None:
    """``kind`` is ``"csv"`` (default everywhere), ``"tensorboard"``, ``"wandb"`` or ``None``/``""`` (off)."""
    if not kind:
        return None
    if kind == "csv":
        from torchrl.record.loggers.csv import CSVLogger

        return CSVLogger(exp_name=exp_name, log_dir=log_dir)
    if kind == "tensorboard":
        from torchrl.record.loggers.tensorboard import TensorboardLogger

        return TensorboardLogger(exp_name=exp_name, log_dir=log_dir)
    if kind == "wandb":
        from torchrl.record.loggers.wandb import WandbLogger

        return WandbLogger(exp_name=exp_name, save_dir=log_dir, id=exp_name, resume="allow")
    raise ValueError(f"unknown logger {kind!r}: use 'csv', 'tensorboard', 'wandb' or ''")


def log_metrics(logger: Logger | None, metrics: dict[str, float | None], step: int) -> None:
    """Log each finite number of ``metrics`` at ``step`` (``None`` and NaN/inf values, e.g. an undefined
    correlation, are skipped); nothing when ``logger`` is ``None``. Every trainer logs through this."""
    if logger is None:
        return
    for k, v in metrics.items():
        if v is not None and math.isfinite(v):
            logger.log_scalar(k, float(v), step=step)


def rewind_logger(logger: Logger | None, step: int) -> None:
    """Forget what ``logger`` holds from after ``step``, the step of the checkpoint a run resumes from.

    CSV: each ``scalars/*.csv`` keeps its rows up to ``step`` (a row a kill cut short is dropped too; files are
    rewritten atomically). TensorBoard: the writer is reopened with ``purge_step=step + 1``, which hides the
    later events. W&B keeps them (it has no rewind for a resumed run id): the resumed run's rows for those steps
    are the ones that count. Call it right after loading the checkpoint, before anything is logged.
    """
    if logger is None:
        return
    from torchrl.record.loggers.csv import CSVLogger
    from torchrl.record.loggers.tensorboard import TensorboardLogger

    if isinstance(logger, CSVLogger):
        files = getattr(logger.experiment, "files", {})
        for fd in files.values():  # append handles would keep writing to the files replaced below
            fd.close()
        files.clear()
        for path in (Path(logger.experiment.log_dir) / "scalars").glob("*.csv"):
            lines = path.read_text().splitlines(keepends=True)
            kept = [ln for ln in lines if (s := _row_step(ln)) is not None and s <= step]
            if kept != lines:
                atomic_write_text("".join(kept), path)
    elif isinstance(logger, TensorboardLogger):
        from torch.utils.tensorboard import SummaryWriter

        log_dir = logger.experiment.log_dir
        logger.experiment.close()
        logger.experiment = SummaryWriter(log_dir=log_dir, purge_step=step + 1)


def _row_step(line: str) -> int | None:
    """The step of a CSV row ``"<step>,<value>\\n"``; ``None`` for a row a kill cut short (a row is written in
    one call, newline last, so one that ends in a newline is whole)."""
    if not line.endswith("\n"):
        return None
    try:
        return int(line.partition(",")[0])
    except ValueError:
        return None
