#!/usr/bin/env python
"""Throughput of the hot paths, measured side by side in one process (interleaved repeats; median and min).

Implemented so far (issue 6 items 1 and 2):

1. the SAC update of ``torchrl_mlirl`` (TorchRL ``SACLoss`` + ``SoftUpdate``, one backward) against a plain-PyTorch
   SAC step of the same math, and the GEMM-bound limit (the update's FLOPs divided by the GEMM rate measured in the
   same run at the same sizes);
2. one world-model training step (Gaussian NLL, Adam) of ``GaussianEnsemble`` (batched ``baddbmm``) against a
   Python loop over separate member networks (the reference code's layout) and ``tensordict.nn.EnsembleModule``
   (vmap), in samples/s, at several batch and ensemble sizes.

Writes JSON and a Markdown table.

    python benchmarks/throughput.py --threads 2 --out benchmarks/throughput
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import torch
from tensordict import TensorDict
from torch import nn
from torchrl.objectives import SACLoss, SoftUpdate

from torchrl_mlirl.modules import make_qvalue, make_sac_actor
from torchrl_mlirl.trainers.sac import sac_step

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

    def __init__(self, obs_dim, act_dim, gamma=0.99, tau=0.005, lr=3e-4):
        self.actor = mlp(obs_dim, 2 * act_dim)
        self.q = nn.ModuleList([mlp(obs_dim + act_dim, 1), mlp(obs_dim + act_dim, 1)])
        self.q_target = nn.ModuleList([mlp(obs_dim + act_dim, 1), mlp(obs_dim + act_dim, 1)])
        self.q_target.load_state_dict(self.q.state_dict())
        self.q_target.requires_grad_(False)
        self.log_alpha = torch.zeros((), requires_grad=True)
        self.target_entropy = -act_dim / 2
        self.gamma, self.tau = gamma, tau
        params = [*self.actor.parameters(), *self.q.parameters(), self.log_alpha]
        self.opt = torch.optim.Adam(params, lr=lr)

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


def bench_sac(task: str, repeats: int, steps: int) -> dict:
    obs_dim, act_dim = SHAPES[task]
    actor, qnet = make_sac_actor(obs_dim, act_dim), make_qvalue(obs_dim, act_dim)
    loss = SACLoss(actor, qnet, num_qvalue_nets=2, loss_function="l2", alpha_init=1.0,
                   target_entropy=-act_dim / 2, delay_qvalue=True, action_spec=actor.spec)
    loss.make_value_estimator(gamma=0.99)
    updater = SoftUpdate(loss, tau=0.005)
    opt = torch.optim.Adam(loss.parameters(), lr=3e-4)
    plain = PlainSAC(obs_dim, act_dim)
    data = [batch(obs_dim, act_dim) for _ in range(8)]
    runs = {"ours": lambda i: sac_step(loss, opt, updater, data[i % 8]), "plain": lambda i: plain.step(data[i % 8])}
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
        gemm.append(gemm_rate())
    flops = sac_update_flops(obs_dim, act_dim)
    rate = statistics.median(gemm)
    out = {"task": task, "flops_per_update": flops, "gemm_flops_per_s": rate, "limit_updates_per_s": rate / flops}
    for k, v in times.items():
        out[k] = {"median_ms": 1e3 * statistics.median(v), "min_ms": 1e3 * min(v),
                  "updates_per_s": 1 / statistics.median(v)}
    out["ours_vs_plain"] = out["plain"]["median_ms"] / out["ours"]["median_ms"]
    out["ours_fraction_of_limit"] = out["ours"]["updates_per_s"] / out["limit_updates_per_s"]
    return out


# ------------------------------------------------------------------------------------------------ ensemble fit
def member_net(i: int, o: int, hidden=(200, 200, 200, 200)) -> nn.Sequential:
    layers, d = [], i
    for h in hidden:
        layers += [nn.Linear(d, h), nn.SiLU()]
        d = h
    return nn.Sequential(*layers, nn.Linear(d, 2 * o))  # mean and log-variance heads, fused


def bench_ensemble(E: int, batch: int, repeats: int, steps: int, obs_dim=17, act_dim=6) -> dict:
    from tensordict.nn import EnsembleModule, TensorDictModule
    from torchrl.modules import MLP

    from torchrl_mlirl.modules import GaussianEnsemble

    ours = GaussianEnsemble(obs_dim, act_dim, num_members=E, num_elites=min(5, E))
    opt_ours = torch.optim.Adam(ours.parameters(), lr=1e-3)
    loop = nn.ModuleList(member_net(obs_dim + act_dim, obs_dim) for _ in range(E))
    opt_loop = torch.optim.Adam(loop.parameters(), lr=1e-3)
    ens = EnsembleModule(TensorDictModule(MLP(in_features=obs_dim + act_dim, out_features=2 * obs_dim, depth=4,
                                              num_cells=200, activation_class=nn.SiLU), in_keys=["x"], out_keys=["y"]),
                         num_copies=E, expand_input=False)
    opt_ens = torch.optim.Adam(ens.params_td.parameters(), lr=1e-3)
    obs, act, y = torch.randn(E, batch, obs_dim), torch.rand(E, batch, act_dim) * 2 - 1, torch.randn(E, batch, obs_dim)
    x = torch.cat([obs, act], -1)

    def nll(out):
        mean, logvar = out.chunk(2, -1)
        return (logvar + (y - mean).pow(2) * (-logvar).exp()).mean((-2, -1)).sum()

    def step_ours():
        loss = ours.nll_loss(obs, act, y)
        opt_ours.zero_grad(set_to_none=True); loss.backward(); opt_ours.step()

    def step_loop():
        loss = sum(nll(m(x[i]).unsqueeze(0)) for i, m in enumerate(loop))
        opt_loop.zero_grad(set_to_none=True); loss.backward(); opt_loop.step()

    def step_ens():
        loss = nll(ens(TensorDict(x=x, batch_size=[E, batch]))["y"])
        opt_ens.zero_grad(set_to_none=True); loss.backward(); opt_ens.step()

    runs = {"ours": step_ours, "loop": step_loop, "ensemble_module": step_ens}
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
    out = {"members": E, "batch_per_member": batch}
    for k, v in times.items():
        out[k] = {"median_ms": 1e3 * statistics.median(v), "min_ms": 1e3 * min(v),
                  "samples_per_s": E * batch / statistics.median(v)}
    out["ours_vs_loop"] = out["loop"]["median_ms"] / out["ours"]["median_ms"]
    out["ours_vs_ensemble_module"] = out["ensemble_module"]["median_ms"] / out["ours"]["median_ms"]
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--repeats", type=int, default=7)
    p.add_argument("--steps", type=int, default=30)
    p.add_argument("--out", default="benchmarks/throughput")
    a = p.parse_args(argv)
    torch.set_num_threads(a.threads)
    torch.manual_seed(0)
    res = {"threads": a.threads, "torch": torch.__version__, "sac": [bench_sac(t, a.repeats, a.steps) for t in SHAPES],
           "ensemble": [bench_ensemble(E, b, a.repeats, max(1, a.steps // 3))
                        for E, b in ((7, 256), (7, 1024), (12, 256))]}
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.with_suffix(".json").write_text(json.dumps(res, indent=2) + "\n")
    lines = [f"SAC update, batch 256, 3×256 nets, {a.threads} threads, {a.repeats} interleaved repeats × "
             f"{a.steps} updates (median / min ms)", "",
             "| task | ours (TorchRL SACLoss) | plain PyTorch | ours / plain speed | GEMM-bound limit | ours / limit |",
             "|---|---|---|---|---|---|"]
    for r in res["sac"]:
        lines.append(f"| {r['task']} | {r['ours']['median_ms']:.2f} / {r['ours']['min_ms']:.2f} | "
                     f"{r['plain']['median_ms']:.2f} / {r['plain']['min_ms']:.2f} | {r['ours_vs_plain']:.2f}× | "
                     f"{1e3 / r['limit_updates_per_s']:.2f} ms ({r['gemm_flops_per_s'] / 1e9:.0f} GFLOP/s) | "
                     f"{100 * r['ours_fraction_of_limit']:.0f}% |")
    lines += ["", "World-model training step (Gaussian NLL + Adam, 4×200 SiLU, HalfCheetah sizes), samples/s "
              "(median; ms median / min)", "",
              "| members × batch | GaussianEnsemble (baddbmm) | loop over members | EnsembleModule (vmap) | "
              "vs loop | vs EnsembleModule |", "|---|---|---|---|---|---|"]
    for r in res["ensemble"]:
        cell = lambda k: f"{r[k]['samples_per_s']:.0f} ({r[k]['median_ms']:.1f} / {r[k]['min_ms']:.1f})"
        lines.append(f"| {r['members']} × {r['batch_per_member']} | {cell('ours')} | {cell('loop')} | "
                     f"{cell('ensemble_module')} | {r['ours_vs_loop']:.2f}× | {r['ours_vs_ensemble_module']:.2f}× |")
    out.with_suffix(".md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
