"""Bad inputs fail early with an error naming the problem (issue #19): cut dataset files, actions outside
[-1, 1], empty demo requests and demos, wrong dtypes at the trainer's entry."""

import re
import sys
from pathlib import Path

import pytest
import torch

from torchrl_mlirl.config import load_config
from torchrl_mlirl.data import ExpertDemos
from torchrl_mlirl.data.build import write_dataset
from torchrl_mlirl.data.datasets import load_transitions, validate_transitions
from torchrl_mlirl.modules import GaussianEnsemble
from torchrl_mlirl.trainers import MLIRLTrainer

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "scripts"))

TINY = {"num_members": 3, "num_elites": 2, "horizon": 4, "rollout_batch": 64, "batch_size": 64,
        "num_iters": 2, "num_cells": (32, 32), "reward_hidden": (32, 32), "logger": "csv"}


def snapshot(folder: Path) -> dict:
    """Size, bytes and mtime of every file under ``folder``."""
    files = sorted(p for p in folder.rglob("*") if p.is_file())
    return {p: (p.stat().st_size, p.read_bytes(), p.stat().st_mtime_ns) for p in files}


# ------------------------------------------------------------------------------------ 1: cut files
@pytest.mark.parametrize("name", ["observation", "next/done"])
def test_truncated_dataset_file_is_refused_and_left_unchanged(hopper_random, tmp_path, name):
    ds = tmp_path / "ds"
    write_dataset(hopper_random[:200], ds, {"task": "hopper"})
    before = snapshot(ds)
    back = load_transitions(ds, task="hopper")  # a normal load writes nothing
    assert torch.equal(back["observation"], hopper_random[:200]["observation"])
    assert snapshot(ds) == before
    file = ds / "data" / f"{name}.memmap"
    full = file.stat().st_size
    with open(file, "r+b") as f:
        f.truncate(full // 2)
    cut = file.read_bytes()
    msg = rf"{re.escape(str(file))} should hold {full} bytes .* but it holds {full // 2} bytes: .*truncated"
    with pytest.raises(ValueError, match=msg):
        load_transitions(ds, task="hopper")
    assert file.stat().st_size == full // 2 and file.read_bytes() == cut  # the failed load did not grow it


# --------------------------------------------------------------------------------- 3: action range
def test_actions_outside_the_unit_box_are_refused(hopper_random, tmp_path):
    td = hopper_random[:200].clone()
    td["action"] = td["action"] * 5
    lo, hi = float(td["action"].min()), float(td["action"].max())
    msg = rf"actions lie in \[{lo:.4g}, {hi:.4g}\], but the policy's actions lie in \[-1, 1\] .*rescale"
    with pytest.raises(ValueError, match=msg):
        validate_transitions(td, task="hopper")
    write_dataset(td, tmp_path / "ds", {"task": "hopper"})
    with pytest.raises(ValueError, match=msg):
        load_transitions(tmp_path / "ds", task="hopper")
    ok = hopper_random[:200].clone()
    ok["action"][0, 0] = 1 + 5e-5  # float round-off is tolerated
    validate_transitions(ok, task="hopper")


# -------------------------------------------------------------------------------- 4: demo requests
def test_num_demos_below_one_exits_before_any_rollout(hopper_random, tmp_path, monkeypatch):
    import train_mlirl

    def no_rollout(*args, **kwargs):
        raise AssertionError("rolled out expert demos")

    monkeypatch.setattr(ExpertDemos, "from_expert", no_rollout)
    ExpertDemos.from_transitions(hopper_random, num_trajectories=4).save(tmp_path / "demos.pt")
    for n, source in (("0", ["--demos", str(tmp_path / "demos.pt")]), ("0", ["--experts", str(tmp_path)]),
                      ("-2", ["--experts", str(tmp_path)])):
        a = train_mlirl.build_parser().parse_args(["--task", "hopper", "--num-demos", n, *source])
        with pytest.raises(SystemExit, match=f"--num-demos must be at least 1, got {n}"):
            train_mlirl.load_demos(a)


def test_from_transitions_refuses_zero_or_negative_counts(hopper_random):
    for n in (0, -1):
        with pytest.raises(ValueError, match=f"num_trajectories must be at least 1 .*got {n}"):
            ExpertDemos.from_transitions(hopper_random, n)


def test_demos_without_transitions_are_refused(hopper_random, tmp_path):
    demos = ExpertDemos.from_transitions(hopper_random, num_trajectories=2)
    args = (demos.returns, demos.terminated, demos.seeds)
    with pytest.raises(ValueError, match=r"demos hold no transitions \(data \(2, 0\)\)"):
        ExpertDemos(demos.data[:, :0], torch.zeros(2, dtype=torch.long), *args)
    with pytest.raises(ValueError, match=r"demos hold no transitions \(data \(0, "):
        ExpertDemos(demos.data[:0], *(v[:0] for v in (demos.lengths, *args)))
    # one zero-length trajectory, also from a saved file
    data, lengths = demos.data.clone(), demos.lengths.clone()
    data["mask"][1] = False
    lengths[1] = 0
    with pytest.raises(ValueError, match=r"demo trajectories \[1\] have zero length"):
        ExpertDemos(data, lengths, *args)
    demos.save(tmp_path / "d.pt")
    ck = torch.load(tmp_path / "d.pt", weights_only=True)
    ck["data"]["mask"][1] = False
    ck["lengths"][1] = 0
    torch.save(ck, tmp_path / "d.pt")
    with pytest.raises(ValueError, match=r"demo trajectories \[1\] have zero length"):
        ExpertDemos.load(tmp_path / "d.pt")
    ep = hopper_random[:50]
    with pytest.raises(ValueError, match=r"episodes \[1\] have zero length"):
        ExpertDemos.from_episodes([ep, ep[:0]])


# --------------------------------------------------------------------------------------- 9: dtypes
def test_trainer_entry_checks_dtypes(hopper_random, tmp_path):
    data = hopper_random[:1000]
    demos = ExpertDemos.from_transitions(hopper_random, num_trajectories=2)
    wm = GaussianEnsemble(11, 3, num_members=3, num_elites=2, hidden=(32, 32))
    cfg = load_config("hopper", "medium-expert", overrides=TINY)
    f64 = data.clone()
    f64["observation"] = f64["observation"].double()
    with pytest.raises(ValueError, match=r"observation is torch.float64, but float32 is expected: .*\.float"):
        MLIRLTrainer(cfg, f64, demos, wm, tmp_path / "a")
    fterm = data.clone()
    fterm["next", "terminated"] = fterm["next", "terminated"].float()
    with pytest.raises(ValueError, match=r"\('next', 'terminated'\) is torch.float32, but bool is expected: "
                                         r".*\.bool\(\)"):
        MLIRLTrainer(cfg, fterm, demos, wm, tmp_path / "b")
    # the loader still converts on load
    write_dataset(f64, tmp_path / "ds", {"task": "hopper"})
    assert load_transitions(tmp_path / "ds", task="hopper")["observation"].dtype == torch.float32
