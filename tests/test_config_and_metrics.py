import json

import pytest
import torch

from torchrl_mlirl.config import CONFIG_DIR, MLIRLConfig, load_config, run_config
from torchrl_mlirl.envs.termination import get_termination_fn
from torchrl_mlirl.metrics import pearson, spearman
from torchrl_mlirl.tasks import get_task

CELLS = [f"{t}-{d}" for t in ("hopper", "halfcheetah", "walker2d") for d in ("medium", "medium-replay", "medium-expert")]


@pytest.mark.parametrize("cell", CELLS)
def test_every_cell_has_a_config(cell):
    task, dataset = cell.split("-", 1)
    cfg = load_config(task, dataset)
    raw = json.loads((CONFIG_DIR / f"{cell}.json").read_text())
    assert cfg.num_members == raw["num_members"] and cfg.horizon == raw["horizon"]
    assert cfg.penalty in ("max_aleatoric", "ensemble_var", "ensemble_std")


def test_reference_table_values():
    assert load_config("walker2d", "medium-replay").num_members == 13
    hc = load_config("halfcheetah", "medium-expert")
    assert (hc.horizon, hc.penalty_coef, hc.penalty, hc.model_holdout_fraction) == (5, 4.56, "max_aleatoric", 0.05)
    assert (hc.reward_std, hc.reward_lr) == (5.0, 1e-3)  # adopted: benchmarks/stability, halfcheetah-mlirl-150k
    assert (hc.real_ratio, hc.critic_layer_norm) == (0.5, True)  # its row reward_std5_real05_critic_ln
    w = load_config("walker2d", "medium-expert")  # adopted: benchmarks/stability, walker2d-oracle fit150_real05_critic_ln
    assert (w.num_members, w.model_max_epochs, w.real_ratio, w.critic_layer_norm) == (7, 150, 0.5, True)
    assert (w.horizon, w.penalty_coef, w.penalty) == (37, 0.99, "ensemble_std")
    assert w.actor_ema == 0.005  # adopted: walker2d-mlirl softplus_ema
    for ds in ("medium", "medium-replay", "medium-expert"):  # adopted: walker2d-mlirl softplus_reward
        assert load_config("walker2d", ds).reward_output == "softplus"
    # the table's settings: per task the budget and world-model fit the stability groups measured, one fit shared by
    # the seeds (model_seed 0); BC and the other baselines get the same budget in gradient steps
    # (hopper medium: a 150-epoch fit, the hopper-medium-oracle fit150 row; walker2d: 100k updates, the
    # walker2d-mlirl softplus_ema_100k and walker2d-oracle fit150_real05_critic_ln_ema_100k rows)
    for task, budget, epochs in (("hopper", 50, (150, 40, 40)), ("walker2d", 100, (150,) * 3),
                                 ("halfcheetah", 150, (40,) * 3)):
        for ds, ep in zip(("medium", "medium-replay", "medium-expert"), epochs):
            c = load_config(task, ds)
            assert (c.num_iters, c.model_max_epochs, c.model_seed) == (budget, ep, 0), (task, ds)
            assert c.num_iters * c.sac_updates_per_iter <= 300_000  # the cap
            assert run_config("bc", task, ds).num_steps == run_config("valuedice", task, ds).num_steps == budget * 1000
    for ds in ("medium", "medium-replay", "medium-expert"):  # the hopper-mlirl softplus_trajectory row's setting
        h = load_config("hopper", ds)
        assert (h.num_members, h.real_ratio, h.critic_layer_norm, h.reward_estimator, h.reward_output) == (
            7, 0.5, True, "trajectory", "softplus"), ds
    # the cells measured on no core of their own take their task's medium-expert core (hopper medium has its own:
    # the hopper-medium-mlirl group, without the actor's average)
    core = ("real_ratio", "critic_layer_norm", "reward_estimator", "reward_output", "actor_ema")
    for task, ds in (("hopper", "medium-replay"), ("walker2d", "medium"), ("walker2d", "medium-replay"),
                     ("halfcheetah", "medium"), ("halfcheetah", "medium-replay")):
        c, me = load_config(task, ds), load_config(task, "medium-expert")
        assert [getattr(c, k) for k in core] == [getattr(me, k) for k in core], (task, ds)
    assert run_config("bc", "hopper", "medium-expert", overrides={"num_steps": 7}).num_steps == 7


def test_tasks_outside_the_four_read_their_cell_files():
    """The measured settings of the two custom tasks (benchmarks/results/custom_tasks/) are their cell files; a
    task without one reads generic.json."""
    for env_id, softplus in (("InvertedDoublePendulum-v5", True), ("Swimmer-v5", False)):
        c = load_config(get_task(env_id).name, "medium-expert")
        assert (c.num_iters, c.model_max_epochs, c.model_seed, c.num_cells) == (60, 50, 0, (64, 64)), env_id
        assert (c.num_members, c.horizon, c.penalty, c.penalty_coef) == (7, 5, "max_aleatoric", 1.0), env_id
        assert (c.reward_output == "softplus") is softplus, env_id
    other = load_config(get_task("Swimmer-v5").name, "medium")  # no swimmer_v5-medium.json: the generic config
    assert (other.num_iters, other.num_cells) == (MLIRLConfig().num_iters, MLIRLConfig().num_cells)


def test_overrides_and_unknown_keys(tmp_path):
    cfg = load_config("hopper", "medium", overrides={"num_iters": 3, "num_cells": [64, 64]})
    assert cfg.num_iters == 3 and cfg.num_cells == (64, 64)
    with pytest.raises(ValueError, match="unknown config keys"):
        load_config("hopper", "medium", overrides={"horizn": 3})
    with pytest.raises(FileNotFoundError):
        load_config("hopper", "medium", path=tmp_path / "nope.json")
    assert isinstance(MLIRLConfig().to_dict()["model_hidden"], tuple)


def test_correlations():
    x = torch.arange(20.0)
    assert pearson(x, 3 * x - 2) == pytest.approx(1.0)
    assert pearson(x, -x) == pytest.approx(-1.0)
    assert spearman(x, torch.exp(x / 3)) == pytest.approx(1.0)
    ties = torch.tensor([1.0, 1.0, 2.0, 3.0])
    assert spearman(ties, torch.tensor([0.0, 0.0, 5.0, 9.0])) == pytest.approx(1.0)
    assert pearson(torch.ones(5), x[:5]) != pearson(torch.ones(5), x[:5])  # nan for a constant input


def test_tasks_and_termination():
    assert get_task("hopper-medium-v2").name == "hopper"
    assert get_task("mujoco/walker2d/medium-v0").name == "walker2d"
    assert get_task("InvertedPendulum-v5").name == "inverted_pendulum"
    assert get_task("halfcheetah").d4rl_normalized(-280.178953) == pytest.approx(0.0)
    with pytest.raises(ValueError, match="unknown task"):
        get_task("ant")
    ip = get_termination_fn("inverted_pendulum")
    assert ip(torch.tensor([[0.0, 0.1, 0, 0], [0.0, 0.3, 0, 0]])).squeeze(-1).tolist() == [False, True]
    cheetah = get_termination_fn("halfcheetah")
    assert cheetah(torch.tensor([[1e3] * 17, [float("nan")] * 17])).squeeze(-1).tolist() == [False, True]
