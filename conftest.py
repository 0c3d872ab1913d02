"""Shared by the tests and the docstring examples (``pytest --doctest-modules torchrl_mlirl``)."""

import torch

# The test tensors are small: a second thread gains nothing, and oversubscribed threads on a shared 2-core
# machine run several times slower.
torch.set_num_threads(1)
