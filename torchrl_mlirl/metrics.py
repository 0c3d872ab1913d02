"""Scores and reward-recovery metrics (evaluation only: these read the true reward).

Example:
    >>> import torch
    >>> from torchrl_mlirl.metrics import pearson, spearman
    >>> x = torch.arange(10.0)
    >>> round(pearson(x, 2 * x + 1), 4), round(spearman(x, x ** 3), 4)
    (1.0, 1.0)
"""

from __future__ import annotations

import math

import torch


def pearson(x: torch.Tensor, y: torch.Tensor) -> float:
    """Pearson correlation of two flat samples (``nan`` if either is constant)."""
    x, y = x.detach().reshape(-1).double().cpu(), y.detach().reshape(-1).double().cpu()
    x, y = x - x.mean(), y - y.mean()
    denom = x.norm() * y.norm()
    return float((x @ y) / denom) if denom > 0 else float("nan")


def _ranks(x: torch.Tensor) -> torch.Tensor:
    """Average ranks (ties share the mean rank)."""
    x = x.detach().reshape(-1).cpu()
    order = torch.argsort(x)
    ranks = torch.empty_like(x, dtype=torch.float64)
    ranks[order] = torch.arange(len(x), dtype=torch.float64)
    uniq, inv = torch.unique(x, return_inverse=True)
    if len(uniq) < len(x):
        sums = torch.zeros(len(uniq), dtype=torch.float64).index_add_(0, inv, ranks)
        counts = torch.zeros(len(uniq), dtype=torch.float64).index_add_(0, inv, torch.ones_like(ranks))
        ranks = (sums / counts)[inv]
    return ranks


def spearman(x: torch.Tensor, y: torch.Tensor) -> float:
    """Spearman rank correlation."""
    return pearson(_ranks(x), _ranks(y))


def percent_of(value: float, reference: float | None) -> float | None:
    """``100 · value / reference``; ``None`` when the reference is missing, zero or not finite (e.g. the return of
    reward-free demos, NaN).

    Example:
        >>> percent_of(50.0, 200.0), percent_of(50.0, float("nan")), percent_of(50.0, 0.0)
        (25.0, None, None)
    """
    if reference is None or not math.isfinite(reference) or reference == 0:
        return None
    return 100.0 * value / reference
