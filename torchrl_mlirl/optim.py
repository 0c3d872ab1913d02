"""The Adam every trainer here uses (the fused kernel, one pass over all parameters) and the learning-rate schedules
of the SAC optimiser (:func:`lr_factor`).

On CPU, ``torch.optim.Adam``'s default is the per-tensor Python loop (``foreach`` is chosen only on accelerators);
``fused=True`` runs one kernel instead. Same update rule; measured in ``benchmarks/throughput/THROUGHPUT.md`` (SAC update and
ensemble fit step). Falls back to the default implementation where the fused kernel does not exist (e.g. float64
parameters on an old build).

Example:
    >>> import torch
    >>> from torchrl_mlirl.optim import adam
    >>> w = torch.nn.Parameter(torch.ones(3))
    >>> opt = adam([w], lr=0.1)
    >>> (w ** 2).sum().backward(); opt.step()
    >>> w.detach()
    tensor([0.9000, 0.9000, 0.9000])
"""

from __future__ import annotations

import math
from collections.abc import Iterable

import torch

LR_SCHEDULES = ("constant", "cosine")


def adam(params: Iterable, lr: float, weight_decay: float = 0.0, fused: bool = True) -> torch.optim.Adam:
    """``torch.optim.Adam(params, lr, weight_decay=..., fused=True)``, or the default kernel if fused is unsupported.

    ``params`` may be tensors or param-group dicts (each group may set its own ``weight_decay``).
    """
    params = list(params)
    if fused:
        try:
            return torch.optim.Adam(params, lr=lr, weight_decay=weight_decay, fused=True)
        except RuntimeError:
            pass
    return torch.optim.Adam(params, lr=lr, weight_decay=weight_decay)


def lr_factor(schedule: str, iteration: int, num_iters: int, final_fraction: float = 0.0,
              field: str = "lr_schedule") -> float:
    """The factor on the base learning rate at ``iteration`` (0-based) of a budget of ``num_iters`` iterations.

    ``"constant"``: 1. ``"cosine"``: a half cosine from 1 at iteration 0 to ``final_fraction`` at ``num_iters``
    (the last iteration, ``num_iters - 1``, runs slightly above it). A function of the iteration count alone, so a
    resumed run continues on the same curve without a scheduler state. ``field``: the config field an unknown
    schedule's error names.

    Example:
        >>> from torchrl_mlirl.optim import lr_factor
        >>> [round(lr_factor("cosine", i, 4), 3) for i in range(4)]
        [1.0, 0.854, 0.5, 0.146]
        >>> lr_factor("constant", 3, 4)
        1.0
    """
    if schedule not in LR_SCHEDULES:
        raise ValueError(f"unknown {field} {schedule!r}; choose from {LR_SCHEDULES}")
    if not 0.0 <= final_fraction <= 1.0:
        raise ValueError(f"lr_final_fraction must be in [0, 1], got {final_fraction!r}")
    if schedule == "constant":
        return 1.0
    progress = min(max(iteration, 0), num_iters) / max(num_iters, 1)
    return final_fraction + (1.0 - final_fraction) * 0.5 * (1.0 + math.cos(math.pi * progress))
