#!/usr/bin/env python
"""What ``SACBCLoss``'s behaviour-cloning term costs per SAC update, side by side in one process.

Three arms on walker2d shapes (17-dim observations, 6-dim actions, 3×256 actor and LayerNorm critics, batch 256
with half dataset rows), each timed as loss + backward over the same number of fresh batches, the arms
interleaved in every repeat:

- ``second forward``: the BC term as commit e815529 computed it, with a second actor forward for ``loc``;
- ``reuse loc``: ``SACBCLoss`` as it is, reusing the grad-carrying ``loc`` that SACLoss's actor loss writes
  into the batch (commit 015b33a);
- ``plain SACLoss``: no BC term.

Writes ``benchmarks/throughput/sac_bc_overhead.json`` and ``.md`` (ms per update, median and min over repeats).

    python benchmarks/throughput/sac_bc_overhead.py --threads 1
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

import torch
from tensordict import TensorDict
from throughput import batch
from torchrl.objectives import SACLoss

from torchrl_mlirl.modules import make_qvalue, make_sac_actor
from torchrl_mlirl.objectives import SACBCLoss

OBS, ACT, BATCH = 17, 6, 256


def bc_batch() -> TensorDict:
    """``throughput.batch`` at walker2d shapes, its first half marked as dataset rows (the BC term's)."""
    b = batch(OBS, ACT, BATCH)
    b["real"] = torch.arange(BATCH) < BATCH // 2
    return b


class SecondForward(torch.nn.Module):
    """The BC term of commit e815529, kept here as the baseline: a second actor forward for ``loc``."""

    def __init__(self, sac: SACLoss, bc: SACBCLoss):
        super().__init__()
        self.sac, self.bc = sac, bc

    def forward(self, td: TensorDict) -> TensorDict:
        out = self.sac(td)
        loc = self.bc.loc_module(td.select("observation")).get("loc")
        m = td["real"].float()
        mse = ((torch.tanh(loc) - td["action"]).pow(2).mean(-1) * m).sum() / m.sum()
        out.set("loss_bc", self.bc.coef * out["loss_actor"].detach().abs() * mse)
        return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--updates", type=int, default=30, help="updates per arm and repeat")
    p.add_argument("--out", default="benchmarks/throughput/sac_bc_overhead")
    a = p.parse_args(argv)
    torch.set_num_threads(a.threads)
    torch.manual_seed(0)
    actor = make_sac_actor(OBS, ACT, (256,) * 3)
    qvalue = make_qvalue(OBS, ACT, (256,) * 3, layer_norm=True)
    sac = SACLoss(actor, qvalue, action_spec=actor.spec, delay_qvalue=True, loss_function="l2")
    sac.make_value_estimator(gamma=0.99)
    bc = SACBCLoss(sac, coef=0.4)
    arms = {"second forward (e815529)": SecondForward(sac, bc), "reuse SACLoss's loc (015b33a)": bc,
            "plain SACLoss": sac}
    ms = {k: [] for k in arms}
    for _ in range(a.repeats):
        for name, loss in arms.items():
            batches = [bc_batch() for _ in range(a.updates)]
            t = time.perf_counter()
            for b in batches:
                out = loss(b)
                sum(out[k] for k in out.keys() if k.startswith("loss_")).backward()
                sac.zero_grad()
            ms[name].append((time.perf_counter() - t) / a.updates * 1e3)
    rows = {k: {"median_ms": statistics.median(v), "min_ms": min(v), "repeats_ms": v} for k, v in ms.items()}
    plain = rows["plain SACLoss"]["median_ms"]
    out = {"torch": torch.__version__, "threads": a.threads, "repeats": a.repeats, "updates": a.updates,
           "shapes": {"observation": OBS, "action": ACT, "batch": BATCH, "hidden": [256] * 3}, "arms": rows}
    Path(a.out + ".json").write_text(json.dumps(out, indent=2) + "\n")
    md = (f"# SACBCLoss overhead per SAC update (walker2d shapes)\n\ntorch {torch.__version__}, {a.threads} thread(s); "
          f"{a.repeats} interleaved repeats of {a.updates} updates (loss + backward) per arm.\n\n"
          "| arm | ms per update, median / min | vs plain SACLoss |\n|---|---|---|\n")
    md += "".join(f"| {k} | {r['median_ms']:.2f} / {r['min_ms']:.2f} | {r['median_ms'] / plain:.2f}× |\n"
                  for k, r in rows.items())
    md += "\nReproduce:\n\n    python benchmarks/throughput/sac_bc_overhead.py --threads 1\n"
    Path(a.out + ".md").write_text(md)
    print(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
