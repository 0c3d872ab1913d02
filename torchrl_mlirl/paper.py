"""The published figures this project's results are read against: Zeng et al., "When Demonstrations Meet
Generative World Models: A Maximum Likelihood Framework for Offline Inverse Reinforcement Learning",
% of the paper's expert return, D4RL v2 MuJoCo, as the project's issues quote them (16: ML-IRL; 17: BC, ValueDICE,
1 demo; 21: CLARE). The paper's BC and ValueDICE train on the expert demos only and score the same on every dataset
type: its ValueDICE figures are this project's ``valuedice_demos`` (``valuedice`` here also reads the dataset). Our % is of the demonstrator of each run's own demos, on our rebuilt D4RL-style datasets: comparable in kind,
not in digits.

Example:
    >>> from torchrl_mlirl.paper import paper_percent
    >>> paper_percent("hopper", "medium-expert", "mlirl", 5), paper_percent("walker2d", "medium", "bc", 5)
    (95.0, 43.0)
    >>> paper_percent("hopper", "medium", "mlirl", 5), paper_percent("halfcheetah", "medium-replay", "mlirl", 5)
    (70.0, 76.0)
    >>> paper_percent("hopper", "medium", "oracle", 5) is None   # not in the paper
    True
"""

from __future__ import annotations

_TASKS = ("hopper", "halfcheetah", "walker2d")
_DATASETS = ("medium", "medium-replay", "medium-expert")


def _table() -> dict[tuple[str, str, str, int], float]:
    out: dict[tuple[str, str, str, int], float] = {}
    # ML-IRL, 5 demos, per dataset type (medium, medium-replay, medium-expert)
    for task, mlirl, mlirl_1, bc, bc_1, vdice in zip(_TASKS, ((70, 87, 95), (63, 76, 92), (74, 74, 78)),
                                                     (95, 89, 77), (80, 37, 43), (24, 23, 24), (87, 9, 59)):
        for dataset, v in zip(_DATASETS, mlirl):
            out[(task, dataset, "mlirl", 5)] = v
        out[(task, "medium-expert", "mlirl", 1)] = mlirl_1
        out[(task, "medium-expert", "bc", 1)] = bc_1
        for dataset in _DATASETS:
            out[(task, dataset, "bc", 5)] = bc
            out[(task, dataset, "valuedice_demos", 5)] = vdice  # the paper's ValueDICE: demos only
    for task, figures in zip(_TASKS, ((86, 82, 95), (7, 4, 5), (4, 5, 18))):
        for dataset, v in zip(_DATASETS, figures):
            out[(task, dataset, "clare", 5)] = v
    return {k: float(v) for k, v in out.items()}


PAPER_PERCENT = _table()
"""``(task, dataset type, method, demos) → %`` of the paper's expert."""


def paper_percent(task: str, dataset: str, method: str, num_demos: int) -> float | None:
    """The paper's figure for a cell, or ``None`` where the paper has none (the oracle, transfer, other tasks)."""
    return PAPER_PERCENT.get((task, dataset, method, int(num_demos)))
