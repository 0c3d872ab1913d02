"""TorchRL loggers with a fixed experiment name, so that a resumed run appends to the same files.

Example:
    >>> import tempfile
    >>> from torchrl_mlirl.loggers import make_logger
    >>> logger = make_logger("csv", tempfile.mkdtemp(), "run")
    >>> logger.log_scalar("x", 1.0, step=0)
    >>> log_metrics(logger, {"loss": 0.5, "eval_return": None, "nan": float("nan")}, step=1)  # logs "loss" only
"""

from __future__ import annotations

import math

from torchrl.record.loggers import Logger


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
