import json
import math
import time

import pytest
import torch

from conftest import clean_and_poisoned, killed_at
from torchrl_mlirl.config import load_config
from torchrl_mlirl.modules import FitConfig, GaussianEnsemble
from torchrl_mlirl.trainers import MLIRLTrainer

TINY = dict(num_members=3, num_elites=2, horizon=4, rollout_batch=64, model_retain_iters=2, sac_updates_per_iter=8,
            batch_size=64, num_iters=4, eval_every=2, eval_last=1, eval_episodes=1, checkpoint_every=2, reward_horizon=30,
            reward_rollouts_per_demo=2, num_cells=(32, 32), reward_hidden=(32, 32), logger="csv")


def make(parts, workdir, resume=True, data=None, **over):
    d, demos, wm = parts
    cfg = load_config("hopper", "medium-expert", overrides={**TINY, **over})
    return MLIRLTrainer(cfg, d if data is None else data, demos, wm, workdir, eval_expert=d[:500], resume=resume)


def params(trainer):
    return [p.detach().clone() for p in (*trainer.sac_loss.parameters(), *trainer.reward.parameters())]


def test_runs_and_writes_summary(parts, tmp_path):
    tr = make(parts, tmp_path, eval_last=3, num_iters=5)
    s = tr.train()
    tr.close()
    assert s["iterations"] == 5 and s["sac_updates"] == 40 and s["reward_steps"] == 5
    # every 2nd iteration for the curve, and each of the last 3 for the L10 score (protocol.py)
    assert [c["iteration"] for c in s["curve"]] == [2, 3, 4, 5]
    assert s["l10_steps"] == [24, 32, 40] and s["l10_window"] == 3 and s["l10_episodes"] == 1
    last3 = [c["return_mean"] for c in s["curve"][1:]]
    assert s["l10_return"] == pytest.approx(sum(last3) / 3)
    assert s["l10_percent_of_demonstrator"] == pytest.approx(100 * s["l10_return"] / s["demonstrator_return"])
    assert s["budget"] == {"iterations": 5, "sac_updates": 40}
    on_disk = json.loads((tmp_path / "summary.json").read_text())
    for k in ("task", "dataset", "method", "seed", "num_demos", "final_return", "best_return", "demonstrator_return",
              "percent_of_demonstrator", "d4rl_normalized", "reward_pearson", "sac_updates", "wall_clock_s", "config",
              "curve"):
        assert k in on_disk, k
    assert on_disk["method"] == "mlirl" and on_disk["num_demos"] == 3
    assert on_disk["world_model"]["fingerprint"] == parts[2].fingerprint()  # which world model the run used
    assert on_disk["percent_of_demonstrator"] == pytest.approx(100 * s["final_return"] / s["demonstrator_return"])
    assert -1 <= on_disk["reward_pearson"] <= 1
    final = tr.state["history"][-1]  # reward recovery: the final evaluation's correlations
    for k in ("reward_spearman_expert", "reward_pearson_dataset", "reward_spearman_dataset"):
        assert on_disk[k] == final[k], k
    for name in ("loss_qvalue", "time_collect_s", "time_sac_s", "time_reward_s", "time_eval_s"):
        assert (tmp_path / "mlirl" / "scalars" / f"{name}.csv").exists(), name
    assert torch.load(tmp_path / "checkpoint.pt", weights_only=True)["state"]["iteration"] == 5


def test_logs_the_reward_sac_sees_on_model_rollouts(parts, tmp_path):
    """``model_reward``: the mean of r_θ − λ·U over the iteration's rollouts, as stored for SAC."""
    tr = make(parts, tmp_path, num_iters=1)
    t0 = time.perf_counter()
    logs = tr.run_iteration()
    elapsed = time.perf_counter() - t0
    tr.close()
    phases = [logs[f"time_{k}_s"] for k in ("collect", "sac", "reward")]  # where the iteration's time went
    assert all(t > 0 for t in phases) and sum(phases) <= elapsed
    stored = tr.model_buffer[: len(tr.model_buffer)]["next"]  # the first iteration's rollouts only
    assert len(tr.model_buffer) == 64 * 4
    assert logs["model_reward"] == pytest.approx(float(stored["reward"].mean()), rel=1e-5)
    lam_u = tr.cfg.penalty_coef * stored["uncertainty", tr.cfg.penalty]
    assert logs["model_penalty"] == pytest.approx(float(lam_u.mean()), rel=1e-5)  # the buffer keeps U, not λ·U


def test_kill_and_resume_continues_exactly(parts, tmp_path):
    ref = make(parts, tmp_path / "ref", seed=3)
    ref.train()
    ref.close()

    killed_at(make(parts, tmp_path / "run", seed=3), 20)  # in iteration 3; the last checkpoint is iteration 2
    resumed = make(parts, tmp_path / "run", seed=3)
    assert resumed.state["iteration"] == 2 and resumed.state["sac_updates"] == 16 and resumed.state["reward_steps"] == 2
    assert len(resumed.model_buffer) == len(ref.model_buffer)
    s = resumed.train()
    resumed.close()
    assert (s["iterations"], s["sac_updates"], s["reward_steps"]) == (4, 32, 4)
    for a, b in zip(params(ref), params(resumed)):
        assert torch.allclose(a, b, atol=1e-6)
    # resuming under other settings is refused, naming the field; a longer run continues
    with pytest.raises(ValueError, match=r"other settings \(reward_lr: 0.0001 there, 0.01 now\)"):
        make(parts, tmp_path / "run", seed=3, reward_lr=1e-2)
    longer = make(parts, tmp_path / "run", seed=3, num_iters=6, eval_every=3)
    assert longer.state["iteration"] == 4
    longer.close()


def test_true_dataset_reward_never_reaches_sac(parts, tmp_path):
    clean, poisoned = clean_and_poisoned(make, parts, tmp_path)
    for a, b in zip(params(clean), params(poisoned)):
        assert torch.equal(a, b)
    assert (poisoned.real_buffer.sample(32)["next", "reward"] == 0).all()  # the dataset's reward is never stored
    batch = poisoned.sample_batch()  # SAC's minibatch: relabelled with the current r_θ − λ·U
    with torch.no_grad():
        r = poisoned.reward(batch.select("observation", "action").copy())["learned_reward"]
    assert torch.allclose(batch["next", "reward"], r - batch["next", "penalty"], atol=1e-6)
    assert (batch["next", "reward"].abs() < 1e5).all()


def test_reward_phase_from_buffer_and_trajectory_estimator(parts, tmp_path):
    tr = make(parts, tmp_path, reward_agent_source="buffer", reward_estimator="mean", num_iters=1)
    tr.train()
    tr.close()
    with pytest.raises(ValueError, match="reward_agent_source='rollouts' or reward_estimator='mean'"):
        make(parts, tmp_path / "x", reward_agent_source="buffer", reward_estimator="trajectory")
    with pytest.raises(ValueError, match="unknown reward_agent_source 'replay'"):
        make(parts, tmp_path / "y", reward_agent_source="replay")
    tr = make(parts, tmp_path / "traj", reward_estimator="trajectory", num_iters=1)
    agent = tr.agent_batch()
    assert agent.shape[0] == 6 and agent.shape[1] <= 30 and agent["mask"][:, 0].all()
    m = agent["mask"].long()
    assert (m[:, 1:] <= m[:, :-1]).all()  # a rollout stays ended
    assert agent.shape[1] == 30 or m[:, -1].any()  # stopped early only once all ended
    tr.train()
    tr.close()


def test_mismatched_inputs(parts, tmp_path):
    d, demos, wm = parts
    cfg = load_config("walker2d", "medium", overrides=TINY)
    with pytest.raises(ValueError, match="observation dim is 11, but the env for walker2d has 17"):
        MLIRLTrainer(cfg, d, demos, wm, tmp_path)
    bad = d.clone()
    bad["next", "observation"][5, 0] = float("nan")
    with pytest.raises(ValueError, match="NaN"):
        MLIRLTrainer(load_config("hopper", "medium", overrides=TINY), bad, demos, wm, tmp_path)


def test_oracle_uses_the_true_reward_and_no_reward_phase(parts, tmp_path):
    data, demos, _ = parts
    wm = GaussianEnsemble(11, 3, num_members=3, num_elites=2, hidden=(32, 32), predict_reward=True)
    wm.fit(data, FitConfig(max_epochs=2, progress=False))
    tr = make((data, demos, wm), tmp_path, method="oracle", num_iters=2)
    s = tr.train()
    tr.close()
    assert s["method"] == "oracle" and s["uses_true_reward"] and s["reward_steps"] == 0
    assert (tmp_path / "oracle" / "scalars" / "loss_qvalue.csv").exists()  # logged under the method's name
    assert s["reward_pearson"] is None
    real = tr.real_buffer.sample(64)
    idx = real["index"]
    assert torch.allclose(real["next", "reward"], data["next", "reward"][idx])  # the dataset's true reward
    with pytest.raises(ValueError, match="predict_reward=True"):
        make(parts, tmp_path / "x", method="oracle")


def test_compiled_sac_loss_matches_eager(parts, tmp_path):
    eager, compiled = make(parts, tmp_path / "eager", seed=3), make(parts, tmp_path / "aot", seed=3,
                                                                      sac_compile="aot_eager")
    assert compiled._sac_forward is not compiled.sac_loss  # the wrapper the update calls
    eager.collect()
    batches = [eager.sample_batch() for _ in range(3)]
    for trainer in (eager, compiled):
        torch.manual_seed(11)  # the same action samples inside SACLoss
        outs = [trainer.sac_update(b.clone()) for b in batches]
    for a, b in zip(params(eager), params(compiled)):
        assert torch.allclose(a, b, atol=1e-5)
    assert torch.isfinite(outs[-1]["loss_qvalue"])
    # the checkpointed state is the plain module's: no "_orig_mod." prefixes from the compiled wrapper
    assert all(not k.startswith("_orig_mod") for k in compiled.sac_loss.state_dict())
    torch._dynamo.utils.counters.clear()
    assert compiled.train()["iterations"] == 4  # whole iterations: collection, relabelled batches, reward phase
    assert torch._dynamo.utils.counters["frames"]["total"] <= 1  # 32 more updates, at most one recompile
    with pytest.raises(ValueError, match="unknown torch.compile backend 'nope'"):
        make(parts, tmp_path / "bad", sac_compile="nope")
    for t in (eager, compiled):
        t.close()


def test_critic_layer_norm_and_more_critics(parts, tmp_path):
    """``critic_layer_norm`` puts a LayerNorm in each hidden layer of every critic and ``num_qvalue_nets`` sets how
    many critics SACLoss keeps (their parameters stacked on a leading dim); both survive a checkpoint."""
    tr = make(parts, tmp_path, critic_layer_norm=True, num_qvalue_nets=4, num_iters=1)
    norms = [m for m in tr.qvalue.modules() if isinstance(m, torch.nn.LayerNorm)]
    assert [m.normalized_shape for m in norms] == [(32,), (32,)]
    stacked = tr.sac_loss.qvalue_network_params.flatten_keys()
    assert all(v.shape[0] == 4 for v in stacked.values())
    assert any("1.weight" in k for k in stacked.keys())  # the first LayerNorm's scale, per critic
    tr.train()
    tr.close()
    again = make(parts, tmp_path, critic_layer_norm=True, num_qvalue_nets=4, num_iters=1)
    assert all(torch.equal(a, b) for a, b in zip(params(tr), params(again)))
    with pytest.raises(ValueError, match="critic_layer_norm: True there, False now"):
        make(parts, tmp_path, critic_layer_norm=False, num_qvalue_nets=4, num_iters=1)


def test_actor_ema_is_the_evaluated_policy(parts, tmp_path):
    """With ``actor_ema`` the evaluated (and saved) policy is a moving average of the trained actor, updated after
    each SAC update; without it, the actor itself."""
    from torchrl_mlirl.evaluation import load_actor

    plain = make(parts, tmp_path / "plain", actor_ema=None, num_iters=1)
    assert plain.policy is plain.actor
    tr = make(parts, tmp_path / "ema", actor_ema=0.5, num_iters=1)
    start = [p.detach().clone() for p in tr.actor.parameters()]
    batch = tr.sample_batch() if len(tr.model_buffer) else (tr.collect(), tr.sample_batch())[1]
    tr.sac_update(batch)
    for e, a, s in zip(tr.policy.parameters(), tr.actor.parameters(), start):
        assert torch.allclose(e, 0.5 * s + 0.5 * a)  # one lerp step of rate 0.5 from the initial weights
    tr.train()
    tr.close()
    assert any(not torch.equal(e, a) for e, a in zip(tr.policy.parameters(), tr.actor.parameters()))
    saved, _ = load_actor(tmp_path / "ema")
    assert all(torch.equal(s, e) for s, e in zip(saved.parameters(), tr.policy.parameters()))
    resumed = make(parts, tmp_path / "ema", actor_ema=0.5, num_iters=1)
    assert all(torch.equal(r, e) for r, e in zip(resumed.policy.parameters(), tr.policy.parameters()))


def test_load_reward_gives_the_learned_reward(parts, tmp_path):
    """``load_reward(run)``: the run's r_θ as trained (same outputs as the trainer's), and a clear refusal for a run
    that learns none (the oracle trains no r_θ, though its checkpoint holds one)."""
    from torchrl_mlirl.checkpoint import atomic_save, safe_load
    from torchrl_mlirl.evaluation import load_reward

    tr = make(parts, tmp_path / "run", num_iters=2)
    tr.train()
    tr.close()
    reward, config = load_reward(tmp_path / "run")
    pairs = parts[0][:100].select("observation", "action")
    with torch.no_grad():
        assert torch.equal(reward(pairs.copy())["learned_reward"], tr.reward(pairs.copy())["learned_reward"])
    assert tuple(config["reward_hidden"]) == (32, 32) and not reward.training
    ck = safe_load(tmp_path / "run" / "checkpoint.pt")
    atomic_save({**ck, "config": {**ck["config"], "method": "oracle"}}, tmp_path / "oracle.pt")
    with pytest.raises(ValueError, match="oracle run holds no learned reward"):
        load_reward(tmp_path / "oracle.pt")


def test_model_estimate_is_logged_and_leaves_training_unchanged(parts, tmp_path):
    """Each evaluation logs the policy's world-model return under the training reward (no true reward); the
    summary reports the evaluation it would select in the L10 window; training is the same with it off."""
    linear = dict(reward_output=None)  # r_θ's last layer zeroed below gives r_θ = 0 (softplus would give ln 2)
    off = make(parts, tmp_path / "off", model_eval_rollouts=0, eval_last=2, **linear)
    s_off = off.train()
    off.close()
    on = make(parts, tmp_path / "on", model_eval_rollouts=6, eval_last=2, **linear)
    s = on.train()
    on.close()
    assert all(torch.equal(a, b) for a, b in zip(params(on), params(off)))
    assert [c["return_mean"] for c in s["curve"]] == [c["return_mean"] for c in s_off["curve"]]
    assert "model_return" not in s_off["curve"][-1] and s_off["model_selected_return"] is None
    est = [c["model_return"] for c in s["curve"]]
    assert all(isinstance(v, float) and math.isfinite(v) for v in est) and len(set(est)) > 1
    assert all(1 <= c["model_length"] <= 1000 for c in s["curve"])
    window = s["curve"][-2:]
    best = max(window, key=lambda c: c["model_return"])
    assert s["model_selected_step"] == best["sac_updates"] and s["model_selected_return"] == best["return_mean"]
    # the same draws for the same policy: the estimate is a function of the policy (and of r_θ)
    assert on.model_estimate() == on.model_estimate()
    # it is r_θ − λ·U that it sums, not the true reward: a zero reward net and λ = 0 give exactly 0
    torch.nn.init.zeros_(list(on.reward.parameters())[-1]), torch.nn.init.zeros_(list(on.reward.parameters())[-2])
    for t in on.estimate_env.transform:
        if hasattr(t, "lam"):
            t.lam = 0.0
    assert on.model_estimate()["model_return"] == 0.0


def test_selected_policy_is_the_windows_best_estimate_and_survives_resume(parts, tmp_path):
    """Within the final window the policy with the highest model estimate is kept with the checkpoint and loads
    with ``load_actor(which="selected")``; it matches the summary's choice, and a resumed run keeps it."""
    from torchrl_mlirl.evaluation import load_actor

    tr = make(parts, tmp_path / "run", model_eval_rollouts=4, num_iters=5, eval_last=3)
    estimates = iter([1.0, 2.0, 9.0, 3.0, 5.0])  # iterations 2, 3, 4, 5 evaluate (every 2 and the last 3)
    snapshots = {}
    real_estimate = tr.model_estimate

    def scripted():
        out = real_estimate()
        snapshots[tr.state["iteration"]] = [p.detach().clone() for p in tr.policy.parameters()]
        return {**out, "model_return": next(estimates)}

    tr.model_estimate = scripted
    s = tr.train()
    tr.close()
    assert [c["iteration"] for c in s["curve"]] == [2, 3, 4, 5]
    assert s["model_selected_step"] == 4 * 8 and tr.state["selected"]["iteration"] == 4  # the 9.0, in the window
    selected, _ = load_actor(tmp_path / "run", which="selected")
    assert all(torch.equal(a, b) for a, b in zip(selected.parameters(), snapshots[4]))
    final, _ = load_actor(tmp_path / "run")
    assert not all(torch.equal(a, b) for a, b in zip(final.parameters(), selected.parameters()))
    resumed = make(parts, tmp_path / "run", model_eval_rollouts=4, num_iters=5, eval_last=3)
    assert all(torch.equal(resumed._selected_policy[k], v) for k, v in tr._selected_policy.items())
    off = make(parts, tmp_path / "off", model_eval_rollouts=0, num_iters=1)
    off.train()
    off.close()
    with pytest.raises(ValueError, match="no selected policy"):
        load_actor(tmp_path / "off", which="selected")


def test_reward_std_fixes_the_spread_the_policy_sees(parts, tmp_path):
    """``reward_std``: SAC's minibatches and the model rollouts carry ``c·r_θ`` with ``std(c·r_θ) = reward_std``
    over the fixed dataset pairs, re-measured after each reward phase (so it follows θ) and after a resume; the
    reward loss still trains r_θ itself. Without it, ``c = 1``."""
    plain = make(parts, tmp_path / "plain", num_iters=1)
    assert plain.rescale_reward() == 1.0 and float(plain.reward_scale) == 1.0
    tr = make(parts, tmp_path / "std", reward_std=2.5, reward_lr=1e-2, num_iters=2)

    @torch.no_grad()
    def spread():
        return float(tr.reward(tr._std_pairs.copy())["learned_reward"].std() * tr.reward_scale)

    assert tr._std_pairs.shape[0] == min(parts[0].shape[0], tr.REWARD_STD_PAIRS)
    assert spread() == pytest.approx(2.5, rel=1e-4)
    c0 = float(tr.reward_scale)
    logs = tr.run_iteration()  # a reward phase: θ moves, and c with it
    assert logs["reward_scale"] == pytest.approx(float(tr.reward_scale)) and float(tr.reward_scale) != c0
    assert spread() == pytest.approx(2.5, rel=1e-4)
    # what SAC sees: real pairs (U = 0) carry exactly c·r_θ; model pairs c·r_θ − λ·U
    batch = tr.sample_batch()
    r = tr.reward(batch.select("observation", "action").copy())["learned_reward"].reshape(-1, 1)
    lam_u = tr.cfg.penalty_coef * batch["next", "uncertainty", tr.cfg.penalty]
    assert torch.allclose(batch["next", "reward"], tr.reward_scale * r - lam_u, atol=1e-5)
    data = tr.collect()  # the collector's env holds the same factor
    r = tr.reward(data.select("observation", "action").copy())["learned_reward"].reshape(*data.shape, 1)
    assert torch.allclose(data["next", "reward"], tr.reward_scale * r - data["next", "penalty"], atol=1e-5)
    tr.save_checkpoint(tr.ckpt_path)
    resumed = make(parts, tmp_path / "std", reward_std=2.5, reward_lr=1e-2, num_iters=2)
    assert float(resumed.reward_scale) == pytest.approx(float(tr.reward_scale), rel=1e-6)
    tr.close()
    resumed.close()
    plain.close()
    with pytest.raises(ValueError, match="reward_std must be a positive number"):
        make(parts, tmp_path / "bad", reward_std=0.0)


def test_actor_lr_sets_the_actors_rate_apart(parts, tmp_path):
    """``actor_lr``: the actor's parameters step at ``actor_lr`` and the critics and α at ``lr`` (an Adam step moves
    each parameter by about its group's rate); ``lr_schedule`` scales both rates by one factor, on the same curve
    after a resume."""
    from torchrl_mlirl.optim import lr_factor

    over = {"actor_lr": 1e-5, "lr": 1e-3, "lr_schedule": "cosine", "num_iters": 4}
    tr = make(parts, tmp_path / "alr", **over)
    tr.run_iteration()
    actor_ids = {id(p) for p in tr.actor.parameters()}
    before = [(id(p), p.detach().clone()) for p in tr.sac_loss.parameters()]
    tr.sac_update(tr.sample_batch())
    step = {True: 0.0, False: 0.0}
    for (pid, old), p in zip(before, tr.sac_loss.parameters()):
        step[pid in actor_ids] = max(step[pid in actor_ids], float((p.detach() - old).abs().max()))
    assert step[True] < 4e-5 and step[False] > 3e-4, step
    tr.save_checkpoint(tr.ckpt_path)
    tr.close()
    resumed = make(parts, tmp_path / "alr", **over)
    resumed.run_iteration()  # iteration 1 of the half cosine
    resumed.close()
    factor = lr_factor("cosine", 1, 4)
    actor_group, rest = resumed.sac_optim.param_groups
    assert {id(p) for p in actor_group["params"]} == {id(p) for p in resumed.actor.parameters()}
    assert actor_group["lr"] == pytest.approx(1e-5 * factor) and rest["lr"] == pytest.approx(1e-3 * factor)


def test_termination_rule_reaches_every_model_env(parts, tmp_path):
    """``termination_rule``: SAC's rollouts, the reward step's agent side and the offline estimate all end by it;
    an unknown rule is refused by name."""
    tr = make(parts, tmp_path / "any", termination_rule="any_elite", model_eval_rollouts=4)
    envs = (tr.model_env.base_env, tr.agent_env, tr.estimate_env.base_env)
    assert [e.termination_rule for e in envs] == ["any_elite"] * 3
    tr.run_iteration()
    tr.close()
    with pytest.raises(ValueError, match="unknown termination_rule 'some'"):
        make(parts, tmp_path / "bad", termination_rule="some")


def test_cosine_reward_lr_schedule_settles_the_reward(parts, tmp_path):
    """``reward_lr_schedule="cosine"``: each reward phase steps r_θ's Adam at ``reward_lr · lr_factor`` of the
    configured budget (logged as ``reward_lr``) while SAC's rate stays put; the budget cannot change on resume; an
    unknown schedule is refused by name."""
    from torchrl_mlirl.optim import lr_factor

    tr = make(parts, tmp_path / "rcos", reward_lr_schedule="cosine", reward_lr=1e-2, num_iters=4)
    tr.train(num_iters=3)
    assert tr.reward_optim.param_groups[0]["lr"] == pytest.approx(1e-2 * lr_factor("cosine", 2, 4))
    tr.close()
    resumed = make(parts, tmp_path / "rcos", reward_lr_schedule="cosine", reward_lr=1e-2, num_iters=4)
    resumed.train()
    resumed.close()
    scalars = tmp_path / "rcos" / "mlirl" / "scalars"
    logged = [float(line.split(",")[1]) for line in (scalars / "reward_lr.csv").read_text().split()]
    assert logged == pytest.approx([1e-2 * lr_factor("cosine", i, 4) for i in range(4)])
    assert resumed.reward_optim.param_groups[0]["lr"] == pytest.approx(logged[-1]) and logged[-1] < 0.15e-2
    assert {float(line.split(",")[1]) for line in (scalars / "sac_lr.csv").read_text().split()} == {resumed.cfg.lr}
    with pytest.raises(ValueError, match=r"num_iters: 4 there, 6 now.*learning-rate schedule's curve"):
        make(parts, tmp_path / "rcos", reward_lr_schedule="cosine", reward_lr=1e-2, num_iters=6)
    with pytest.raises(ValueError, match="unknown reward_lr_schedule 'linear'"):
        make(parts, tmp_path / "bad", reward_lr_schedule="linear")


def test_cosine_lr_schedule_follows_the_budget(parts, tmp_path):
    """``lr_schedule="cosine"``: each iteration's SAC learning rate is ``lr · lr_factor`` of the configured budget
    (logged as ``sac_lr``), on the same curve after a resume; the budget of such a run cannot be changed on resume;
    an unknown schedule is refused by name."""
    from torchrl_mlirl.optim import lr_factor

    tr = make(parts, tmp_path / "cos", lr_schedule="cosine", lr_final_fraction=0.1, num_iters=4)
    tr.train(num_iters=2)  # a shorter call does not move the curve: it is the config's budget that sets it
    tr.close()
    lr = tr.cfg.lr
    assert tr.sac_optim.param_groups[0]["lr"] == pytest.approx(lr * (0.1 + 0.9 * 0.5 * (1 + math.cos(math.pi / 4))))
    resumed = make(parts, tmp_path / "cos", lr_schedule="cosine", lr_final_fraction=0.1, num_iters=4)
    resumed.train()
    resumed.close()
    logged = [float(line.split(",")[1]) for line in
              (tmp_path / "cos" / "mlirl" / "scalars" / "sac_lr.csv").read_text().split()]
    assert logged == pytest.approx([lr * lr_factor("cosine", i, 4, 0.1) for i in range(4)])
    assert logged[-1] < 0.3 * lr and all(a > b for a, b in zip(logged, logged[1:]))
    with pytest.raises(ValueError, match=r"num_iters: 4 there, 6 now.*learning-rate schedule's curve"):
        make(parts, tmp_path / "cos", lr_schedule="cosine", lr_final_fraction=0.1, num_iters=6)
    with pytest.raises(ValueError, match="unknown lr_schedule 'linear'"):
        make(parts, tmp_path / "bad", lr_schedule="linear")
    constant = make(parts, tmp_path / "const", num_iters=1)
    constant.run_iteration()
    constant.close()
    assert constant.sac_optim.param_groups[0]["lr"] == lr
