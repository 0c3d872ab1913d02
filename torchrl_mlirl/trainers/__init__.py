"""Training loops: Offline ML-IRL, and the online SAC used to build datasets."""

from .mlirl import MLIRLTrainer
from .sac import OnlineSACConfig, OnlineSACTrainer

__all__ = ["MLIRLTrainer", "OnlineSACConfig", "OnlineSACTrainer"]
