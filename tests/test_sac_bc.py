import pytest
import torch
from tensordict import TensorDict
from test_trainer import make
from torchrl.objectives import SACLoss

from torchrl_mlirl.modules import make_qvalue, make_sac_actor
from torchrl_mlirl.objectives import SACBCLoss


def batch(n=8, n_real=3, seed=0):
    g = torch.Generator().manual_seed(seed)
    nxt = TensorDict(observation=torch.randn(n, 3, generator=g), reward=torch.randn(n, 1, generator=g),
                     done=torch.zeros(n, 1, dtype=torch.bool), terminated=torch.zeros(n, 1, dtype=torch.bool),
                     batch_size=[n])
    return TensorDict(observation=torch.randn(n, 3, generator=g), action=torch.rand(n, 2, generator=g) * 2 - 1,
                      real=torch.arange(n) < n_real, next=nxt, batch_size=[n])


def losses(coef=0.4):
    torch.manual_seed(0)
    actor, qvalue = make_sac_actor(3, 2, (16,)), make_qvalue(3, 2, (16,))
    sac = SACLoss(actor, qvalue, action_spec=actor.spec, delay_qvalue=True)
    sac.make_value_estimator(gamma=0.99)
    return actor, sac, SACBCLoss(sac, coef=coef)


def test_bc_term_by_hand_on_the_dataset_rows_only():
    """loss_bc = coef · |loss_actor| · mean over the masked rows and action dims of (tanh(loc) − a)²; the model
    rows' actions do not enter it, and its gradient reaches the actor alone."""
    actor, sac, loss = losses(coef=0.4)
    td = batch()
    torch.manual_seed(1)
    out = loss(td.clone())
    torch.manual_seed(1)
    plain = sac(td.clone())
    for k in ("loss_actor", "loss_qvalue", "loss_alpha"):  # SACLoss's terms are untouched
        assert torch.allclose(out[k], plain[k])
    with torch.no_grad():
        loc = actor.module[0](td.select("observation").clone())["loc"]
        mse = (torch.tanh(loc[:3]) - td["action"][:3]).pow(2).mean()
    assert torch.allclose(out["bc_mse"], mse)
    assert torch.allclose(out["loss_bc"], 0.4 * plain["loss_actor"].abs() * mse)
    # the model rows' actions (rows 3-7) do not count; a dataset row's does
    moved = td.clone()
    moved["action"][3:] = -moved["action"][3:]
    torch.manual_seed(1)
    assert torch.allclose(loss(moved)["bc_mse"], mse)
    moved["action"][0] = -moved["action"][0]
    torch.manual_seed(1)
    assert not torch.allclose(loss(moved)["bc_mse"], mse)
    sac.zero_grad()
    out["loss_bc"].backward()
    grads = {n: p.grad is not None and bool(p.grad.abs().sum() > 0) for n, p in sac.named_parameters()}
    assert all(v for n, v in grads.items() if n.startswith("actor_network_params"))
    assert not any(v for n, v in grads.items() if not n.startswith("actor_network_params"))


def test_bad_inputs():
    _, sac, loss = losses()
    with pytest.raises(KeyError, match="real"):
        loss(batch().exclude("real"))
    with pytest.raises(ValueError, match="all False"):
        loss(batch(n_real=0))
    with pytest.raises(ValueError, match="coef > 0"):
        SACBCLoss(sac, coef=0.0)


def test_trainer_bc_coef_pulls_the_actor_to_the_dataset_actions(parts, tmp_path):
    """With ``bc_coef`` the SAC minibatches mark their dataset rows, the update adds the BC term (logged), and the
    deterministic action moves towards the dataset's actions faster than without it; eager and compiled agree."""
    def dataset_mse(trainer, real):
        with torch.no_grad():
            loc = trainer.actor.module[0](real.select("observation").clone())["loc"]
        return float((torch.tanh(loc) - real["action"]).pow(2).mean())

    data = parts[0].clone()  # dataset actions that a policy can fit (the random ones are noise around 0)
    data["action"] = 0.8 * torch.tanh(data["observation"][:, :3] * 3)
    runs, start = {}, []
    for name, coef in (("plain", 0.0), ("bc", 5.0)):
        tr = make(parts, tmp_path / name, data=data, bc_coef=coef, real_ratio=0.5, seed=4)
        tr.collect()
        batches = [tr.sample_batch() for _ in range(30)]
        start.append(dataset_mse(tr, batches[0][:32]))
        assert ("real" in batches[0].keys()) == bool(coef)
        if coef:
            assert batches[0]["real"].tolist() == [True] * 32 + [False] * 32
        torch.manual_seed(2)
        outs = [tr.sac_update(b) for b in batches]
        runs[name] = tr, batches, outs
    tr, batches, outs = runs["bc"]
    assert "loss_bc" in outs[0].keys() and "loss_bc" not in runs["plain"][2][0].keys()
    assert start[0] == start[1]  # the same seed: the same initial actor
    real = batches[0][:32]
    assert dataset_mse(tr, real) < 0.8 * start[1] and dataset_mse(tr, real) < dataset_mse(runs["plain"][0], real)
    logs = tr.run_iteration()
    assert logs["bc_mse"] >= 0 and "loss_bc" in logs
    compiled = make(parts, tmp_path / "aot", bc_coef=5.0, real_ratio=0.5, seed=4, sac_compile="aot_eager")
    eager = make(parts, tmp_path / "eager", bc_coef=5.0, real_ratio=0.5, seed=4)
    for trainer in (eager, compiled):
        torch.manual_seed(3)
        out = [trainer.sac_update(b.clone()) for b in batches[:3]][-1]
        assert torch.isfinite(out["loss_bc"])
    for a, b in zip(eager.sac_loss.parameters(), compiled.sac_loss.parameters()):
        assert torch.allclose(a, b, atol=1e-5)
    with pytest.raises(ValueError, match="real_ratio 0.0"):
        make(parts, tmp_path / "bad", bc_coef=0.4, real_ratio=0.0)
    for t in (eager, compiled, *(r[0] for r in runs.values())):
        t.close()
