"""The model-based env, its reward transforms, termination functions, rollouts without resets and the real env."""

from .learned_reward import LearnedReward
from .model_env import TERMINATION_RULES, EnsembleModelEnv
from .penalty import PENALTY_KINDS, UncertaintyPenalty, compute_uncertainty, pair_uncertainty
from .real_env import make_real_env
from .rollout import rollout_until_done
from .termination import get_termination_fn

__all__ = [
           "PENALTY_KINDS",
           "TERMINATION_RULES",
           "EnsembleModelEnv",
           "LearnedReward",
           "UncertaintyPenalty",
           "compute_uncertainty",
           "get_termination_fn",
           "pair_uncertainty",
           "make_real_env",
           "rollout_until_done",
]
