"""SACBCLoss overhead on walker2d shapes: the BC term with a second actor forward (commit e815529), reusing SACLoss's loc
(015b33a), and plain SACLoss; interleaved repeats of 30 updates (loss + backward), one thread. Prints ms per update.

    python benchmarks/throughput/sac_bc_overhead.py
"""
import time, torch
from tensordict import TensorDict
from torchrl.objectives import SACLoss
from torchrl_mlirl.modules import make_qvalue, make_sac_actor
from torchrl_mlirl.objectives import SACBCLoss
torch.set_num_threads(1); torch.manual_seed(0)
actor, q = make_sac_actor(17, 6, (256,)*3), make_qvalue(17, 6, (256,)*3, layer_norm=True)
sac = SACLoss(actor, q, action_spec=actor.spec, delay_qvalue=True, loss_function="l2"); sac.make_value_estimator(gamma=0.99)
bc = SACBCLoss(sac, coef=0.4)
n = 256
def batch():
    return TensorDict(observation=torch.randn(n,17), action=torch.rand(n,6)*2-1, real=torch.arange(n) < 128,
        next=TensorDict(observation=torch.randn(n,17), reward=torch.randn(n,1), done=torch.zeros(n,1,dtype=torch.bool),
        terminated=torch.zeros(n,1,dtype=torch.bool), batch_size=[n]), batch_size=[n])
class Twice(torch.nn.Module):  # the committed e815529 path: a second actor forward for loc
    def forward(self, td):
        out = sac(td)
        loc = bc.loc_module(td.select("observation")).get("loc")
        m = td["real"].float()
        mse = ((torch.tanh(loc) - td["action"]).pow(2).mean(-1) * m).sum() / m.sum()
        out.set("loss_bc", 0.4 * out["loss_actor"].detach().abs() * mse); return out
arms = {"second forward (e815529)": Twice(), "reuse SACLoss's loc": bc, "plain SACLoss": sac}
times = {k: [] for k in arms}
for rep in range(5):
    for k, f in arms.items():
        bs = [batch() for _ in range(30)]
        t = time.perf_counter()
        for b in bs:
            out = f(b); sum(out[x] for x in out.keys() if x.startswith("loss_")).backward(); sac.zero_grad()
        times[k].append((time.perf_counter() - t) / 30 * 1e3)
for k, v in times.items(): print(f"{k}: median {sorted(v)[2]:.2f} ms/update, min {min(v):.2f}")
