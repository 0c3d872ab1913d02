"""Failure handling (issue #19): a diverged world-model fit, a broken world model, leftover temporaries of killed
writes, damaged checkpoint files, and runs killed at several points and resumed."""

import io
import os
import pickle
import re
import tempfile
import time

import pytest
import torch
from test_trainer import TINY as TRAINER_TINY
from test_trainer import params

import torchrl_mlirl.trainers.mlirl as mlirl_module
from conftest import killed_at
from torchrl_mlirl.checkpoint import atomic_save, remove_stale_tmp, safe_load
from torchrl_mlirl.config import load_config
from torchrl_mlirl.loggers import log_metrics, make_logger, rewind_logger
from torchrl_mlirl.modules import FitConfig, GaussianEnsemble
from torchrl_mlirl.trainers import MLIRLTrainer

# tests/test_trainer.py's tiny run, on one thread (8 tiny SAC updates take seconds when threads fight over cores)
TINY = {**TRAINER_TINY, "num_threads": 1}


@pytest.fixture(scope="module", autouse=True)
def one_thread():
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def make(parts, workdir, resume=True, world_model=None, **over):
    d, demos, wm = parts
    cfg = load_config("hopper", "medium-expert", overrides={**TINY, **over})
    return MLIRLTrainer(cfg, d, demos, wm if world_model is None else world_model, workdir, eval_expert=d[:500],
                        resume=resume)


def stale_tmp(folder, target):
    """A temporary as ``atomic_save`` names it, left behind as by a ``kill -9`` in the middle of the write."""
    fd, tmp = tempfile.mkstemp(dir=folder, prefix=target + ".", suffix=".tmp")
    os.write(fd, b"PK\x03\x04 half a checkpoint")
    os.close(fd)
    return os.path.basename(tmp)


# ------------------------------------------------------------------------------------------- 5: diverged fit
def test_diverged_fit_restores_the_whole_best_state(hopper_random, monkeypatch):
    """A fit whose loss turns NaN in epoch 2 (weights NaN, log-variance bounds blown up to ∓1e8 as in the report)
    leaves every parameter and buffer as a fit stopped after epoch 2 leaves them, and a model with finite
    outputs."""
    td = hopper_random[:600]  # 480 train rows: 2 batches of 256 per epoch

    def small():
        return GaussianEnsemble(11, 3, num_members=3, num_elites=2, hidden=(32, 32))

    torch.manual_seed(1)
    ref = small()
    init = {k: v.clone() for k, v in ref.state_dict().items()}
    ref.fit(td, FitConfig(max_epochs=2, patience=100, progress=False, seed=2))

    model = small()
    model.load_state_dict(init)
    loss_fn, calls = model.nll_loss, []

    def diverges_in_epoch_2(*args):
        calls.append(1)
        if len(calls) == 6:  # epoch 2, batch 1: after a real optimizer step of that epoch
            with torch.no_grad():
                model.max_logvar.fill_(-1e8)
                model.min_logvar.fill_(1e8)
                model.layers[0].weight[0, 0, 0] = float("nan")
        return loss_fn(*args)

    monkeypatch.setattr(model, "nll_loss", diverges_in_epoch_2)
    with pytest.raises(FloatingPointError, match="became nan at epoch 2, batch 1; the best weights so far were rest"):
        model.fit(td, FitConfig(max_epochs=4, patience=100, progress=False, seed=2))
    expected = ref.state_dict()
    for k, v in model.state_dict().items():
        assert torch.equal(v, expected[k]), k
    obs, act = td["observation"][:50], td["action"][:50]
    mean, var = model.predict(obs, act)
    assert torch.isfinite(mean).all() and torch.isfinite(var).all()
    assert torch.isfinite(model.sample_step(obs, act)["next_observation"]).all()


# ------------------------------------------------------------------------------------------- 6: broken world model
def test_nan_world_model_stops_the_trainer(parts, tmp_path):
    """An all-NaN world model stops the first iteration with an error naming the world model and the shares of
    non-finite predictions and of rollouts that ended at once, before any SAC update."""
    nan_model = GaussianEnsemble(11, 3, num_members=3, num_elites=2, hidden=(32, 32))
    nan_model.load_state_dict(parts[2].state_dict())
    with torch.no_grad():
        for p in nan_model.parameters():
            p.fill_(float("nan"))
    tr = make(parts, tmp_path, world_model=nan_model)
    with pytest.raises(RuntimeError, match=r"world model's rollouts are broken at iteration 0: 100% of its "
                                           r"next-observation predictions are NaN/inf and 100% of the rollouts ended"):
        tr.train()
    tr.close()
    assert tr.state["sac_updates"] == 0 and not (tmp_path / "checkpoint.pt").exists()


# ------------------------------------------------------------------------------------------- 7: stale temporaries
def test_trainer_and_fit_remove_stale_temporaries(parts, hopper_random, tmp_path):
    """Starting a trainer deletes the temporaries that killed atomic writes left in its workdir (and only those);
    a fit with ``checkpoint_path`` deletes those in its folder that are older than a minute."""
    work = tmp_path / "run"
    work.mkdir()
    stale = [stale_tmp(work, "checkpoint.pt"), stale_tmp(work, "summary.json")]
    keep = ["notes.tmp", "checkpoint.pt.tmp", "checkpoint.pt.abc.tmp", "checkpoint.pt.abcdefgh.tmp.bak", "a.txt"]
    for name in keep:
        (work / name).write_text("mine")
    make(parts, work).close()
    assert sorted(p.name for p in work.iterdir() if p.is_file()) == sorted(keep)  # stale ones gone, the rest kept
    assert not any((work / name).exists() for name in stale)

    cache = tmp_path / "world_models"
    cache.mkdir()
    old, young = stale_tmp(cache, "m.fit.pt"), stale_tmp(cache, "other.fit.pt")  # young: maybe another run's write
    hour_ago = time.time() - 3600
    os.utime(cache / old, (hour_ago, hour_ago))
    (cache / "notes.tmp").write_text("mine")
    os.utime(cache / "notes.tmp", (hour_ago, hour_ago))
    GaussianEnsemble(11, 3, 2, 1, (8,)).fit(hopper_random[:200], FitConfig(max_epochs=1, progress=False,
                                                                           checkpoint_path=str(cache / "m.fit.pt")))
    assert sorted(os.listdir(cache)) == sorted(["m.fit.pt", young, "notes.tmp"])
    assert remove_stale_tmp(cache) == [cache / young] and remove_stale_tmp(tmp_path / "absent") == []


# ------------------------------------------------------------------------------------------- 8: damaged files
class PickledCode:
    """Not a tensor, number or string: ``weights_only=True`` refuses to unpickle it."""


def test_damaged_checkpoints_name_the_file(parts, hopper_random, tmp_path):
    """Empty and truncated checkpoints give a ValueError that names the file, says it is damaged and what to do;
    pickled code is still refused by ``weights_only=True`` as before, and a missing file is still missing."""
    msg = r"is damaged or truncated \(\d+ bytes[;:] .*so it cannot be loaded.*--no-resume.*delete the file"
    empty = tmp_path / "empty.pt"
    empty.write_bytes(b"")
    with pytest.raises(ValueError, match=re.escape(f"{empty} is damaged or truncated (0 bytes: empty; EOFError")):
        safe_load(empty)

    work = tmp_path / "run"
    tr = make(parts, work)
    tr.save_checkpoint(tr.ckpt_path)  # a real trainer checkpoint (its empty model buffer included)
    tr.close()
    whole = tr.ckpt_path.read_bytes()
    for cut in (len(whole) // 2, 10, len(whole) - 30, len(whole) // 3):  # central directory, header, data...
        tr.ckpt_path.write_bytes(whole[:cut])
        with pytest.raises(ValueError, match=re.escape(str(tr.ckpt_path)) + " " + msg):
            make(parts, work)  # the resume
    kinds = set()
    for cut in range(0, len(whole), max(1, len(whole) // 200)):  # every kind of cut gives the same message
        tr.ckpt_path.write_bytes(whole[:cut])
        with pytest.raises(ValueError, match=msg) as err:
            safe_load(tr.ckpt_path)
        kinds.add(type(err.value.__cause__).__name__)
    assert {"EOFError", "RuntimeError", "OSError"} <= kinds, kinds

    fit_state = tmp_path / "m.fit.pt"

    def small():
        return GaussianEnsemble(11, 3, 2, 1, (8,))

    small().fit(hopper_random[:200], FitConfig(max_epochs=1, progress=False, checkpoint_path=str(fit_state)))
    fit_state.write_bytes(fit_state.read_bytes()[:-100])
    with pytest.raises(ValueError, match=re.escape(str(fit_state)) + " " + msg + r".*fit state \(\*\.fit\.pt\)"):
        small().fit(hopper_random[:200], FitConfig(max_epochs=2, progress=False, checkpoint_path=str(fit_state)))

    code = tmp_path / "code.pt"
    torch.save({"obj": PickledCode()}, code)  # intact, but holds a pickled class: refused, with torch's error
    with pytest.raises(pickle.UnpicklingError, match="Weights only load failed"):
        safe_load(code)
    with pytest.raises(FileNotFoundError):
        safe_load(tmp_path / "absent.pt")


# ------------------------------------------------------------------------------------------- fault injection
def test_runs_killed_in_sac_reward_and_checkpoint_write_resume_exactly(parts, tmp_path, monkeypatch):
    """A run killed in the SAC phase, after a reward update and in the middle of a checkpoint write, resumed from
    its workdir each time, ends bit-identical to an uninterrupted run (parameters, counters, curve)."""
    kw = {"seed": 3, "checkpoint_every": 1}
    ref = make(parts, tmp_path / "ref", **kw)
    s_ref = ref.train()
    ref.close()
    work = tmp_path / "run"

    killed_at(make(parts, work, **kw), 12)  # in the middle of iteration 2

    run = make(parts, work, **kw)
    assert (run.state["iteration"], run.state["sac_updates"]) == (1, 8)
    reward_update = run.reward_update

    def dies_after_reward_update():
        out = reward_update()  # θ has moved, iteration 3 is not done: nothing of it reaches a checkpoint
        if run.state["iteration"] == 2:
            raise KeyboardInterrupt
        return out

    run.reward_update = dies_after_reward_update
    with pytest.raises(KeyboardInterrupt):
        run.train()
    run.close()

    run = make(parts, work, **kw)
    assert (run.state["iteration"], run.state["reward_steps"]) == (2, 2)

    def dies_while_writing(obj, path):
        if run.state["iteration"] < 4:
            return atomic_save(obj, path)
        buf = io.BytesIO()
        torch.save(obj, buf)
        fd, _ = tempfile.mkstemp(dir=os.path.dirname(path), prefix=os.path.basename(path) + ".", suffix=".tmp")
        os.write(fd, buf.getvalue()[: len(buf.getvalue()) // 2])
        os.close(fd)
        raise KeyboardInterrupt  # a kill -9 half-way through: the temporary stays, checkpoint.pt is iteration 3's

    monkeypatch.setattr(mlirl_module, "atomic_save", dies_while_writing)
    with pytest.raises(KeyboardInterrupt):
        run.train()
    run.close()
    monkeypatch.undo()
    assert [n for n in os.listdir(work) if n.endswith(".tmp")]

    run = make(parts, work, **kw)
    assert run.state["iteration"] == 3 and not [n for n in os.listdir(work) if n.endswith(".tmp")]
    s = run.train()
    run.close()
    for a, b in zip(params(ref), params(run), strict=True):
        assert torch.equal(a, b)
    for k in ("iterations", "sac_updates", "reward_steps", "curve"):
        assert s[k] == s_ref[k], k
    assert len(run.model_buffer) == len(ref.model_buffer)
    # the last kill came after iteration 4 was logged: the resume from iteration 3 logs it again, once
    assert csv_logs(work) == csv_logs(tmp_path / "ref")


def csv_logs(workdir):
    """``{file: rows}`` of a run's CSV scalars (only the steps of the wall-clock ones)."""
    out = {}
    for f in sorted((workdir / "mlirl" / "scalars").glob("*.csv")):
        rows = [ln.split(",") for ln in f.read_text().splitlines()]
        out[f.name] = [r[0] for r in rows] if f.name.startswith("time_") else rows
    assert out
    return out


def test_rewind_logger_drops_rows_after_the_checkpoint_and_cut_rows(tmp_path):
    logger = make_logger("csv", str(tmp_path), "run")
    for step in (1, 2, 3):
        log_metrics(logger, {"loss": step / 10, "eval_return": 10.0 * step}, step)
    scalars = tmp_path / "run" / "scalars"
    with open(scalars / "loss.csv", "a") as f:
        f.write("4,0.")  # a kill in the middle of a row
    resumed = make_logger("csv", str(tmp_path), "run")
    rewind_logger(resumed, step=2)
    assert (scalars / "loss.csv").read_text() == "1,0.1\n2,0.2\n"
    assert (scalars / "eval_return.csv").read_text() == "1,10.0\n2,20.0\n"
    log_metrics(resumed, {"loss": 0.3}, 3)
    assert (scalars / "loss.csv").read_text().splitlines()[-1] == "3,0.3"
    rewind_logger(None, 0)  # logging off: nothing to do
