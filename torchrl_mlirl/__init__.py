"""torchrl_mlirl: composable TorchRL components for offline inverse RL by maximum likelihood (Offline ML-IRL).

- ``torchrl_mlirl.modules``: ``GaussianEnsemble`` (dynamics ensemble), reward model, SAC actor/critics.
- ``torchrl_mlirl.envs``: ``EnsembleModelEnv``, ``LearnedReward``, ``UncertaintyPenalty``, termination functions.
- ``torchrl_mlirl.objectives``: ``MLIRLRewardLoss``.
- ``torchrl_mlirl.trainers``: ``MLIRLTrainer`` and the online SAC used to build datasets.
- ``torchrl_mlirl.data``: loaders (local, D4RL, Minari), validation, ``ExpertDemos``, the D4RL-style builder.
"""

__version__ = "0.1.0"
