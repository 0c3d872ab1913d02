"""Datasets (load, validate, build) and expert demonstrations."""

from .build import DATASET_TYPES, BuildConfig, build_task, collect_transitions, default_cache_dir
from .datasets import canonicalize, load_d4rl_hdf5, load_transitions, validate_transitions
from .demos import ExpertDemos
from .experts import NpzExpertActor, load_expert

__all__ = [
           "DATASET_TYPES",
           "BuildConfig",
           "ExpertDemos",
           "NpzExpertActor",
           "build_task",
           "canonicalize",
           "collect_transitions",
           "default_cache_dir",
           "load_d4rl_hdf5",
           "load_expert",
           "load_transitions",
           "validate_transitions",
]
