import pytest
import torch

from torchrl_mlirl.data import ExpertDemos
from torchrl_mlirl.trainers import BCConfig, BCTrainer


def test_bc_fits_expert_actions_and_resumes(experts_dir, tmp_path):
    demos = ExpertDemos.from_expert(experts_dir, "hopper", 1, seed=7)
    cfg = BCConfig(task="hopper", num_steps=300, eval_every=150, eval_episodes=1, num_cells=(64, 64), lr=1e-3)
    tr = BCTrainer(cfg, demos, tmp_path)
    nll0 = tr.loss(tr.buffer.sample(512))["loss_bc"].item()
    s = tr.train()
    nll1 = tr.loss(tr.buffer.sample(512))["loss_bc"].item()
    assert nll1 < nll0 - 1.0  # the expert actions became far more likely
    assert s["method"] == "bc" and s["num_demos"] == 1 and len(s["curve"]) == 2 and s["reward_pearson"] is None
    with pytest.raises(ValueError, match=r"other settings \(lr: 0.001 there, 0.0003 now\)"):
        BCTrainer(BCConfig(**{**cfg.__dict__, "lr": 3e-4}), demos, tmp_path)
    resumed = BCTrainer(BCConfig(**{**cfg.__dict__, "num_steps": 450}), demos, tmp_path)
    assert resumed.state["steps"] == 300
    assert resumed.train()["gradient_steps"] == 450
    for a, b in zip(tr.loss.parameters(), resumed.loss.parameters()):
        assert a.shape == b.shape and not torch.equal(a, b)  # it kept training from the checkpoint


def test_offline_baselines_evaluate_each_of_the_final_iterations(experts_dir, tmp_path):
    """The protocol (protocol.py): an evaluation after each of the final ``eval_last`` iterations of 1000 gradient
    steps, their mean the run's L10 score, and the budget in the summary."""
    demos = ExpertDemos.from_expert(experts_dir, "hopper", 1, seed=7)
    cfg = BCConfig(task="hopper", num_steps=3000, eval_every=1500, eval_last=2, eval_episodes=1, num_cells=(16,),
                   batch_size=32)
    s = BCTrainer(cfg, demos, tmp_path).train()
    assert [c["gradient_steps"] for c in s["curve"]] == [1500, 2000, 3000]
    assert s["l10_steps"] == [2000, 3000] and s["budget"] == {"gradient_steps": 3000}
    assert s["l10_return"] == pytest.approx((s["curve"][1]["return_mean"] + s["curve"][2]["return_mean"]) / 2)
