"""Loss modules: the ML-IRL and CLARE reward losses, SAC with a behaviour-cloning term (and baseline objectives that
TorchRL lacks)."""

from .clare import CLARERewardLoss, clare_weights
from .iqlearn import IQLearnLoss
from .mlirl import MLIRLRewardLoss
from .sac_bc import SACBCLoss
from .valuedice import ValueDICELoss

__all__ = ["CLARERewardLoss", "IQLearnLoss", "MLIRLRewardLoss", "SACBCLoss", "ValueDICELoss", "clare_weights"]
