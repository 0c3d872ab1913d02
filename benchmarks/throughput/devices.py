#!/usr/bin/env python
"""CPU vs GPU (issue 22), side by side in one process: the hot paths of a run on each device ``--devices`` names.

Per device, median over ``--repeats`` interleaved repeats (HalfCheetah shapes, the library's own modules):

1. SAC updates/s: ``sac_step`` (TorchRL ``SACLoss`` + ``SoftUpdate``, fused Adam) on a fixed minibatch of 256.
2. Ensemble fit samples/s: one ``GaussianEnsemble`` training step (7 members × 4 × 200, Gaussian NLL, Adam) at 256
   samples per member, fp32 and under bf16 autocast.
3. Model-rollout transitions/s: the ``Collector`` over ``EnsembleModelEnv`` + ``LearnedReward`` +
   ``UncertaintyPenalty``, horizon 5, at ``--rollout-batches`` start states.
4. One trainer iteration: ``MLIRLTrainer.run_iteration`` (collection of the first of ``--rollout-batches``,
   sampling and relabelling, SAC updates, the reward phase) at ``--updates`` SAC updates, in SAC updates/s.

The GPU timings synchronise the device before reading the clock. Writes ``<out>.json`` and ``<out>.md`` with the
GPU/CPU ratio of each figure. A device this machine lacks is reported as not measured.

    python benchmarks/throughput/devices.py --devices cpu cuda --out benchmarks/throughput/devices
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).parent))
from throughput import SHAPES, batch, rollout_parts, synthetic_episodes

from torchrl_mlirl.device import resolve_device


def _sync(dev: torch.device) -> None:
    if dev.type == "cuda":
        torch.cuda.synchronize(dev)


def _timed(fn, dev: torch.device) -> float:
    _sync(dev)
    t = time.perf_counter()
    fn()
    _sync(dev)
    return time.perf_counter() - t


def sac_rate(dev: torch.device, steps: int):
    from torchrl.objectives import SACLoss, SoftUpdate

    from torchrl_mlirl.modules import make_qvalue, make_sac_actor
    from torchrl_mlirl.optim import adam
    from torchrl_mlirl.trainers.sac import sac_step

    d, a = SHAPES["halfcheetah"]
    actor, q = make_sac_actor(d, a).to(dev), make_qvalue(d, a).to(dev)
    loss = SACLoss(actor, q, num_qvalue_nets=2, action_spec=actor.spec, delay_qvalue=True)
    loss.make_value_estimator(gamma=0.99)
    loss.to(dev)
    opt, upd, td = adam(loss.parameters(), lr=3e-4), SoftUpdate(loss, tau=0.005), batch(d, a).to(dev)

    def run():
        for _ in range(steps):
            sac_step(loss, opt, upd, td)
    run()  # warm-up
    return lambda: steps / _timed(run, dev)


def fit_rate(dev: torch.device, steps: int, bf16: bool):
    from torchrl_mlirl.modules import GaussianEnsemble
    from torchrl_mlirl.modules.ensemble_fit import FitConfig, ensemble_optimizer

    d, a = SHAPES["halfcheetah"]
    wm = GaussianEnsemble(d, a, num_members=7, num_elites=5).to(dev)
    opt = ensemble_optimizer(wm, FitConfig())
    obs, act, y = (torch.randn(7, 256, d, device=dev), torch.rand(7, 256, a, device=dev),
                   torch.randn(7, 256, d, device=dev))

    def run():
        for _ in range(steps):
            with torch.autocast(dev.type, dtype=torch.bfloat16, enabled=bf16):
                loss = wm.nll_loss(obs, act, y)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
    run()
    return lambda: 7 * 256 * steps / _timed(run, dev)


def rollout_rate(dev: torch.device, starts: int):
    from torchrl.collectors import Collector
    from torchrl.envs import Compose, StepCounter, TransformedEnv
    from torchrl.envs.utils import ExplorationType

    from torchrl_mlirl.envs import EnsembleModelEnv, LearnedReward, UncertaintyPenalty

    d, a = SHAPES["halfcheetah"]
    wm, actor, reward, start_states = rollout_parts(d, a)
    wm, actor, reward = wm.to(dev), actor.to(dev), reward.to(dev)
    env = TransformedEnv(EnsembleModelEnv(wm, start_states, [starts], "never", uncertainty_kinds=("max_aleatoric",),
                                          seed=0, device=dev),
                         Compose(LearnedReward(reward), UncertaintyPenalty("max_aleatoric", 1.0), StepCounter(5)))
    collector = Collector(env, actor, frames_per_batch=starts * 5, total_frames=-1, reset_at_each_iter=True,
                          exploration_type=ExplorationType.RANDOM, device=dev, auto_register_policy_transforms=False)
    it = iter(collector)
    next(it)
    return lambda: starts * 5 / _timed(lambda: next(it), dev), collector


def trainer_rate(dev: torch.device, updates: int, rollout_batch: int, reward_horizon: int, workdir: str):
    from torchrl_mlirl.config import MLIRLConfig
    from torchrl_mlirl.data import ExpertDemos
    from torchrl_mlirl.trainers import MLIRLTrainer

    d, a = SHAPES["halfcheetah"]
    wm, *_ = rollout_parts(d, a)
    demos = ExpertDemos.from_transitions(synthetic_episodes(d, a, 5))
    cfg = MLIRLConfig(task="halfcheetah", dataset_type="benchmark", horizon=5, sac_updates_per_iter=updates,
                      rollout_batch=rollout_batch, reward_horizon=reward_horizon, logger="", eval_every=10**9,
                      checkpoint_every=10**9, device=str(dev))
    tr = MLIRLTrainer(cfg, synthetic_episodes(d, a, 100), demos, wm, workdir, resume=False)
    tr.run_iteration()
    return lambda: updates / _timed(tr.run_iteration, dev), tr


def measure(dev: torch.device, a, workdir: str) -> dict:
    probes = {"sac_updates_per_s": sac_rate(dev, a.steps),
              "fit_samples_per_s": fit_rate(dev, a.steps, bf16=False),
              "fit_samples_per_s_bf16": fit_rate(dev, a.steps, bf16=True)}
    closers = []
    for n in a.rollout_batches:
        probes[f"rollout_transitions_per_s_{n}"], c = rollout_rate(dev, n)
        closers.append(c)
    probes["trainer_updates_per_s"], tr = trainer_rate(dev, a.updates, a.rollout_batches[0], a.reward_horizon,
                                                       workdir)
    closers.append(tr)
    runs = {k: [] for k in probes}
    for _ in range(a.repeats):  # interleaved: a slow spell of the machine hits every probe alike
        for k, probe in probes.items():
            runs[k].append(probe())
    for c in closers:
        (c.close if hasattr(c, "close") else c.shutdown)()
    return {k: statistics.median(v) for k, v in runs.items()} | {"repeats": runs}


def markdown(res: dict) -> str:
    devs = list(res["devices"])
    measured = [r for r in res["devices"].values() if "not_measured" not in r]
    keys = [k for k in (measured[0] if measured else {}) if k != "repeats"]
    head = "| figure | " + " | ".join(devs) + (" | GPU / CPU |" if len(devs) > 1 else " |")
    lines = [f"# CPU vs GPU throughput\n\n{res['machine']}; torch {res['torch']}; command: `{res['command']}`\n",
             head, "|" + "---|" * (len(devs) + 1 + (len(devs) > 1))]
    for k in keys:
        vals = [res["devices"][d].get(k) for d in devs]
        cells = [f"{v:,.0f}" if v is not None else "not measured" for v in vals]
        ratio = [f"{vals[1] / vals[0]:.2f}×"] if len(devs) > 1 and None not in vals[:2] else ([""] if len(devs) > 1 else [])
        lines.append(f"| {k} | " + " | ".join(cells + ratio) + " |")
    for d, r in res["devices"].items():
        if "not_measured" in r:
            lines.append(f"\n{d}: not measured ({r['not_measured']}).")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--devices", nargs="+", default=["cpu", "cuda"])
    p.add_argument("--steps", type=int, default=200, help="SAC updates / fit steps per repeat")
    p.add_argument("--updates", type=int, default=1000, help="SAC updates of the trainer iteration")
    p.add_argument("--rollout-batches", type=int, nargs="+", default=[5_000, 50_000])
    p.add_argument("--reward-horizon", type=int, default=1000, help="of the trainer's reward phase")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--threads", type=int, default=None)
    p.add_argument("--out", default="benchmarks/throughput/devices")
    a = p.parse_args(argv)
    if a.threads:
        torch.set_num_threads(a.threads)
    res = {"machine": f"{platform.processor() or platform.machine()}, {torch.get_num_threads()} threads"
                      + (f", {torch.cuda.get_device_name()}" if torch.cuda.is_available() else ", no GPU"),
           "torch": torch.__version__, "command": "python benchmarks/throughput/devices.py " + " ".join(argv or sys.argv[1:]),
           "devices": {}}
    for name in a.devices:
        try:
            dev = resolve_device(name)
        except ValueError as e:
            res["devices"][name] = {"not_measured": str(e)}
            continue
        with tempfile.TemporaryDirectory() as tmp:
            res["devices"][name] = measure(dev, a, tmp)
        print(name, {k: round(v) for k, v in res["devices"][name].items() if k != "repeats"}, flush=True)
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".json").write_text(json.dumps(res, indent=1))
    out.with_suffix(".md").write_text(markdown(res))
    print(markdown(res))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
