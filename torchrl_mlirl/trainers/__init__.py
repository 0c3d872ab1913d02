"""Training loops: Offline ML-IRL, the offline imitation baselines (BC, IQ-Learn, ValueDICE), and the online SAC
used to build datasets."""

from .bc import BCConfig, BCTrainer
from .mlirl import MLIRLTrainer
from .offline import OfflineConfig, OfflinePolicyTrainer
from .offline_il import OfflineILConfig, OfflineILTrainer
from .sac import OnlineSACConfig, OnlineSACTrainer

__all__ = ["BCConfig", "BCTrainer", "MLIRLTrainer", "OfflineConfig", "OfflineILConfig", "OfflineILTrainer", "OfflinePolicyTrainer",
           "OnlineSACConfig", "OnlineSACTrainer"]
