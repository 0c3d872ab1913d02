import os

import numpy as np
import pytest
import torch

SHARED_EXPERTS = os.environ.get(
    "TORCHRL_MLIRL_EXPERTS", os.path.join(os.path.dirname(__file__), "..", "..", "shared", "experts")
)


@pytest.fixture(scope="session")
def hopper_random():
    """6000 Hopper-v5 transitions of a uniform-random policy (TED layout, true reward included)."""
    from torchrl_mlirl.data.build import collect_transitions

    rng = np.random.default_rng(0)
    td, _ = collect_transitions("Hopper-v5", lambda o: rng.uniform(-1, 1, 3), 6000, seed=5, desc="test data")
    return td


@pytest.fixture(scope="session")
def experts_dir():
    if not os.path.isdir(SHARED_EXPERTS):
        pytest.skip(f"expert actors not found at {SHARED_EXPERTS} (set TORCHRL_MLIRL_EXPERTS)")
    return SHARED_EXPERTS


@pytest.fixture()
def seeded():
    torch.manual_seed(0)
    np.random.seed(0)
