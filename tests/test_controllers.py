import json
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from torchrl_mlirl.data.build import controller_dataset
from torchrl_mlirl.data.controllers import augmented_random_search, linearize, lqr_controller, lqr_gain
from torchrl_mlirl.tasks import make_gym

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "scripts"))


def test_lqr_gain_stabilises_an_unstable_system():
    A = np.array([[1.1, 0.1], [0.0, 1.05]])  # both modes unstable
    B = np.array([[0.0], [0.1]])
    K = lqr_gain(A, B, np.eye(2), np.eye(1))
    assert np.abs(np.linalg.eigvals(A)).max() > 1 > np.abs(np.linalg.eigvals(A - B @ K)).max()


def test_lqr_balances_the_double_pendulum():
    A, B = linearize("InvertedDoublePendulum-v5")
    assert A.shape == (6, 6) and B.shape == (6, 1) and np.abs(np.linalg.eigvals(A)).max() > 1  # upright: unstable
    act, env = lqr_controller("InvertedDoublePendulum-v5"), make_gym("InvertedDoublePendulum-v5")
    obs, _ = env.reset(seed=3)
    for _ in range(300):
        obs, _, term, _, _ = env.step(act(obs))
        assert not term
    env.reset(seed=3)
    for _ in range(300):  # uncontrolled, it falls
        _, _, term, _, _ = env.step(np.zeros(1, np.float32))
        if term:
            break
    assert term
    with pytest.raises(ValueError, match="Hopper-v5"):
        lqr_controller("Hopper-v5")


def test_controller_dataset_is_seeded_and_valid():
    act = lqr_controller("InvertedDoublePendulum-v5")
    a = controller_dataset("InvertedDoublePendulum-v5", act, ((0.1, 120), (0.5, 80)), 50, seed=1)
    b = controller_dataset("InvertedDoublePendulum-v5", act, ((0.1, 120), (0.5, 80)), 50, seed=1)
    assert a.shape == (250,) and torch.equal(a["action"], b["action"])
    assert a["action"].abs().max() <= 1 and bool(a["next", "terminated"].any())  # noise 0.5 and random fall
    c = controller_dataset("InvertedDoublePendulum-v5", act, ((0.1, 120), (0.5, 80)), 50, seed=2)
    assert not torch.equal(a["action"], c["action"])


def test_build_control_data_writes_what_train_mlirl_reads(tmp_path, capsys):
    import build_control_data

    from torchrl_mlirl.data import ExpertDemos, load_transitions

    out = tmp_path / "idp"
    args = ["--env-id", "InvertedDoublePendulum-v5", "--out", str(out), "--noise", "0.1:300", "0.5:100",
            "--random-size", "100", "--demos", "3"]
    assert build_control_data.main(args) == 0
    assert "--demos " + str(out / "demos") in capsys.readouterr().out
    report = json.loads((out / "build.json").read_text())
    assert report["transitions"] == 500 and report["demo_lengths"] == [1000, 1000, 1000]
    assert min(report["demo_returns"]) > 9000  # the LQR holds the pendulum up for the whole episode
    data = load_transitions(str(out / "dataset"))
    assert data.shape == (500,)
    demos = ExpertDemos.from_source(str(out / "demos"), "inverteddoublependulum_v5", 3)
    assert demos.num_trajectories == 3 and demos.mean_return == pytest.approx(np.mean(report["demo_returns"]))
    assert build_control_data.main(args) == 0 and "already holds a build" in capsys.readouterr().out
    with pytest.raises(SystemExit, match="NOISE:SIZE"):
        build_control_data.main([*args[:4], "--noise", "0.1", "--overwrite"])


def test_augmented_random_search_finds_a_swimmer_gait():
    pi, curve = augmented_random_search("Swimmer-v5", iterations=8, seed=0, progress=False)
    assert len(curve) == 8 and curve[-1] > 100 > curve[0]  # the zero gain drifts: about -10 over 1000 steps
    env = make_gym("Swimmer-v5")  # the returned policy (frozen normalisation) is the one the curve scored
    obs, _ = env.reset(seed=2**31)
    ret = 0.0
    for _ in range(1000):
        obs, r, *_ = env.step(pi(obs))
        ret += r
    assert ret == pytest.approx(curve[-1])
    a, _ = augmented_random_search("Swimmer-v5", iterations=2, horizon=50, seed=3, progress=False)
    b, _ = augmented_random_search("Swimmer-v5", iterations=2, horizon=50, seed=3, progress=False)
    c, _ = augmented_random_search("Swimmer-v5", iterations=2, horizon=50, seed=4, progress=False)
    assert np.array_equal(a.M, b.M) and np.array_equal(a.std, b.std) and not np.array_equal(a.M, c.M)
    with pytest.raises(ValueError, match="top=5"):
        augmented_random_search("Swimmer-v5", directions=4, top=5)


def test_build_control_data_with_ars_saves_the_demonstrator(tmp_path):
    import build_control_data

    out = tmp_path / "swimmer"
    assert build_control_data.main(["--env-id", "Swimmer-v5", "--controller", "ars", "--ars-iterations", "2",
                                     "--out", str(out), "--noise", "0.1:200", "--random-size", "100",
                                     "--demos", "2"]) == 0
    report = json.loads((out / "build.json").read_text())
    assert report["controller"] == "ars" and len(report["ars_curve"]) == 2 and report["terminal_rows"] == 0
    saved = np.load(out / "demonstrator.npz")
    assert saved["M"].shape == (2, 8) and saved["mean"].shape == saved["std"].shape == (8,)
