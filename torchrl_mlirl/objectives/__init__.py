"""Loss modules: the ML-IRL reward loss (and baseline objectives that TorchRL lacks)."""

from .mlirl import MLIRLRewardLoss

__all__ = ["MLIRLRewardLoss"]
