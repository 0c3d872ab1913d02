"""Loss modules: the ML-IRL reward loss (and baseline objectives that TorchRL lacks)."""

from .iqlearn import IQLearnLoss
from .mlirl import MLIRLRewardLoss
from .valuedice import ValueDICELoss

__all__ = ["IQLearnLoss", "MLIRLRewardLoss", "ValueDICELoss"]
