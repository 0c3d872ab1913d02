#!/usr/bin/env python
"""Throughput of the hot paths (issue 6), measured side by side in one process: interleaved repeats, median and min.

1. SAC update: ``torchrl_mlirl``'s step (TorchRL ``SACLoss`` + ``SoftUpdate``, one backward, fused Adam) against a
   plain-PyTorch SAC step of the same math, each with the fused and with torch's default Adam, and the GEMM-bound
   limit (the update's FLOPs divided by the GEMM rate measured in the same run at the same sizes).
2. World-model training step (Gaussian NLL, Adam): ``GaussianEnsemble`` (batched ``baddbmm``) against a Python loop
   over separate member networks (the reference code's layout) and ``tensordict.nn.EnsembleModule`` (vmap), in
   samples/s, at several batch and ensemble sizes.
3. Model rollouts: ``Collector`` over the transformed ``EnsembleModelEnv`` vs a hand-written loop of the same math,
   at 5k and 50k start states × horizon 5.
4. End to end: SAC updates/s of ``MLIRLTrainer.run_iteration`` (collection, sampling, relabelling, reward phase)
   vs the bare SAC update.
5. Memory: peak RSS of the trainer's buffers at D4RL medium-expert scale (a fresh process per task).
6. Real-env evaluation (a trainer's 10 deterministic episodes): the episodes one after another in one env against
   all of them stepped together (``make_real_env(..., num_envs=10)``, one policy call per step).

Writes JSON and a Markdown table (``benchmarks/throughput/THROUGHPUT.md`` quotes it with the machine's
conditions):

    python benchmarks/throughput/throughput.py --threads 1 --out benchmarks/throughput/all_sections
"""

from __future__ import annotations

import argparse
import copy
import json
import statistics
import time
from pathlib import Path

import torch
from tensordict import TensorDict
from torch import nn
from torchrl.objectives import SACLoss, SoftUpdate

from torchrl_mlirl.modules import make_qvalue, make_sac_actor
from torchrl_mlirl.optim import adam
from torchrl_mlirl.trainers.sac import compile_loss, sac_step

SHAPES = {"hopper": (11, 3), "halfcheetah": (17, 6)}


def batch(obs_dim: int, act_dim: int, n: int = 256) -> TensorDict:
    return TensorDict({"observation": torch.randn(n, obs_dim), "action": torch.rand(n, act_dim) * 2 - 1,
                       ("next", "observation"): torch.randn(n, obs_dim), ("next", "reward"): torch.randn(n, 1),
                       ("next", "done"): torch.zeros(n, 1, dtype=torch.bool),
                       ("next", "terminated"): torch.zeros(n, 1, dtype=torch.bool)}, batch_size=[n])


# ------------------------------------------------------------------------------------------------ plain PyTorch
def mlp(i: int, o: int, hidden=(256, 256, 256)) -> nn.Sequential:
    layers, d = [], i
    for h in hidden:
        layers += [nn.Linear(d, h), nn.ReLU()]
        d = h
    return nn.Sequential(*layers, nn.Linear(d, o))


class PlainSAC:
    """The same math as the library's step: tanh-Gaussian actor (log-std clamped to [-20, 2]), two critics with
    Polyak targets, automatic α, MSE critic loss, one backward over actor + critics + α."""

    def __init__(self, obs_dim, act_dim, gamma=0.99, tau=0.005, lr=3e-4, fused=True):
        self.actor = mlp(obs_dim, 2 * act_dim)
        self.q = nn.ModuleList([mlp(obs_dim + act_dim, 1), mlp(obs_dim + act_dim, 1)])
        self.q_target = nn.ModuleList([mlp(obs_dim + act_dim, 1), mlp(obs_dim + act_dim, 1)])
        self.q_target.load_state_dict(self.q.state_dict())
        self.q_target.requires_grad_(False)
        self.log_alpha = torch.zeros((), requires_grad=True)
        self.target_entropy = -act_dim / 2
        self.gamma, self.tau = gamma, tau
        params = [*self.actor.parameters(), *self.q.parameters(), self.log_alpha]
        self.opt = torch.optim.Adam(params, lr=lr, fused=fused)

    def sample(self, obs):
        loc, log_std = self.actor(obs).chunk(2, -1)
        std = log_std.clamp(-20, 2).exp()
        u = loc + std * torch.randn_like(loc)
        logp = (torch.distributions.Normal(loc, std).log_prob(u)
                - 2 * (torch.log(torch.tensor(2.0)) - u - nn.functional.softplus(-2 * u))).sum(-1)
        return torch.tanh(u), logp

    def step(self, b: TensorDict) -> None:
        s, a, s2 = b["observation"], b["action"], b["next", "observation"]
        r, term = b["next", "reward"], b["next", "terminated"].float()
        alpha = self.log_alpha.exp()
        with torch.no_grad():
            a2, logp2 = self.sample(s2)
            x2 = torch.cat([s2, a2], -1)
            q_next = torch.min(self.q_target[0](x2), self.q_target[1](x2)) - alpha * logp2.unsqueeze(-1)
            y = r + self.gamma * (1 - term) * q_next
        x = torch.cat([s, a], -1)
        loss_q = sum((q(x) - y).pow(2).mean() for q in self.q)
        a_new, logp = self.sample(s)
        xn = torch.cat([s, a_new], -1)
        detached = [{k: v.detach() for k, v in q.named_parameters()} for q in self.q]
        q_new = torch.min(*(torch.func.functional_call(q, p, (xn,)) for q, p in zip(self.q, detached)))
        loss_actor = (alpha.detach() * logp - q_new.squeeze(-1)).mean()
        loss_alpha = -(self.log_alpha * (logp.detach() + self.target_entropy)).mean()
        self.opt.zero_grad(set_to_none=True)
        (loss_q + loss_actor + loss_alpha).backward()
        self.opt.step()
        with torch.no_grad():
            for p, tp in zip(self.q.parameters(), self.q_target.parameters()):
                tp.lerp_(p, self.tau)


def sac_update_flops(obs_dim: int, act_dim: int, n: int = 256, h: int = 256) -> float:
    """Matmul FLOPs of one update: forward = 2·n·Σ in·out per layer; backward ≈ 2× forward where gradients flow."""
    actor = obs_dim * h + 2 * h * h + h * 2 * act_dim
    q = (obs_dim + act_dim) * h + 2 * h * h + h
    fwd = lambda macs: 2 * n * macs
    f = 0.0
    f += fwd(actor) + 2 * fwd(q)               # target: actor(s'), two target critics
    f += 2 * fwd(q) * 3                        # critic loss: forward + backward (weights and inputs)
    f += fwd(actor) * 3 + 2 * fwd(q) * 3       # actor loss: actor fwd+bwd, critics fwd + bwd to the action
    return f


def gemm_rate(n: int = 256, h: int = 256, reps: int = 200) -> float:
    a, b = torch.randn(n, h), torch.randn(h, h)
    for _ in range(20):
        a @ b
    t = time.perf_counter()
    for _ in range(reps):
        a @ b
    return 2 * n * h * h * reps / (time.perf_counter() - t)


def bench_sac(task: str, repeats: int, steps: int, n: int = 256) -> dict:
    obs_dim, act_dim = SHAPES[task]
    actor, qnet = make_sac_actor(obs_dim, act_dim), make_qvalue(obs_dim, act_dim)
    loss = SACLoss(actor, qnet, num_qvalue_nets=2, loss_function="l2", alpha_init=1.0,
                   target_entropy=-act_dim / 2, delay_qvalue=True, action_spec=actor.spec)
    loss.make_value_estimator(gamma=0.99)
    updater = SoftUpdate(loss, tau=0.005)
    opt = adam(loss.parameters(), lr=3e-4)  # the library's optimizer (fused)
    loss_d = copy.deepcopy(loss)
    updater_d = SoftUpdate(loss_d, tau=0.005)
    opt_d = torch.optim.Adam(loss_d.parameters(), lr=3e-4)  # torch's CPU default: the per-tensor loop
    loss_c = copy.deepcopy(loss)  # MLIRLConfig(sac_compile="aot_eager"): the loss + backward captured by dynamo
    updater_c, opt_c, compiled = SoftUpdate(loss_c, tau=0.005), adam(loss_c.parameters(), lr=3e-4), \
        compile_loss(loss_c, "aot_eager")
    plain, plain_d = PlainSAC(obs_dim, act_dim, fused=True), PlainSAC(obs_dim, act_dim, fused=False)
    data = [batch(obs_dim, act_dim, n) for _ in range(8)]
    runs = {"ours": lambda i: sac_step(loss, opt, updater, data[i % 8]),
            "plain": lambda i: plain.step(data[i % 8]),
            "ours_aot_eager": lambda i: sac_step(compiled, opt_c, updater_c, data[i % 8]),
            "ours_default_adam": lambda i: sac_step(loss_d, opt_d, updater_d, data[i % 8]),
            "plain_default_adam": lambda i: plain_d.step(data[i % 8])}
    times = {k: [] for k in runs}
    gemm = []
    for fn in runs.values():  # warm-up
        for i in range(10):
            fn(i)
    for _ in range(repeats):  # interleaved
        for k, fn in runs.items():
            t = time.perf_counter()
            for i in range(steps):
                fn(i)
            times[k].append((time.perf_counter() - t) / steps)
        gemm.append(gemm_rate(n))
    flops = sac_update_flops(obs_dim, act_dim, n)
    rate = statistics.median(gemm)
    out = {"task": task, "batch": n, "flops_per_update": flops, "gemm_flops_per_s": rate,
           "limit_updates_per_s": rate / flops}
    for k, v in times.items():
        out[k] = {"median_ms": 1e3 * statistics.median(v), "min_ms": 1e3 * min(v),
                  "updates_per_s": 1 / statistics.median(v), "samples_per_s": n / statistics.median(v)}
    out["ours_vs_plain"] = out["plain"]["median_ms"] / out["ours"]["median_ms"]
    out["ours_aot_eager_vs_plain"] = out["plain"]["median_ms"] / out["ours_aot_eager"]["median_ms"]
    out["ours_vs_plain_default_adam"] = out["plain_default_adam"]["median_ms"] / out["ours_default_adam"]["median_ms"]
    out["fused_adam_speedup"] = out["ours_default_adam"]["median_ms"] / out["ours"]["median_ms"]
    out["ours_fraction_of_limit"] = out["ours"]["updates_per_s"] / out["limit_updates_per_s"]
    return out


# ------------------------------------------------------------------------------------------------ ensemble fit
def member_net(i: int, o: int, hidden=(200, 200, 200, 200)) -> nn.Sequential:
    layers, d = [], i
    for h in hidden:
        layers += [nn.Linear(d, h), nn.SiLU()]
        d = h
    return nn.Sequential(*layers, nn.Linear(d, 2 * o))  # mean and log-variance heads, fused


def bench_ensemble(E: int, batch: int, repeats: int, steps: int, obs_dim=17, act_dim=6, bf16: bool = False) -> dict:
    """One row of section 2. ``bf16``: every layout's forward and loss under ``torch.autocast("cpu", bfloat16)``
    with float32 outputs, weights and Adam, as ``FitConfig(bf16=True)`` fits (the setting of this project's runs)."""
    from tensordict.nn import EnsembleModule, TensorDictModule
    from torchrl.modules import MLP

    from torchrl_mlirl.modules import GaussianEnsemble

    ours = GaussianEnsemble(obs_dim, act_dim, num_members=E, num_elites=min(5, E))
    opt_ours = adam(ours.parameters(), lr=1e-3)
    ours_d = copy.deepcopy(ours)
    opt_ours_d = torch.optim.Adam(ours_d.parameters(), lr=1e-3)
    loop = nn.ModuleList(member_net(obs_dim + act_dim, obs_dim) for _ in range(E))
    opt_loop = adam(loop.parameters(), lr=1e-3)
    ens = EnsembleModule(TensorDictModule(MLP(in_features=obs_dim + act_dim, out_features=2 * obs_dim, depth=4,
                                              num_cells=200, activation_class=nn.SiLU), in_keys=["x"], out_keys=["y"]),
                         num_copies=E, expand_input=False)
    opt_ens = adam(ens.params_td.parameters(), lr=1e-3)
    obs, act, y = torch.randn(E, batch, obs_dim), torch.rand(E, batch, act_dim) * 2 - 1, torch.randn(E, batch, obs_dim)
    x = torch.cat([obs, act], -1)

    def autocast():
        return torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16)

    def nll(out):
        mean, logvar = out.float().chunk(2, -1)
        return (logvar + (y - mean).pow(2) * (-logvar).exp()).mean((-2, -1)).sum()

    def step_ours(model=ours, opt=opt_ours):
        with autocast():
            loss = model.nll_loss(obs, act, y)
        opt.zero_grad(set_to_none=True); loss.backward(); opt.step()

    def step_loop():
        with autocast():
            loss = sum(nll(m(x[i]).unsqueeze(0)) for i, m in enumerate(loop))
        opt_loop.zero_grad(set_to_none=True); loss.backward(); opt_loop.step()

    def step_ens():
        with autocast():
            loss = nll(ens(TensorDict(x=x, batch_size=[E, batch]))["y"])
        opt_ens.zero_grad(set_to_none=True); loss.backward(); opt_ens.step()

    runs = {"ours": step_ours, "loop": step_loop, "ensemble_module": step_ens,
            "ours_default_adam": lambda: step_ours(ours_d, opt_ours_d)}
    times = {k: [] for k in runs}
    for fn in runs.values():
        for _ in range(3):
            fn()
    for _ in range(repeats):
        for k, fn in runs.items():
            t = time.perf_counter()
            for _ in range(steps):
                fn()
            times[k].append((time.perf_counter() - t) / steps)
    out = {"members": E, "batch_per_member": batch, "bf16": bf16}
    for k, v in times.items():
        out[k] = {"median_ms": 1e3 * statistics.median(v), "min_ms": 1e3 * min(v),
                  "samples_per_s": E * batch / statistics.median(v)}
    gemm = {k: [] for k in ("ours", "loop")}
    for _ in range(repeats):  # profiled passes, interleaved like the timings
        for k in gemm:
            gemm[k].append(gemm_ms_per_step(runs[k], steps))
    for k, v in gemm.items():
        out[k]["gemm_ms"] = statistics.median(v)
    out["ours_vs_loop"] = out["loop"]["median_ms"] / out["ours"]["median_ms"]
    # Amdahl: a layout that runs the same GEMMs at the same rate cannot beat the loop by more than this
    out["ceiling_vs_loop"] = out["loop"]["median_ms"] / out["ours"]["gemm_ms"]
    out["ours_vs_ensemble_module"] = out["ensemble_module"]["median_ms"] / out["ours"]["median_ms"]
    return out


GEMM_OPS = ("aten::mm", "aten::addmm", "aten::bmm", "aten::baddbmm")


def gemm_ms_per_step(fn, steps: int) -> float:
    """Self CPU time of the matrix products (``GEMM_OPS``) per call of ``fn``, from ``torch.profiler``."""
    from torch.profiler import profile

    with profile() as prof:
        for _ in range(steps):
            fn()
    return sum(e.self_cpu_time_total for e in prof.key_averages() if e.key in GEMM_OPS) / 1e3 / steps


# ------------------------------------------------------------------------------------------------ model rollouts
def rollout_parts(obs_dim: int, act_dim: int, E: int = 7, n_starts: int = 100_000):
    """A (randomly initialised) ensemble, actor, reward net and start states. The cost of a model step does not
    depend on the fit; HalfCheetah's termination is "never", so every rollout runs its full horizon."""
    from torchrl_mlirl.modules import GaussianEnsemble, make_reward_model

    wm = GaussianEnsemble(obs_dim, act_dim, num_members=E, num_elites=min(5, E)).requires_grad_(False)
    return wm, make_sac_actor(obs_dim, act_dim), make_reward_model(obs_dim, act_dim), torch.randn(n_starts, obs_dim)


def bench_rollouts(starts: int, horizon: int, repeats: int, obs_dim=17, act_dim=6, lam=1.0) -> dict:
    """Transitions/s of ``Collector`` over the transformed ``EnsembleModelEnv`` (what ``MLIRLTrainer.collect`` runs)
    vs a hand-written loop of the same math (actor sample, ensemble step, termination, r_θ − λ·U) into
    preallocated tensors."""
    from torchrl.collectors import Collector
    from torchrl.envs import Compose, ExplorationType, StepCounter, TransformedEnv

    from torchrl_mlirl.envs import EnsembleModelEnv, LearnedReward, UncertaintyPenalty, compute_uncertainty
    from torchrl_mlirl.envs.termination import get_termination_fn

    kind = "max_aleatoric"
    wm, actor, reward, start_states = rollout_parts(obs_dim, act_dim)
    env = TransformedEnv(EnsembleModelEnv(wm, start_states, [starts], "halfcheetah", uncertainty_kinds=(kind,), seed=0),
                         Compose(LearnedReward(reward), UncertaintyPenalty(kind, lam), StepCounter(max_steps=horizon)))
    collector = Collector(env, actor, frames_per_batch=starts * horizon, total_frames=-1, reset_at_each_iter=True,
                          auto_register_policy_transforms=False, exploration_type=ExplorationType.RANDOM)
    it = iter(collector)
    policy_net, reward_net = actor.module[0].module, reward.module
    term_fn = get_termination_fn("halfcheetah")
    g = torch.Generator().manual_seed(0)

    @torch.no_grad()
    def hand_loop():
        obs = start_states[torch.randint(start_states.shape[0], (starts,), generator=g)]
        buf = {k: torch.empty(starts, horizon, d) for k, d in (("obs", obs_dim), ("act", act_dim), ("next", obs_dim),
                                                              ("reward", 1), ("u", 1))}
        done = torch.empty(starts, horizon, 1, dtype=torch.bool)
        for t in range(horizon):
            loc, scale = policy_net(obs)
            act = torch.tanh(loc + scale * torch.randn(loc.shape, generator=g))
            out = wm.sample_step(obs, act, generator=g)
            nxt = out["next_observation"]
            invalid = ~torch.isfinite(nxt).all(-1, keepdim=True) | (nxt.abs() > 1e3).any(-1, keepdim=True)
            nxt = torch.where(invalid, obs, nxt)
            u = compute_uncertainty(kind, out["member_loc"], out["member_scale"], out["member_sample"])
            r = reward_net(obs, act) - lam * u
            for k, v in (("obs", obs), ("act", act), ("next", nxt), ("reward", r), ("u", u)):
                buf[k][:, t] = v
            done[:, t] = term_fn(nxt).reshape(starts, 1) | invalid
            obs = nxt
        return buf

    runs = {"collector": lambda: next(it), "hand_loop": hand_loop}
    times = {k: [] for k in runs}
    for fn in runs.values():
        fn()
    for _ in range(repeats):
        for k, fn in runs.items():
            t = time.perf_counter()
            fn()
            times[k].append(time.perf_counter() - t)
    collector.shutdown()
    n = starts * horizon
    out = {"starts": starts, "horizon": horizon, "members": wm.num_members}
    for k, v in times.items():
        out[k] = {"median_s": statistics.median(v), "min_s": min(v), "transitions_per_s": n / statistics.median(v)}
    out["collector_vs_hand_loop"] = out["hand_loop"]["median_s"] / out["collector"]["median_s"]
    return out


# ------------------------------------------------------------------------------------------------ end to end
def synthetic_episodes(obs_dim: int, act_dim: int, n: int, T: int = 1000) -> TensorDict:
    """``n`` episodes of ``T`` random transitions in the TED layout (timing only)."""
    N = n * T
    done = torch.zeros(N, 1, dtype=torch.bool)
    return TensorDict({"observation": torch.randn(N, obs_dim), "action": torch.rand(N, act_dim) * 2 - 1,
                       "episode": torch.arange(N) // T,
                       "next": {"observation": torch.randn(N, obs_dim), "reward": torch.randn(N, 1),
                                "done": done, "terminated": done.clone(),
                                "truncated": (torch.arange(N) % T == T - 1).unsqueeze(-1)}}, batch_size=[N])


def bench_trainer(repeats: int, updates_per_iter: int, rollout_batch: int, workdir: str,
                  reward_horizon: int = 1000) -> dict:
    """SAC updates/s of ``MLIRLTrainer.run_iteration`` (collection, minibatch sampling and relabelling, SAC updates,
    the reward phase with its model rollouts from the demos' starts) vs the bare SAC update (``sac_step`` on a
    fixed minibatch, same modules and optimiser), interleaved. HalfCheetah shapes, the reference's horizon 5.
    Evaluation in the real env and checkpoints are excluded (they run every ``eval_every`` iterations)."""
    from torchrl_mlirl.config import MLIRLConfig
    from torchrl_mlirl.data import ExpertDemos
    from torchrl_mlirl.trainers import MLIRLTrainer

    obs_dim, act_dim = SHAPES["halfcheetah"]
    wm, *_ = rollout_parts(obs_dim, act_dim)
    demos = ExpertDemos.from_transitions(synthetic_episodes(obs_dim, act_dim, 5))
    data = synthetic_episodes(obs_dim, act_dim, 100)  # 100k dataset transitions
    cfg = MLIRLConfig(task="halfcheetah", dataset_type="benchmark", horizon=5, rollout_batch=rollout_batch,
                      sac_updates_per_iter=updates_per_iter, logger="", eval_every=10**9, checkpoint_every=10**9,
                      reward_horizon=reward_horizon)
    tr = MLIRLTrainer(cfg, data, demos, wm, workdir, resume=False)
    tr.run_iteration()  # warm-up (fills the model buffer)
    fixed = tr.sample_batch()
    times = {"trainer_iteration": [], "bare_sac": [], "collect": [], "sample_batch": [], "reward_phase": []}
    for _ in range(repeats):
        t = time.perf_counter(); tr.run_iteration(); times["trainer_iteration"].append(time.perf_counter() - t)
        t = time.perf_counter()
        for _ in range(updates_per_iter):
            tr.sac_update(fixed)
        times["bare_sac"].append(time.perf_counter() - t)
        t = time.perf_counter(); tr.collect(); times["collect"].append(time.perf_counter() - t)
        t = time.perf_counter()
        for start in range(0, updates_per_iter, tr.SAMPLE_CHUNK):  # as run_iteration draws them
            chunk = tr.sample_batch(min(tr.SAMPLE_CHUNK, updates_per_iter - start))
            for i in range(chunk.shape[0]):
                chunk[i]
        times["sample_batch"].append(time.perf_counter() - t)
        t = time.perf_counter(); tr.reward_update(); times["reward_phase"].append(time.perf_counter() - t)
    tr.close()
    med = {k: statistics.median(v) for k, v in times.items()}
    # the reference's cadence (a reward phase every 20 iterations), derived from the measured parts
    every20 = med["trainer_iteration"] - med["reward_phase"] * (1 - 1 / 20)
    return {"updates_per_iter": updates_per_iter, "rollout_batch": rollout_batch, "horizon": 5,
            "reward_horizon": cfg.reward_horizon, "reward_rollouts": int(tr._reward_starts.shape[0]),
            "median_s": med, "min_s": {k: min(v) for k, v in times.items()},
            "trainer_updates_per_s": updates_per_iter / med["trainer_iteration"],
            "bare_updates_per_s": updates_per_iter / med["bare_sac"],
            "trainer_vs_bare": med["bare_sac"] / med["trainer_iteration"],
            "trainer_vs_bare_reward_every_20": med["bare_sac"] / every20}


# ------------------------------------------------------------------------------------------------ memory
def _rss_kb(field: str = "VmHWM") -> int:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1])
    return -1


def buffers_memory(task: str, dataset_size: int, rollout_batch: int) -> dict:
    """Peak RSS while filling the trainer's two buffers at a run's scale (run in a fresh process by
    ``bench_memory``): the real buffer (the whole dataset) and the model buffer (``rollout_batch × h × retain``)."""
    from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

    from torchrl_mlirl.config import load_config
    from torchrl_mlirl.tasks import get_task

    cfg = load_config(task, "medium-expert", overrides={"rollout_batch": rollout_batch})
    spec = get_task(task)
    d, a = spec.obs_dim, spec.act_dim

    def chunk(n):
        z = torch.zeros(n, 1, dtype=torch.bool)
        return TensorDict({"observation": torch.randn(n, d), "action": torch.randn(n, a),
                           "next": {"observation": torch.randn(n, d), "terminated": z, "done": z.clone(),
                                    "reward": torch.randn(n, 1), "uncertainty": {cfg.penalty: torch.rand(n, 1)}}},
                          batch_size=[n])

    base = _rss_kb("VmRSS")
    real = TensorDictReplayBuffer(storage=LazyTensorStorage(dataset_size))
    for start in range(0, dataset_size, 100_000):
        real.extend(chunk(min(100_000, dataset_size - start)))
    capacity = cfg.rollout_batch * cfg.horizon * cfg.model_retain_iters
    model = TensorDictReplayBuffer(storage=LazyTensorStorage(capacity))
    per_iter = cfg.rollout_batch * cfg.horizon
    for _ in range(cfg.model_retain_iters + 1):  # one more than retained: the FIFO wraps
        for start in range(0, per_iter, 100_000):
            model.extend(chunk(min(100_000, per_iter - start)))
    per_transition = sum(v.element_size() * v[0].numel() for v in chunk(1).values(True, True))
    return {"task": task, "dataset_size": dataset_size, "rollout_batch": cfg.rollout_batch, "horizon": cfg.horizon,
            "model_capacity": capacity, "bytes_per_transition": per_transition,
            "expected_mib": (dataset_size + capacity) * per_transition / 2**20,
            "peak_rss_above_start_mib": (_rss_kb("VmHWM") - base) / 1024, "peak_rss_mib": _rss_kb("VmHWM") / 1024}


def bench_memory(dataset_size: int, rollout_batch: int) -> list[dict]:
    import subprocess
    import sys

    out = []
    for task in ("hopper", "halfcheetah", "walker2d"):
        code = (f"import json, sys; sys.path.insert(0, {str(Path(__file__).parent)!r}); import throughput; "
                f"print(json.dumps(throughput.buffers_memory({task!r}, {dataset_size}, {rollout_batch})))")
        res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
        out.append(json.loads(res.stdout.strip().splitlines()[-1]))
    return out


# ------------------------------------------------------------------------------------------------ evaluation
def bench_evaluation(episodes: int, repeats: int, task: str = "halfcheetah") -> dict:
    """Env steps/s of ``evaluate_policy`` with ``episodes`` deterministic episodes of an (untrained) SAC actor:
    unbatched, one episode after another, against one batched env of ``episodes`` copies. HalfCheetah never
    terminates, so every episode runs its 1000 steps in both arms."""
    from torchrl_mlirl.envs import make_real_env
    from torchrl_mlirl.evaluation import evaluate_policy

    obs_dim, act_dim = SHAPES[task]
    actor = make_sac_actor(obs_dim, act_dim)
    envs = {"one_after_another": make_real_env(task, seed=0), "batched": make_real_env(task, seed=0,
                                                                                     num_envs=episodes)}
    times = {k: [] for k in envs}
    steps = {}
    for _ in range(repeats):
        for k, env in envs.items():
            t = time.perf_counter()
            res = evaluate_policy(env, actor, episodes)
            times[k].append(time.perf_counter() - t)
            steps[k] = sum(res.lengths)
    out = {"task": task, "episodes": episodes}
    for k, v in times.items():
        out[k] = {"median_s": statistics.median(v), "min_s": min(v), "steps_per_s": steps[k] / statistics.median(v)}
    out["batched_vs_one_after_another"] = out["one_after_another"]["median_s"] / out["batched"]["median_s"]
    return out


# ------------------------------------------------------------------------------------------------ report
def markdown(res: dict) -> str:
    t = res["threads"]
    lines = [f"torch {res['torch']}, {t} thread(s); every figure: interleaved repeats in one process, median "
             "(and min).", ""]
    if "sac" in res:
        lines += ["### 1. SAC update (3×256 nets; ms median / min)", "",
                  "| task | batch | ours (SACLoss, fused Adam) | plain PyTorch (fused Adam) | ours / plain | "
                  "ours, `sac_compile=\"aot_eager\"` | that / plain | ours, default Adam | plain, default Adam | "
                  "ours / plain (default Adam) | fused-Adam gain | "
                  "GEMM-bound limit | ours / limit | ours, samples/s vs batch 256 |", "|" + "---|" * 14]
        per_sample = {(r["task"], r["batch"]): r["ours"]["median_ms"] / r["batch"] for r in res["sac"]}
        for r in res["sac"]:
            ms = lambda k: f"{r[k]['median_ms']:.2f} / {r[k]['min_ms']:.2f}"
            base = per_sample.get((r["task"], 256))
            rel = "–" if base is None else f"{base / per_sample[(r['task'], r['batch'])]:.2f}×"
            lines.append(f"| {r['task']} | {r['batch']} | {ms('ours')} | {ms('plain')} | "
                         f"{r['ours_vs_plain']:.2f}× | {ms('ours_aot_eager')} | {r['ours_aot_eager_vs_plain']:.2f}× | "
                         f"{ms('ours_default_adam')} | {ms('plain_default_adam')} | "
                         f"{r['ours_vs_plain_default_adam']:.2f}× | {r['fused_adam_speedup']:.2f}× | "
                         f"{1e3 / r['limit_updates_per_s']:.2f} ms ({r['gemm_flops_per_s'] / 1e9:.0f} GFLOP/s) | "
                         f"{100 * r['ours_fraction_of_limit']:.0f}% | {rel} |")
    if "ensemble" in res:
        lines += ["", "### 2. World-model training step (Gaussian NLL + Adam, 4×200 SiLU, HalfCheetah sizes)", "",
                  "samples/s (ms median / min); every arm uses the fused Adam except the last column. GEMM ms: "
                  "self time of mm/addmm/bmm/baddbmm per step (`torch.profiler`, median of as many interleaved "
                  "profiled passes as timed repeats); ceiling: the loop's step time "
                  "over GaussianEnsemble's GEMM time, the most any layout running the same GEMMs at the same rate "
                  "can gain on the loop. bf16: forward and loss of every arm under bf16 autocast "
                  "(`FitConfig(bf16=True)`, as this project's runs fit).", "",
                  "| members × batch | GaussianEnsemble (baddbmm) | loop over members | EnsembleModule (vmap) | "
                  "vs loop | vs EnsembleModule | GaussianEnsemble, default Adam | GEMM ms, ours / loop | "
                  "ceiling vs loop |", "|" + "---|" * 9]
        for r in res["ensemble"]:
            cell = lambda k: f"{r[k]['samples_per_s']:.0f} ({r[k]['median_ms']:.1f} / {r[k]['min_ms']:.1f})"
            size = f"{r['members']} × {r['batch_per_member']}" + (", bf16" if r.get("bf16") else "")
            lines.append(f"| {size} | {cell('ours')} | {cell('loop')} | "
                         f"{cell('ensemble_module')} | {r['ours_vs_loop']:.2f}× | {r['ours_vs_ensemble_module']:.2f}× | "
                         f"{cell('ours_default_adam')} | {r['ours']['gemm_ms']:.1f} / {r['loop']['gemm_ms']:.1f} | "
                         f"{r['ceiling_vs_loop']:.2f}× |")
    if "rollouts" in res:
        lines += ["", "### 3. Model rollouts (7 members, r_θ − λ·U, HalfCheetah sizes), transitions/s (s median / min)",
                  "", "| starts × horizon | Collector over TransformedEnv(EnsembleModelEnv) | hand-written loop | "
                  "collector / loop |", "|---|---|---|---|"]
        for r in res["rollouts"]:
            cell = lambda k: f"{r[k]['transitions_per_s']:.0f} ({r[k]['median_s']:.2f} / {r[k]['min_s']:.2f})"
            lines.append(f"| {r['starts']} × {r['horizon']} | {cell('collector')} | {cell('hand_loop')} | "
                         f"{r['collector_vs_hand_loop']:.2f}× |")
    if "trainer" in res:
        r = res["trainer"]
        m = r["median_s"]
        lines += ["", f"### 4. End to end: `MLIRLTrainer.run_iteration` ({r['updates_per_iter']} SAC updates, "
                  f"{r['rollout_batch']} × {r['horizon']} model rollouts, one reward phase of {r['reward_rollouts']} "
                  f"model rollouts × ≤ {r['reward_horizon']} steps)", "",
                  "| trainer updates/s | bare SAC updates/s | trainer / bare | same, reward phase every 20 iterations "
                  "(derived) | iteration s | bare SAC s | collect s | sampling + relabelling s | reward phase s |",
                  "|---|---|---|---|---|---|---|---|---|",
                  f"| {r['trainer_updates_per_s']:.1f} | {r['bare_updates_per_s']:.1f} | {100 * r['trainer_vs_bare']:.0f}% | "
                  f"{100 * r['trainer_vs_bare_reward_every_20']:.0f}% | {m['trainer_iteration']:.2f} | {m['bare_sac']:.2f} | "
                  f"{m['collect']:.2f} | {m['sample_batch']:.2f} | {m['reward_phase']:.2f} |"]
    if "memory" in res:
        lines += ["", "### 5. Memory: the trainer's buffers at D4RL medium-expert scale (2M dataset transitions + "
                  "model buffer rollout_batch × h × 5 iterations), each in a fresh process", "",
                  "| task | rollout batch × h | model buffer capacity | bytes / transition | expected MiB | "
                  "peak RSS above start MiB | peak RSS MiB |", "|---|---|---|---|---|---|---|"]
        for r in res["memory"]:
            lines.append(f"| {r['task']} | {r['rollout_batch']} × {r['horizon']} | {r['model_capacity']:,} | "
                         f"{r['bytes_per_transition']} | {r['expected_mib']:.0f} | {r['peak_rss_above_start_mib']:.0f} | "
                         f"{r['peak_rss_mib']:.0f} |")
    if "evaluation" in res:
        r = res["evaluation"]
        cell = lambda k: f"{r[k]['steps_per_s']:.0f} ({r[k]['median_s']:.2f} / {r[k]['min_s']:.2f})"
        lines += ["", f"### 6. Real-env evaluation: {r['episodes']} deterministic {r['task']} episodes of 1000 steps, "
                  "env steps/s (s median / min)", "", "| one episode after another | all stepped together "
                  "(`num_envs`) | together / one after another |", "|---|---|---|",
                  f"| {cell('one_after_another')} | {cell('batched')} | {r['batched_vs_one_after_another']:.2f}× |"]
    return "\n".join(lines) + "\n"


SECTIONS = ("sac", "ensemble", "rollouts", "trainer", "memory", "evaluation")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--repeats", type=int, default=7)
    p.add_argument("--steps", type=int, default=30)
    p.add_argument("--only", nargs="*", default=list(SECTIONS), choices=SECTIONS)
    p.add_argument("--sac-batches", nargs="+", type=int, default=[256, 512],
                   help="SAC minibatch sizes (item 1); samples/s compares them (larger batch, fewer updates)")
    p.add_argument("--trainer-updates", type=int, default=1000, help="SAC updates per trainer iteration (item 4)")
    p.add_argument("--rollout-starts", nargs="+", type=int, default=[5_000, 50_000],
                   help="model rollouts (item 3); the first is also the trainer's rollout batch (item 4)")
    p.add_argument("--reward-horizon", type=int, default=1000, help="the trainer's reward rollouts (item 4)")
    p.add_argument("--memory-dataset", type=int, default=2_000_000, help="dataset transitions (item 5; D4RL: 2M)")
    p.add_argument("--memory-rollout-batch", type=int, default=50_000, help="rollout batch (item 5; reference 50k)")
    p.add_argument("--out", default="benchmarks/throughput/all_sections")
    a = p.parse_args(argv)
    torch.set_num_threads(a.threads)
    torch.manual_seed(0)
    res = {"threads": a.threads, "torch": torch.__version__,
           "command": "python benchmarks/throughput/throughput.py "
           + " ".join(argv if argv is not None else __import__("sys").argv[1:])}
    if "sac" in a.only:
        res["sac"] = [bench_sac(t, a.repeats, a.steps, n) for n in a.sac_batches for t in SHAPES]
    if "ensemble" in a.only:
        res["ensemble"] = [bench_ensemble(E, b, a.repeats, max(1, a.steps // 3), bf16=bf16)
                           for E, b, bf16 in ((7, 64, False), (7, 256, False), (7, 1024, False), (3, 256, False),
                                              (12, 256, False), (7, 256, True), (12, 256, True))]
    if "rollouts" in a.only:
        res["rollouts"] = [bench_rollouts(n, 5, max(1, a.repeats // 2)) for n in a.rollout_starts]
    if "trainer" in a.only:
        import tempfile

        with tempfile.TemporaryDirectory() as tmp:
            res["trainer"] = bench_trainer(max(1, a.repeats // 2), a.trainer_updates, a.rollout_starts[0], tmp,
                                           a.reward_horizon)
    if "memory" in a.only:
        res["memory"] = bench_memory(a.memory_dataset, a.memory_rollout_batch)
    if "evaluation" in a.only:
        res["evaluation"] = bench_evaluation(10, max(1, a.repeats // 2))
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".json").write_text(json.dumps(res, indent=2) + "\n")
    md = markdown(res)
    out.with_suffix(".md").write_text(md)
    print(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
