"""The device a run trains on (``MLIRLConfig.device``, ``BCConfig.device``, ``OfflineILConfig.device``).

Everything a run builds lives on it: the world model (its fit and its rollouts), the model envs and their
transforms, the collector, both replay buffers' storages, SAC, the reward net and its loss, the baselines' networks
and data. Real-env evaluation stays on the CPU: the evaluated policy is copied there (:func:`cpu_policy`).
Checkpoints are read onto the CPU and their tensors copied onto the run's device, so a run saved on one device
resumes on another (:func:`restore_generator` for the model envs' random streams, which differ by device).

Example:
    >>> from torchrl_mlirl.device import resolve_device
    >>> resolve_device("cpu")
    device(type='cpu')
    >>> resolve_device("tpu")
    Traceback (most recent call last):
    ...
    ValueError: device 'tpu' is not a torch device (cpu, cuda, cuda:1, mps, ...)
"""

from __future__ import annotations

import copy
import warnings

import torch


def resolve_device(name: str | torch.device) -> torch.device:
    """``name`` as a ``torch.device`` with an explicit index for CUDA (``"cuda"`` → ``cuda:<current>``, so that it
    compares equal to the device parameters report). Raises ``ValueError`` for an unknown device or one this
    machine does not have."""
    try:
        dev = torch.device(name)
    except RuntimeError:
        raise ValueError(f"device {name!r} is not a torch device (cpu, cuda, cuda:1, mps, ...)") from None
    if dev.type == "cuda":
        if not torch.cuda.is_available():
            raise ValueError(f"device {name!r}: this machine has no CUDA GPU (or torch is a CPU build: "
                             f"{torch.__version__}); use device=cpu")
        index = torch.cuda.current_device() if dev.index is None else dev.index
        if index >= torch.cuda.device_count():
            raise ValueError(f"device {name!r}: only {torch.cuda.device_count()} CUDA device(s) here")
        return torch.device("cuda", index)
    if dev.type == "mps" and not torch.backends.mps.is_available():
        raise ValueError(f"device {name!r}: MPS is not available on this machine")
    return dev


def module_device(module: torch.nn.Module) -> torch.device:
    """The device of ``module``'s first parameter or buffer (CPU for a module without either)."""
    for t in (*module.parameters(), *module.buffers()):
        return t.device
    return torch.device("cpu")


def cpu_policy(policy: torch.nn.Module) -> torch.nn.Module:
    """``policy`` itself when it is on the CPU, else a CPU copy of it (for real-env episodes, whose
    observations are CPU tensors)."""
    if module_device(policy).type == "cpu":
        return policy
    return copy.deepcopy(policy).to("cpu")


def restore_generator(generator: torch.Generator, state: torch.Tensor, seed: int) -> None:
    """Set ``generator`` to a saved ``state``; a state saved on another kind of device (a CUDA generator's state
    does not fit a CPU one, nor the reverse) reseeds it with ``seed`` instead, with a warning: the resumed run then
    draws other model noise than an uninterrupted one would (it would on another device anyway)."""
    try:
        generator.set_state(state.cpu())
    except RuntimeError:
        warnings.warn(f"a random-generator state saved on another device does not fit this {generator.device} "
                      f"generator: reseeded with {seed} (the run continues, but not bit for bit as it would have)",
                      stacklevel=2)
        generator.manual_seed(seed)
