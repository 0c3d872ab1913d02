"""The learned termination (issue #18): ``TerminationPredictor``, ``MLIRLConfig.termination`` and its use in
the trainer, the model env and ``scripts/train_mlirl.py``."""

import copy
import functools
import sys
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict

from torchrl_mlirl.config import MLIRLConfig, load_config
from torchrl_mlirl.envs import EnsembleModelEnv
from torchrl_mlirl.envs.termination import hopper_termination, never_termination
from torchrl_mlirl.modules import (
    TerminationFitConfig,
    TerminationPredictor,
    predictor_path,
    resolve_termination,
)
from torchrl_mlirl.modules.termination import best_f1_threshold, binary_scores, termination_name
from torchrl_mlirl.trainers import MLIRLTrainer

ROOT = Path(__file__).resolve().parents[1]
QUICK = TerminationFitConfig(seed=0, batch_size=128, eval_every=200, max_steps=5000)
"""A fit sized for 4500 transitions (the default, up to 20k steps of 512, is sized for datasets of ~250k)."""


@pytest.fixture(scope="module")
def fitted(hopper_random):
    """A predictor fitted on the first 4500 random Hopper transitions (the last 1500 are never seen)."""
    pred = TerminationPredictor(11)
    report = pred.fit(hopper_random[:4500], QUICK)
    return pred, report


def test_predictor_learns_the_hopper_termination(hopper_random, fitted):
    pred, report = fitted
    test = hopper_random[4500:]
    flags = test["next", "terminated"]
    assert int(flags.sum()) >= 40  # enough terminal rows for the scores to mean something
    precision, recall, _ = binary_scores(pred(test["next", "observation"]), flags)
    assert precision > 0.9 and recall > 0.9, (precision, recall)
    # the report: holdout scores at the chosen (max-F1) threshold, the one the predictor applies
    assert report.positives == int(hopper_random[:4500]["next", "terminated"].sum())
    assert report.holdout_positives > 0 and 0 < report.steps <= QUICK.max_steps and report.epochs > 0
    assert report.f1 > 0.8 and pred.threshold.item() == pytest.approx(report.threshold)
    assert report.train_size + report.holdout_size == 4500
    assert pred.report["f1"] == report.f1
    # the same seed gives the same fit
    short = TerminationFitConfig(seed=3, max_steps=100, eval_every=50)
    a, b = (TerminationPredictor(11).fit(hopper_random[:4500], short) for _ in range(2))
    assert (a.threshold, a.holdout_loss, a.steps) == (b.threshold, b.holdout_loss, 100)


def test_faces_terminate_beyond_the_data_where_the_classifier_does_not(hopper_random, fitted):
    pred, report = fitted
    # the random Hopper falls backwards: the angle's low side is a face at the non-terminal rows' lowest angle
    # (-0.2 in the env), found with the rows that cross it
    train = hopper_random[:4500]
    healthy = train["next", "observation"][~train["next", "terminated"].reshape(-1)]
    low = {f["coordinate"]: f for f in report.faces if f["side"] == "low"}
    assert 1 in low and low[1]["terminals_beyond"] > 50 and -0.2 <= low[1]["bound"] < -0.19
    assert low[1]["bound"] >= healthy[:, 1].min().item()  # the bound comes from the train split only
    assert pred.face_low[1].item() == low[1]["bound"]
    # far beyond the data, where a classifier has never seen a state: the face still terminates
    state = healthy[:1].clone()
    fallen = state.clone()
    fallen[0, 1] = -1.5
    blind = copy.deepcopy(pred)  # the same predictor without its classifier
    blind.threshold.fill_(float("inf"))
    assert not blind(state).item() and blind(fallen).item()
    # without faces: none are set, none reported, and the cache key drops the face fields
    plain = TerminationPredictor(11)
    rep = plain.fit(train, TerminationFitConfig(seed=0, max_steps=100, faces=False))
    assert rep.faces == [] and torch.isinf(plain.face_low).all() and torch.isinf(plain.face_high).all()
    refit = copy.deepcopy(pred)  # a refit without faces drops those of the earlier fit
    refit.fit(train, TerminationFitConfig(seed=0, max_steps=100, faces=False))
    assert torch.isinf(refit.face_low).all() and refit.report["faces"] == []
    with pytest.raises(ValueError, match="face_min_terminals must be >= 1"):
        plain.fit(train, TerminationFitConfig(face_min_terminals=0))
    assert "faces" not in TerminationFitConfig(faces=False).cache_key()
    assert TerminationFitConfig().cache_key()["faces"] is True


def test_output_contract_shapes_dtypes_and_non_finite(fitted):
    pred, _ = fitted
    for shape in [(7, 11), (3, 5, 11), (11,)]:
        out = pred(torch.randn(*shape) * 0.1 + torch.tensor([1.25] + [0.0] * 10))
        assert out.shape == (*shape[:-1], 1) and out.dtype == torch.bool
    obs = torch.zeros(4, 11)
    obs[:, 0] = 1.25
    obs[1, 3], obs[2, 0], obs[3, 5] = float("nan"), float("inf"), -float("inf")
    assert pred(obs).squeeze(-1).tolist() == [False, True, True, True]
    # an unfitted predictor terminates non-finite states only; a wrong size is refused
    fresh = TerminationPredictor(11)
    assert fresh(obs).squeeze(-1).tolist() == [False, True, True, True]
    assert not fresh(torch.randn(50, 11)).any()
    with pytest.raises(ValueError, match=r"next_obs \[..., 11\]"):
        pred(torch.zeros(2, 17))
    # (s, a, s') inputs: a constructor flag; called with s' alone it says what it needs
    tr = TerminationPredictor(11, act_dim=3, transition_inputs=True)
    assert tr(torch.zeros(2, 11), obs=torch.zeros(2, 11), action=torch.zeros(2, 3)).shape == (2, 1)
    with pytest.raises(ValueError, match="next_obs, obs and action"):
        tr(torch.zeros(2, 11))


def test_transition_inputs_fit(hopper_random):
    pred = TerminationPredictor(11, act_dim=3, transition_inputs=True)
    report = pred.fit(hopper_random[:3000], TerminationFitConfig(seed=0, max_steps=100))
    assert report.steps == 100 and report.positives > 0
    out = pred(hopper_random[3000:]["next", "observation"], obs=hopper_random[3000:]["observation"],
               action=hopper_random[3000:]["action"])
    assert out.shape == (3000, 1) and out.dtype == torch.bool


def test_fit_refuses_data_without_both_classes():
    nxt = torch.randn(100, 4)
    data = TensorDict({"next": {"observation": nxt, "terminated": torch.zeros(100, 1, dtype=torch.bool)}},
                      batch_size=[100])
    with pytest.raises(ValueError, match=r"at least 2 terminal.*got 0 and 100 \(use termination 'never'\)"):
        TerminationPredictor(4).fit(data)
    with pytest.raises(ValueError, match=r"lack keys \[\('next', 'terminated'\)\]"):
        TerminationPredictor(4).fit(data.exclude(("next", "terminated")))


def test_best_f1_threshold_keeps_ties_together():
    logits = torch.tensor([2.0, 1.0, 1.0, 0.0])
    thr, (p, r, _) = best_f1_threshold(logits, torch.tensor([True, True, False, False]))
    assert thr == pytest.approx(0.5) and (p, r) == (pytest.approx(2 / 3), 1.0)


def test_save_load_round_trip(fitted, hopper_random, tmp_path):
    pred, report = fitted
    path = tmp_path / "term.pt"
    pred.save(path, note="x")
    raw = torch.load(path, weights_only=True)  # plain tensors, numbers, strings: loads with weights_only
    assert raw["config"]["obs_dim"] == 11 and raw["extra"] == {"note": "x"}
    loaded = TerminationPredictor.load(path)
    obs = hopper_random["next", "observation"]
    assert torch.equal(loaded(obs), pred(obs)) and torch.equal(loaded.logits(obs), pred.logits(obs))
    assert loaded.threshold.item() == report.threshold and loaded.report == pred.report
    assert torch.equal(loaded.face_low, pred.face_low) and torch.equal(loaded.face_high, pred.face_high)
    # a file written before faces existed (no face buffers) loads with none
    raw["state_dict"] = {k: v for k, v in raw["state_dict"].items() if not k.startswith("face_")}
    torch.save(raw, path)
    old = TerminationPredictor.load(path)
    assert torch.isinf(old.face_low).all() and torch.equal(old.logits(obs), pred.logits(obs))


def test_config_field_and_its_resolution(hopper_random, tmp_path, capsys):
    assert MLIRLConfig().termination is None
    cfg = load_config("hopper", "medium-expert", overrides={"termination": "learned"})
    assert cfg.termination == "learned"
    # None: the task's own; "never"/"none": no termination; a registered name
    assert resolve_termination(None, "hopper") is hopper_termination
    assert resolve_termination("never", "hopper") is never_termination
    assert resolve_termination("none", "hopper") is never_termination
    assert resolve_termination("walker2d", "hopper").__name__ == "walker2d_termination"
    assert termination_name(None, "InvertedDoublePendulum-v5") == "learned"  # a derived task's default
    with pytest.raises(ValueError, match="unknown termination 'bogus'"):
        resolve_termination("bogus", "hopper")
    # "learned" without a predictor or data: a clear error
    with pytest.raises(ValueError, match="needs a fitted TerminationPredictor"):
        resolve_termination("learned", "hopper")
    # "learned" with data: fitted and cached; the second call reads the file
    data = hopper_random[:3000]
    path = predictor_path(tmp_path, "hopper-random", "data/hopper", seed=0)
    assert path != predictor_path(tmp_path, "hopper-random", "data/hopper", seed=1)
    assert path != predictor_path(tmp_path, "hopper-random", "data/hopper", 0, hidden=(128, 128))
    lines = []
    fit = TerminationFitConfig(max_steps=100)
    pred = resolve_termination("learned", "hopper", data, path=path, fit=fit, log=lines.append)
    assert isinstance(pred, TerminationPredictor) and path.exists() and "fitted" in lines[-1]
    again = resolve_termination("learned", "hopper", data, path=path, fit=fit, log=lines.append)
    assert "reusing" in lines[-1] and torch.equal(again.logits(data["next", "observation"]),
                                                  pred.logits(data["next", "observation"]))
    assert resolve_termination("learned", "hopper", predictor=pred) is pred
    # a dataset without terminal rows: never, said in one printed line
    calm = data.clone()
    calm["next", "terminated"].zero_()
    assert resolve_termination("learned", "hopper", calm) is never_termination
    out = capsys.readouterr().out
    assert out.count("\n") == 1 and "no terminal transitions: using 'never'" in out


TINY = {"num_members": 3, "num_elites": 2, "horizon": 4, "rollout_batch": 64, "model_retain_iters": 2,
        "sac_updates_per_iter": 4, "batch_size": 64, "num_iters": 2, "eval_every": 2, "eval_last": 1,
        "eval_episodes": 1, "checkpoint_every": 2, "reward_horizon": 20, "reward_rollouts_per_demo": 2,
        "num_cells": (32, 32), "reward_hidden": (32, 32), "logger": ""}


def test_trainer_uses_the_learned_termination(parts, fitted, tmp_path):
    data, demos, wm = parts
    pred, _ = fitted
    default = MLIRLTrainer(load_config("hopper", "medium-expert", overrides=TINY), data, demos, wm,
                           tmp_path / "d")
    assert default.model_env.base_env.termination_fn is hopper_termination  # None: the task's own
    default.close()
    cfg = load_config("hopper", "medium-expert", overrides={**TINY, "termination": "learned"})
    with pytest.raises(ValueError, match="termination 'learned'.*needs a fitted TerminationPredictor"):
        MLIRLTrainer(cfg, data, demos, wm, tmp_path / "no")
    calls = []

    def counted(next_obs):
        calls.append(next_obs.shape)
        return pred(next_obs)

    tr = MLIRLTrainer(cfg, data, demos, wm, tmp_path / "run", termination_fn=counted)
    assert tr.model_env.base_env.termination_fn is counted and tr.agent_env.termination_fn is counted
    batch = tr.collect()
    assert calls and calls[0] == (cfg.rollout_batch, 11)
    # the rollouts end where the predictor says (or where the model's prediction is invalid)
    nxt = batch["next", "observation"]
    valid = nxt.abs().amax(-1, keepdim=True) <= tr.model_env.base_env.max_abs_state
    assert torch.equal(batch["next", "terminated"] & valid, pred(nxt) & valid)
    summary = tr.train()
    tr.close()
    assert summary["iterations"] == 2 and summary["config"]["termination"] == "learned"
    # the env takes the predictor as its termination callable too
    env = EnsembleModelEnv(wm, data["observation"], [8], termination=pred, uncertainty_kinds=())
    assert env.rollout(3, break_when_any_done=False)["next", "terminated"].dtype == torch.bool


def test_train_mlirl_fits_caches_and_checks_the_learned_termination(hopper_random, tmp_path, capsys,
                                                                     monkeypatch):
    sys.path.insert(0, str(ROOT / "scripts"))
    import train_mlirl

    from torchrl_mlirl.modules import termination as term_module

    short = functools.partial(TerminationFitConfig, max_steps=100)  # the script fits with the defaults
    monkeypatch.setattr(term_module, "TerminationFitConfig", short)

    from torchrl_mlirl.data import ExpertDemos
    from torchrl_mlirl.data.build import write_dataset

    data_dir = tmp_path / "data" / "hopper" / "medium-expert"
    write_dataset(hopper_random[:3000], data_dir, {"task": "hopper"})
    ExpertDemos.from_transitions(hopper_random[3000:], num_trajectories=4).save(tmp_path / "demos.pt")
    tiny = ["num_members=2", "num_elites=1", "model_hidden=[16,16]", "model_max_epochs=1", "horizon=2",
            "rollout_batch=16", "sac_updates_per_iter=2", "batch_size=16", "num_iters=1", "eval_every=1",
            "eval_episodes=1", "reward_horizon=10", "reward_rollouts_per_demo=1", "num_cells=[16,16]",
            "reward_hidden=[16,16]", "logger="]
    args = ["--task", "hopper", "--dataset", str(data_dir), "--demos", str(tmp_path / "demos.pt"),
            "--num-demos", "3", "--heldout-demos", "0"]
    # an unknown name fails at once, before any data is read
    with pytest.raises(SystemExit, match="--set termination: unknown termination 'bogus'"):
        train_mlirl.main([*args, "--workdir", str(tmp_path / "x"), "--set", *tiny, "termination=bogus"])
    assert not (tmp_path / "data" / "hopper" / "world_models").exists()
    learned = ["--set", *tiny, "termination=learned"]
    assert train_mlirl.main([*args, "--workdir", str(tmp_path / "r1"), *learned]) == 0
    out = capsys.readouterr().out
    assert out.index("termination: learned predictor fitted") < out.index("world model:")  # fitted first
    cached = list((tmp_path / "data" / "hopper" / "world_models").glob("hopper-medium-expert-termination-*"))
    assert len(cached) == 1
    assert train_mlirl.main([*args, "--workdir", str(tmp_path / "r2"), *learned]) == 0
    assert f"termination: reusing {cached[0]}" in capsys.readouterr().out
