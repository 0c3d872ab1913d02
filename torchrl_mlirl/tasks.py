"""The tasks: Gymnasium ids, sizes, episode limits, termination functions and D4RL reference returns.

Four tasks are built in (``hopper``, ``halfcheetah``, ``walker2d``, ``inverted_pendulum``); any other
Gymnasium id gets a spec derived from its env (flat ``Box`` spaces only), and ``register_task`` adds or
overrides one.

Example:
    >>> from torchrl_mlirl.tasks import get_task
    >>> t = get_task("hopper")
    >>> t.env_id, t.obs_dim, t.act_dim
    ('Hopper-v5', 11, 3)
    >>> round(t.d4rl_normalized(3234.3), 1)
    100.0
    >>> d = get_task("InvertedDoublePendulum-v5")  # derived from the env
    >>> d.name, d.obs_dim, d.act_dim, d.max_episode_steps, d.termination
    ('inverteddoublependulum_v5', 9, 1, 1000, 'learned')
    >>> get_task("inverteddoublependulum_v5") is d
    True
"""

from __future__ import annotations

import difflib
import re
from dataclasses import dataclass


@dataclass(frozen=True)
class TaskSpec:
    name: str
    """Short task name used in configs, dataset folders and result files (``hopper``); lowercase letters,
    digits and ``_`` (see ``task_name``)."""
    env_id: str
    """Gymnasium id of the real environment (``Hopper-v5``)."""
    obs_dim: int
    """Observation size of the env."""
    act_dim: int
    """Action size of the env (actions live in ``[-1, 1]``: ``make_gym`` rescales them)."""
    termination: str
    """Name of the termination function (see ``torchrl_mlirl.envs.termination``); ``"learned"`` for a task
    derived from its env, which has no hand-written one."""
    d4rl_random: float | None = None
    """D4RL's random-policy reference return (for the normalised score), ``None`` if D4RL has none."""
    d4rl_expert: float | None = None
    """D4RL's expert reference return."""
    max_episode_steps: int | None = 1000
    """The env's episode limit (its ``spec.max_episode_steps``); ``None``: the env has none."""

    def d4rl_normalized(self, ret: float) -> float | None:
        """``100 · (R − R_random) / (R_expert − R_random)``, or ``None`` without references."""
        if self.d4rl_random is None or self.d4rl_expert is None:
            return None
        return 100.0 * (ret - self.d4rl_random) / (self.d4rl_expert - self.d4rl_random)


TASKS: dict[str, TaskSpec] = {
    "hopper": TaskSpec("hopper", "Hopper-v5", 11, 3, "hopper", -20.272305, 3234.3),
    "halfcheetah": TaskSpec("halfcheetah", "HalfCheetah-v5", 17, 6, "halfcheetah", -280.178953, 12135.0),
    "walker2d": TaskSpec("walker2d", "Walker2d-v5", 17, 6, "walker2d", 1.629008, 4592.3),
    # The quick-start task of scripts/train_mlirl.py (actions rescaled from [-3, 3] to [-1, 1]).
    "inverted_pendulum": TaskSpec("inverted_pendulum", "InvertedPendulum-v5", 4, 1, "inverted_pendulum"),
}
"""The known tasks by name: the built-in ones and those added with ``register_task``."""

_DERIVED: dict[str, TaskSpec] = {}
"""Specs derived from their envs, by Gymnasium id (building an env is slow)."""

_NAME = re.compile(r"[a-z0-9_]+")


def task_name(env_id: str) -> str:
    """The task name of a derived spec: the id lowercased, every run of other characters replaced by ``_``.

    The version stays (``Ant-v4`` and ``Ant-v5`` differ), and the name is safe in file names and as the
    ``<task>-<dataset>`` prefix of config and result files; ``get_task`` maps it back to the id.

    >>> task_name("InvertedDoublePendulum-v5"), task_name("phys2d/CartPole-v1")
    ('inverteddoublependulum_v5', 'phys2d_cartpole_v1')
    """
    return re.sub(r"[^a-z0-9]+", "_", env_id.lower()).strip("_")


def _flat_box(space, env_id: str, which: str):
    import gymnasium as gym
    import numpy as np

    if not isinstance(space, gym.spaces.Box) or len(space.shape) != 1:
        raise ValueError(f"{env_id}: the {which} space is {space}, but only flat Box spaces (shape (d,)) are "
                         f"supported; wrap the env (e.g. gymnasium.wrappers.FlattenObservation), register it "
                         f"with gymnasium.register and pass the new id")
    if which == "action" and not (np.isfinite(space.low).all() and np.isfinite(space.high).all()):
        raise ValueError(f"{env_id}: the action space {space} is unbounded; actions are rescaled to [-1, 1], "
                         f"which needs finite bounds")
    return space


def make_gym(env_id: str):
    """``gymnasium.make(env_id)`` with actions rescaled to ``[-1, 1]`` where the env's box differs; a
    ``ValueError`` for an action space that is not a flat bounded ``Box``."""
    import gymnasium as gym
    import numpy as np

    env = gym.make(env_id)
    try:
        box = _flat_box(env.action_space, env_id, "action")
    except ValueError:
        env.close()
        raise
    if not (np.allclose(box.low, -1.0) and np.allclose(box.high, 1.0)):
        one = np.ones(box.shape, dtype=np.float32)
        env = gym.wrappers.RescaleAction(env, -one, one)
    return env


def derive_task(env_id: str) -> TaskSpec:
    """A spec read from the env ``make_gym(env_id)`` builds: sizes from its (flat ``Box``) spaces, the limit
    from its spec, termination ``"learned"`` (none hand-written), no D4RL references. Cached per id."""
    if env_id not in _DERIVED:
        env = make_gym(env_id)
        try:
            obs = _flat_box(env.observation_space, env_id, "observation")
            _DERIVED[env_id] = TaskSpec(task_name(env_id), env_id, int(obs.shape[0]),
                                        int(env.action_space.shape[0]), "learned",
                                        max_episode_steps=env.spec.max_episode_steps)
        finally:
            env.close()
    return _DERIVED[env_id]


def register_task(spec: TaskSpec, overwrite: bool = False) -> TaskSpec:
    """Add ``spec`` to ``TASKS`` (or replace the task of that name with ``overwrite=True``) and return it.

    A registered spec takes precedence over a derived one: registering ``Ant-v5`` with a hand-written
    termination, for example, makes ``get_task("Ant-v5")`` return it.

    >>> import dataclasses
    >>> spec = dataclasses.replace(get_task("hopper"), name="hopper_never", termination="never")
    >>> register_task(spec).termination, get_task("hopper_never") is spec
    ('never', True)
    >>> _ = TASKS.pop("hopper_never")
    """
    if not isinstance(spec, TaskSpec):
        raise TypeError(f"register_task expects a TaskSpec, got {type(spec).__name__}")
    if not _NAME.fullmatch(spec.name):
        raise ValueError(f"task name {spec.name!r} must hold only lowercase letters, digits and '_': it is "
                         f"used in file names and as the '<task>-<dataset>' prefix of configs and results")
    if spec.name in TASKS and not overwrite:
        raise ValueError(f"task {spec.name!r} is already registered ({TASKS[spec.name]}); pass "
                         f"overwrite=True to replace it")
    TASKS[spec.name] = spec
    return spec


def get_task(name_or_env_id: str) -> TaskSpec:
    """Find a task by name (``hopper``), Gymnasium id (``Hopper-v5``) or D4RL/Minari id (``hopper-medium-v2``,
    ``mujoco/hopper/medium-v0``); any other Gymnasium id (``Ant-v5``), or its ``task_name`` (``ant_v5``), gets
    a spec derived from its env (``derive_task``). A ``ValueError`` lists close matches for anything else."""
    key = name_or_env_id.lower()
    for spec in TASKS.values():  # registered names and ids first: they override derived specs
        if key in (spec.name, spec.env_id.lower()):
            return spec
    for spec in _DERIVED.values():
        if key in (spec.name, spec.env_id.lower()):
            return spec
    import gymnasium as gym

    for env_id in gym.registry:
        if key in (env_id.lower(), task_name(env_id)):
            return derive_task(env_id)
    key = key.replace("mujoco/", "").replace("invertedpendulum", "inverted_pendulum")
    for name, spec in TASKS.items():  # D4RL/Minari ids of the tasks
        if key == name or key.startswith((name + "-", name + "/")):
            return spec
    candidates = {i.lower(): i for i in gym.registry} | {n: n for n in TASKS}
    close = [candidates[c] for c in difflib.get_close_matches(name_or_env_id.lower(), candidates, n=5)]
    hint = f"; did you mean {close}?" if close else ""
    raise ValueError(f"unknown task {name_or_env_id!r}: not a task name ({sorted(TASKS)}), a Gymnasium id "
                     f"or a D4RL/Minari id of a task{hint}")
