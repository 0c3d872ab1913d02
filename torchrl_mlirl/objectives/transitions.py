"""Reading a sub-TensorDict of transitions (``expert``, ``policy``) with a clear error, shared by the losses."""

from __future__ import annotations

from tensordict import TensorDictBase
from tensordict.utils import NestedKey


def transition_side(td: TensorDictBase, key: NestedKey, needed: list, loss_name: str,
                    required: bool = True) -> TensorDictBase | None:
    """``td[key]`` after checking it holds ``needed``; ``None`` if absent and not ``required``."""
    side = td.get(key, None)
    if side is None:
        if required:
            raise KeyError(f"{loss_name} needs a {key!r} sub-TensorDict")
        return None
    missing = [n for n in needed if n not in side.keys(include_nested=True)]
    if missing:
        raise KeyError(f"{key} batch lacks {missing}")
    return side
