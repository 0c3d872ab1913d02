"""Training loops: Offline ML-IRL, behaviour cloning, and the online SAC used to build datasets."""

from .bc import BCConfig, BCTrainer
from .mlirl import MLIRLTrainer
from .sac import OnlineSACConfig, OnlineSACTrainer

__all__ = ["BCConfig", "BCTrainer", "MLIRLTrainer", "OnlineSACConfig", "OnlineSACTrainer"]
