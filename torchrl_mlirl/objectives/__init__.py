"""Loss modules: the ML-IRL reward loss (and baseline objectives that TorchRL lacks)."""

from .iqlearn import IQLearnLoss
from .mlirl import MLIRLRewardLoss

__all__ = ["IQLearnLoss", "MLIRLRewardLoss"]
