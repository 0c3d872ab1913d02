"""``device``: a run's tensors live where its config says, and its checkpoint resumes on another device.

On a machine with a GPU every test also runs on ``cuda`` (and the cross-device resume for real); on the CPU it
checks the CPU path and the parts of a cross-device resume that the CPU can reach.
"""

import copy

import pytest
import torch
from test_trainer import TINY

from torchrl_mlirl.config import load_config
from torchrl_mlirl.device import resolve_device
from torchrl_mlirl.trainers import BCConfig, BCTrainer, MLIRLTrainer, OfflineILConfig, OfflineILTrainer

DEVICES = ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])


def tensors(obj, path=""):
    """Every tensor in a nested state (dicts, lists, TensorDicts, modules) as ``(path, tensor)``."""
    if isinstance(obj, torch.Tensor):
        yield path, obj
    elif isinstance(obj, torch.nn.Module):
        yield from tensors(obj.state_dict(), path)
    elif hasattr(obj, "items"):
        for k, v in obj.items():
            yield from tensors(v, f"{path}.{k}")
    elif isinstance(obj, (list, tuple)):
        for i, v in enumerate(obj):
            yield from tensors(v, f"{path}[{i}]")


def elsewhere(obj, device) -> list[str]:
    """The paths of ``obj``'s tensors that are not on ``device`` (optimisers' step counters aside)."""
    dev = resolve_device(device)
    return [p for p, t in tensors(obj) if t.device != dev and not p.endswith(".step")]


def make(parts, workdir, **over):
    d, demos, wm = parts
    cfg = load_config("hopper", "medium-expert", overrides={**TINY, **over})
    return MLIRLTrainer(cfg, d, demos, copy.deepcopy(wm), workdir, eval_expert=d[:500])


def test_resolve_device():
    assert resolve_device("cpu") == torch.device("cpu")
    with pytest.raises(ValueError, match="'gpu0' is not a torch device"):
        resolve_device("gpu0")
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="no CUDA GPU"):
            resolve_device("cuda")
    else:
        assert resolve_device("cuda").index is not None  # compares equal to what parameters report


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("method", ["mlirl", "clare"])
def test_a_run_lives_on_its_device(parts, tmp_path, device, method):
    clare = {"clare_batch_size": 128, "clare_threshold": 0.985} if method == "clare" else {}
    tr = make(parts, tmp_path, method=method, num_iters=2, device=device, **clare)
    tr.train()
    tr.close()
    live = {"sac_loss": tr.sac_loss, "reward": tr.reward, "world_model": tr.world_model, "policy": tr.policy,
            "sac_optim": tr.sac_optim.state_dict(), "reward_optim": tr.reward_optim.state_dict(),
            "model_buffer": tr.model_buffer[: len(tr.model_buffer)], "real_buffer": tr.real_buffer[:10],
            "start_states": [tr.model_env.base_env.start_states, tr.agent_env.start_states, tr._reward_starts],
            "eval": [tr.eval_expert, tr.eval_dataset], "clare_data": tr.clare_data}
    assert len(list(tensors(live))) > 50 and elsewhere(live, device) == []
    assert tr.collector.policy is tr.actor  # the collector rolls out the trained actor itself, not a copy
    # the checkpoint as written (no map_location): its networks, optimisers and model buffer on the device
    ck = torch.load(tmp_path / "checkpoint.pt", weights_only=True)
    saved = {k: ck[k] for k in ("sac_loss", "sac_optim", "reward", "reward_optim", "model_buffer")}
    assert len(list(tensors(saved))) > 20 and elsewhere(saved, device) == []
    assert tr.state["history"][-1]["return_mean"] > 0  # scored in the real env (on the CPU)


@pytest.mark.parametrize("device", DEVICES)
def test_the_baselines_live_on_their_device(parts, tmp_path, device):
    d, demos, _ = parts
    small = {"num_steps": 20, "eval_every": 20, "eval_last": 1, "eval_episodes": 1, "batch_size": 32,
             "num_cells": (16,), "logger": "", "device": device}
    bc = BCTrainer(BCConfig(**small), demos, tmp_path / "bc")
    bc.train()
    il = OfflineILTrainer(OfflineILConfig(method="iqlearn", **small), d, demos, tmp_path / "iq")
    il.train()
    for tr in (bc, il):
        assert elsewhere({"loss": tr.loss, "optim": tr.optim.state_dict()}, device) == []
    assert elsewhere([bc.buffer[:5], il.expert_buffer[:5], il.data_buffer[:5]], device) == []


def test_a_checkpoint_from_another_device_resumes(parts, tmp_path):
    """What a checkpoint written on another device holds that this one cannot take as is (here: the model envs'
    generator states of a CUDA run, 16 bytes where a CPU generator's are 5056) reseeds those generators, with a
    warning, and the run goes on; the networks, optimisers and buffers load onto this run's device."""
    from torchrl_mlirl.checkpoint import atomic_save, safe_load

    tr = make(parts, tmp_path, num_iters=2, seed=4)
    tr.train()
    tr.close()
    ck = safe_load(tmp_path / "checkpoint.pt")
    cuda_state = torch.zeros(16, dtype=torch.uint8)  # a CUDA generator's state: seed and offset
    ck["model_env_rng"], ck["agent_env_rng"] = cuda_state, cuda_state.clone()
    ck["config"]["device"] = "cuda"  # written on a GPU: resuming on another device is allowed
    atomic_save(ck, tmp_path / "checkpoint.pt")
    with pytest.warns(UserWarning, match="saved on another device"):
        resumed = make(parts, tmp_path, num_iters=3, seed=4)
    assert resumed.state["iteration"] == 2
    expected = torch.Generator().manual_seed(4 + 2).get_state()  # reseeded from the seed and the iteration
    assert torch.equal(resumed.model_env.base_env.rng.get_state(), expected)
    resumed.train()
    resumed.close()
    assert resumed.state["iteration"] == 3
    for a, b in zip(tr.sac_loss.parameters(), resumed.sac_loss.parameters()):
        assert a.shape == b.shape and not torch.equal(a, b)  # loaded, then trained one more iteration


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA GPU")
def test_saved_on_cuda_resumed_on_cpu_and_back(parts, tmp_path):
    tr = make(parts, tmp_path, num_iters=2, device="cuda")
    tr.train()
    tr.close()
    on_cpu = make(parts, tmp_path, num_iters=3, device="cpu")
    assert on_cpu.state["iteration"] == 2 and elsewhere(on_cpu.sac_loss, "cpu") == []
    on_cpu.train()
    on_cpu.close()
    back = make(parts, tmp_path, num_iters=4, device="cuda")
    back.train()
    back.close()
    assert back.state["iteration"] == 4 and elsewhere(back.sac_loss, "cuda") == []
