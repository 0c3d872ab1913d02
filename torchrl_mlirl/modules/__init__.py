"""Networks: the dynamics ensemble, the learned reward and the SAC actor/critics."""

from .actor_critic import make_qvalue, make_sac_actor
from .ensemble import BatchedLinear, FitConfig, FitReport, GaussianEnsemble
from .reward import RewardMLP, make_reward_model

__all__ = ["BatchedLinear", "FitConfig", "FitReport", "GaussianEnsemble", "RewardMLP", "make_qvalue",
           "make_reward_model", "make_sac_actor"]
