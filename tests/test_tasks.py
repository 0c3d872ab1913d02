"""Any Gymnasium task (issue #18): specs derived from the env, registration, the generic config, the CLI's
``--env-id`` and clear errors for unknown ids, non-Box spaces and datasets of the wrong size."""

import dataclasses
import json
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
from tensordict import TensorDict

from torchrl_mlirl import tasks
from torchrl_mlirl.config import CONFIG_DIR, GENERIC_CONFIG, MLIRLConfig, config_path, load_config
from torchrl_mlirl.data.datasets import validate_transitions
from torchrl_mlirl.envs import termination
from torchrl_mlirl.envs.termination import get_termination_fn, register_termination
from torchrl_mlirl.tasks import TASKS, TaskSpec, get_task, make_gym, register_task

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))


@pytest.fixture()
def registries(monkeypatch):
    """Fresh copies of the task and termination registries, restored after the test."""
    monkeypatch.setattr(tasks, "TASKS", dict(tasks.TASKS))
    monkeypatch.setattr(termination, "TERMINATION_FNS", dict(termination.TERMINATION_FNS))


def test_derived_spec_from_the_env():
    spec = get_task("InvertedDoublePendulum-v5")
    assert (spec.name, spec.env_id, spec.obs_dim, spec.act_dim) == ("inverteddoublependulum_v5",
                                                                    "InvertedDoublePendulum-v5", 9, 1)
    assert spec.max_episode_steps == 1000 and spec.termination == "learned"
    assert spec.d4rl_random is None and spec.d4rl_normalized(100.0) is None  # no D4RL references
    # the name (used in file names) and any spelling of the id find the same cached spec
    assert get_task("inverteddoublependulum_v5") is spec and get_task("inverteddoublependulum-v5") is spec
    assert "inverteddoublependulum_v5" not in TASKS  # derived, not registered


def test_derived_spec_of_an_env_with_a_rescaled_action_box():
    raw = gym.make("Pendulum-v1")
    assert (raw.action_space.low[0], raw.action_space.high[0]) == (-2.0, 2.0)
    raw.close()
    spec = get_task("Pendulum-v1")
    assert (spec.name, spec.obs_dim, spec.act_dim, spec.max_episode_steps) == ("pendulum_v1", 3, 1, 200)
    env = make_gym(spec.env_id)  # the env the spec describes: actions in [-1, 1]
    assert env.action_space.shape == (spec.act_dim,)
    assert np.allclose(env.action_space.low, -1) and np.allclose(env.action_space.high, 1)
    env.close()


def test_builtin_lookups_unchanged():
    hopper = TASKS["hopper"]
    for key in ("hopper", "Hopper-v5", "hopper-medium-v2", "mujoco/hopper/medium-v0"):
        assert get_task(key) is hopper
    assert get_task("InvertedPendulum-v5") is TASKS["inverted_pendulum"]
    assert get_task("mujoco/invertedpendulum/medium-v0") is TASKS["inverted_pendulum"]
    assert (hopper.obs_dim, hopper.act_dim, hopper.termination) == (11, 3, "hopper")
    assert {t.max_episode_steps for t in TASKS.values()} == {1000}
    for spec in TASKS.values():
        get_termination_fn(spec.termination)  # every built-in keeps its hand-written termination
    # another version is its own env, not the built-in v5 task
    v4 = get_task("Hopper-v4")
    assert (v4.name, v4.env_id, v4.termination) == ("hopper_v4", "Hopper-v4", "learned")


def test_register_task_adds_and_overrides(registries):
    mine = TaskSpec("my_pendulum", "Pendulum-v1", 3, 1, "never", max_episode_steps=200)
    assert register_task(mine) is mine
    assert get_task("my_pendulum") is mine
    assert get_task("Pendulum-v1") is mine  # a registered spec takes precedence over the derived one
    with pytest.raises(ValueError, match="'my_pendulum' is already registered.*overwrite=True"):
        register_task(dataclasses.replace(mine, termination="hopper"))
    never = dataclasses.replace(TASKS["hopper"], termination="never")
    with pytest.raises(ValueError, match="already registered"):
        register_task(never)
    assert get_task("hopper").termination == "hopper"
    register_task(never, overwrite=True)
    assert get_task("hopper") is never and get_task("hopper-medium-v2") is never
    with pytest.raises(ValueError, match="lowercase letters, digits and '_'"):
        register_task(dataclasses.replace(mine, name="My-Pendulum"))
    with pytest.raises(TypeError, match="TaskSpec"):
        register_task({"name": "x"})


def test_register_termination(registries):
    def far(obs):
        return obs.abs().amax(-1, keepdim=True) > 10

    assert register_termination("far", far) is far
    assert get_termination_fn("far") is far
    assert far(torch.tensor([[1.0, 2.0], [0.0, 11.0]])).squeeze(-1).tolist() == [False, True]
    with pytest.raises(ValueError, match="'far' is already registered"):
        register_termination("far", lambda obs: obs[..., :1] > 0)
    other = register_termination("far", lambda obs: obs[..., :1] > 0, overwrite=True)
    assert get_termination_fn("far") is other
    with pytest.raises(ValueError, match="reserved"):
        register_termination("learned", far)
    with pytest.raises(TypeError, match="callable"):
        register_termination("x", 3)


def test_learned_termination_names_no_function():
    name = get_task("InvertedDoublePendulum-v5").termination
    with pytest.raises(NotImplementedError, match="fitted on a dataset.*'never'.*register_termination"):
        get_termination_fn(name)


def test_a_derived_task_with_a_registered_termination(registries):
    spec = get_task("InvertedDoublePendulum-v5")
    fn = register_termination("idp", lambda obs: obs[..., :1] > 1.0)
    register_task(dataclasses.replace(spec, termination="idp"))
    assert get_termination_fn(get_task("InvertedDoublePendulum-v5").termination) is fn


def test_unknown_id_lists_close_matches():
    with pytest.raises(ValueError, match=r"unknown task 'Hoper-v5'.*did you mean \['Hopper-v5'"):
        get_task("Hoper-v5")
    with pytest.raises(ValueError, match=r"did you mean \[.*'inverted_pendulum'"):
        get_task("inverted_pendulm")  # built-in names are suggested too


def test_non_box_spaces_are_refused():
    with pytest.raises(ValueError, match=r"CartPole-v1: the action space is Discrete\(2\).*flat Box"):
        get_task("CartPole-v1")

    class DictObs(gym.Env):
        observation_space = gym.spaces.Dict({"x": gym.spaces.Box(-1, 1, (2,))})
        action_space = gym.spaces.Box(-1, 1, (1,))

    gym.register("test_tasks/DictObs-v0", entry_point=DictObs, max_episode_steps=10)
    try:
        with pytest.raises(ValueError, match="the observation space is Dict.*only flat Box spaces"):
            get_task("test_tasks/DictObs-v0")
    finally:
        del gym.registry["test_tasks/DictObs-v0"]


def test_generic_config_for_a_task_without_a_cell_file(capsys):
    name = get_task("InvertedDoublePendulum-v5").name
    assert config_path(name, "medium") == GENERIC_CONFIG
    assert config_path("hopper", "medium") == CONFIG_DIR / "hopper-medium.json"  # cells keep theirs
    cfg = load_config(name, "medium")
    generic = json.loads(GENERIC_CONFIG.read_text())
    assert cfg == MLIRLConfig(task=name, dataset_type="medium", **generic)
    assert cfg == MLIRLConfig(task=name, dataset_type="medium")  # documented: the defaults, pinned in the file
    assert capsys.readouterr() == ("", "")  # nothing noisy


def transitions(obs_dim: int, act_dim: int, n: int = 4) -> TensorDict:
    flag = torch.zeros(n, 1, dtype=torch.bool)
    return TensorDict(observation=torch.zeros(n, obs_dim), action=torch.zeros(n, act_dim),
                      next=TensorDict(observation=torch.zeros(n, obs_dim), reward=torch.zeros(n, 1),
                                      terminated=flag, truncated=flag, done=flag, batch_size=[n]),
                      batch_size=[n])


def test_dataset_of_the_wrong_size_for_a_derived_task():
    task = "InvertedDoublePendulum-v5"
    assert validate_transitions(transitions(9, 1), task=task).shape == (4,)
    with pytest.raises(ValueError, match=f"observation dim is 11, but the env for {task} has 9"):
        validate_transitions(transitions(11, 1), task=task)
    with pytest.raises(ValueError, match=f"action dim is 3, but the env for {task} has 1"):
        validate_transitions(transitions(9, 3), task=task)


class Stop(Exception):
    pass


def test_cli_env_id(monkeypatch):
    import train_mlirl

    seen = {}

    def stop(a):
        seen["task"] = a.task
        raise Stop

    monkeypatch.setattr(train_mlirl, "load_demos", stop)
    for argv, task in ((["--env-id", "InvertedDoublePendulum-v5"], "inverteddoublependulum_v5"),
                       (["--task", "Hopper-v5"], "hopper")):
        with pytest.raises(Stop):
            train_mlirl.main([*argv, "--dataset-type", "medium"])
        assert seen["task"] == task  # the name get_task takes, and the config/dataset/demo files use
    with pytest.raises(SystemExit, match=r"--env-id: unknown task 'Hoper-v5'.*Hopper-v5"):
        train_mlirl.main(["--env-id", "Hoper-v5"])
    with pytest.raises(SystemExit):  # one or the other
        train_mlirl.build_parser().parse_args(["--task", "hopper", "--env-id", "Ant-v5"])
