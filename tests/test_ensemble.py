import pytest
import torch

from torchrl_mlirl.modules import FitConfig, GaussianEnsemble


def small(**kw):
    return GaussianEnsemble(11, 3, num_members=4, num_elites=2, hidden=(128, 128), **kw)


@pytest.fixture(scope="module")
def fitted(hopper_random):
    torch.manual_seed(0)
    model = small()
    report = model.fit(hopper_random, FitConfig(max_epochs=25, progress=False, seed=0))
    return model, report


def test_members_are_a_leading_parameter_dim():
    model = GaussianEnsemble(11, 3, num_members=7, num_elites=5)
    shapes = [p.shape for n, p in model.named_parameters() if n.endswith("weight")]
    assert shapes[0] == (7, 14, 200) and shapes[-1] == (7, 200, 11)
    assert not any(isinstance(m, torch.nn.ModuleList) and len(m) == 7 for m in model.modules())


def test_fits_mujoco_dynamics_well_below_target_variance(fitted):
    model, report = fitted
    assert report.holdout_size == 1200 and report.train_size == 4800
    # Predicting the mean Δs would score the target variance; a learned model must be far below it.
    assert max(report.holdout_mse) < 0.3 * report.target_variance, (report.holdout_mse, report.target_variance)


def test_elites_are_lowest_holdout_members(fitted):
    model, report = fitted
    mse = torch.tensor(report.holdout_mse)
    assert sorted(report.elites) == sorted(torch.argsort(mse)[:2].tolist())
    assert model.elites.tolist() == report.elites


def test_sample_step_uses_only_elites_and_shapes(fitted):
    model, _ = fitted
    obs, act = torch.randn(500, 11), torch.rand(500, 3) * 2 - 1
    out = model.sample_step(obs, act, generator=torch.Generator().manual_seed(0))
    assert set(out["member"].unique().tolist()) <= set(model.elites.tolist())
    assert out["member_loc"].shape == (4, 500, 11) and out["member_scale"].shape == (4, 500, 11)
    rows = torch.arange(500)
    assert torch.equal(out["next_observation"], out["member_sample"][out["member"], rows])


def test_per_member_inputs_match_shared_inputs():
    model = small()
    obs, act = torch.randn(6, 11), torch.randn(6, 3)
    m1, v1 = model(obs, act)
    m2, v2 = model(obs.expand(4, 6, 11), act.expand(4, 6, 3))
    assert torch.allclose(m1, m2) and torch.allclose(v1, v2)
    with pytest.raises(ValueError, match="expected observation"):
        model(torch.randn(6, 10), act)


def test_logvar_is_softly_bounded():
    model = small()
    with torch.no_grad():
        model.logvar_head.bias.fill_(100.0)
    _, lv = model(torch.randn(3, 11), torch.randn(3, 3))
    assert (lv <= model.max_logvar + 1e-3).all()  # softplus clamp: within ~e^-10 of the bound


def test_save_load_identical_predictions(fitted, tmp_path):
    model, _ = fitted
    model.save(tmp_path / "m.pt", note="x")
    ck = torch.load(tmp_path / "m.pt", weights_only=True)
    assert ck["extra"]["note"] == "x"
    loaded = GaussianEnsemble.load(tmp_path / "m.pt")
    obs, act = torch.randn(32, 11), torch.randn(32, 3)
    assert torch.equal(model(obs, act)[0], loaded(obs, act)[0])
    assert torch.equal(model.elites, loaded.elites)
    a = model.sample_step(obs, act, generator=torch.Generator().manual_seed(3))
    b = loaded.sample_step(obs, act, generator=torch.Generator().manual_seed(3))
    assert torch.equal(a["next_observation"], b["next_observation"])
    # the fingerprint names the weights: equal after a round trip, different after any change, even a buffer's
    assert loaded.fingerprint() == model.fingerprint()
    with torch.no_grad():
        loaded.input_std[0] += 1e-6
    assert loaded.fingerprint() != model.fingerprint()


def test_nan_in_data_gives_clear_error(hopper_random):
    td = hopper_random[:500].clone()
    td["next", "observation"][7, 2] = float("nan")
    td["observation"][11, 0] = float("inf")
    with pytest.raises(ValueError, match=r"2 transitions hold NaN/inf.*\[7, 11\]"):
        small().fit(td, FitConfig(max_epochs=1, progress=False))


def test_missing_keys_and_wrong_dims(hopper_random):
    with pytest.raises(ValueError, match="lack keys"):
        small().fit(hopper_random[:100].exclude(("next", "observation")), FitConfig(progress=False))
    with pytest.raises(ValueError, match="obs dim"):
        GaussianEnsemble(12, 3, 2, 1, (8,)).fit(hopper_random[:100], FitConfig(progress=False))


def test_non_finite_loss_stops_and_keeps_weights(hopper_random):
    td = hopper_random[:600].clone()
    td["next", "observation"] = td["next", "observation"] * 1e22  # finite data, overflowing loss
    model = small()
    before = {k: v.clone() for k, v in model.state_dict().items()}
    with pytest.raises(FloatingPointError, match="best weights so far were restored"):
        model.fit(td, FitConfig(max_epochs=2, progress=False))
    for k, v in model.state_dict().items():
        if k.startswith(("layers", "mean_head", "logvar_head")):
            assert torch.equal(v, before[k]), k
        assert torch.isfinite(v).all()


def test_bf16_fit_matches_float32_quality_and_keeps_float32_state(hopper_random, fitted):
    _, ref = fitted
    torch.manual_seed(0)
    model = small()
    report = model.fit(hopper_random, FitConfig(max_epochs=25, progress=False, seed=0, bf16=True))
    assert all(p.dtype == torch.float32 for p in model.parameters())
    mean, logvar = model(hopper_random["observation"][:5], hopper_random["action"][:5])
    assert mean.dtype == logvar.dtype == torch.float32
    # same seed, split and batches as the float32 fixture: the same quality up to bf16 noise
    assert max(report.holdout_mse) < 0.3 * report.target_variance
    assert min(report.holdout_mse) < 1.5 * min(ref.holdout_mse), (report.holdout_mse, ref.holdout_mse)


def test_resume_mid_fit_equals_uninterrupted(hopper_random, tmp_path):
    td = hopper_random[:1500]
    torch.manual_seed(1)
    ref = small()
    init = {k: v.clone() for k, v in ref.state_dict().items()}
    r_ref = ref.fit(td, FitConfig(max_epochs=4, patience=100, progress=False, seed=2))

    ck = str(tmp_path / "fit.pt")
    part = small()
    part.load_state_dict(init)
    part.fit(td, FitConfig(max_epochs=2, patience=100, progress=False, seed=2, checkpoint_path=ck))
    resumed = small()  # fresh process: weights come from the checkpoint
    r_res = resumed.fit(td, FitConfig(max_epochs=4, patience=100, progress=False, seed=2, checkpoint_path=ck))
    assert r_res.epochs == 4 and len(r_res.history) == 4
    assert r_res.holdout_mse == pytest.approx(r_ref.holdout_mse, rel=1e-6)
    for k, v in ref.state_dict().items():
        assert torch.allclose(v, resumed.state_dict()[k], atol=1e-6), k
    with pytest.raises(ValueError, match="past max_epochs=3"):  # a 4-epoch state is not a 3-epoch fit
        small().fit(td, FitConfig(max_epochs=3, patience=100, progress=False, seed=2, checkpoint_path=ck))


def test_early_stopping_on_plateau(hopper_random):
    model = small()
    report = model.fit(hopper_random[:800], FitConfig(max_epochs=500, patience=2, improvement=0.5, progress=False))
    assert report.epochs < 500


def test_predict_gives_member_next_state_mean_and_variance(fitted):
    model, _ = fitted
    obs, act = torch.randn(9, 11), torch.rand(9, 3) * 2 - 1
    mean, var = model.predict(obs, act)
    dmean, logvar = model(obs, act)
    assert mean.shape == var.shape == (4, 9, 11)
    assert torch.allclose(mean, obs + dmean) and torch.allclose(var, logvar.exp())


def test_chosen_member_only_step_matches_the_full_ensemble(fitted):
    model, _ = fitted
    obs, act = torch.randn(300, 11) * 0.1 + 1.0, torch.rand(300, 3) * 2 - 1
    member = model.elites[torch.randint(model.num_elites, (300,))]
    mean, logvar = model.forward_members(obs, act, member)
    full_mean, full_logvar = model(obs, act)
    rows = torch.arange(300)
    assert torch.allclose(mean, full_mean[member, rows], atol=1e-5)
    assert torch.allclose(logvar, full_logvar[member, rows], atol=1e-5)
    g1, g2 = torch.Generator().manual_seed(3), torch.Generator().manual_seed(3)
    fast = model.sample_step(obs, act, generator=g1, all_members=False)
    assert set(fast) == {"next_observation", "member"} and torch.isin(fast["member"], model.elites).all()
    # the same conditional distribution: s' − (s + μ_member) is N(0, σ²_member) in both paths
    full = model.sample_step(obs, act, generator=g2)
    for out in (fast, full):
        m = out["member"]
        z = (out["next_observation"] - obs - full_mean[m, rows, :11]) / (0.5 * full_logvar[m, rows, :11]).exp()
        assert abs(z.mean()) < 0.1 and abs(z.std() - 1) < 0.1
