"""Compose the four core pieces on Hopper-v5 random-policy data (the README's example).

    python scripts/example_compose.py
"""

import numpy as np
import torch
from tensordict import TensorDict
from torchrl.envs import Compose, StepCounter, TransformedEnv

from torchrl_mlirl.data.build import collect_transitions
from torchrl_mlirl.envs import EnsembleModelEnv, LearnedReward, UncertaintyPenalty
from torchrl_mlirl.modules import FitConfig, GaussianEnsemble, make_reward_model, make_sac_actor
from torchrl_mlirl.objectives import MLIRLRewardLoss

torch.manual_seed(0)
rng = np.random.default_rng(0)
data, _ = collect_transitions("Hopper-v5", lambda obs: rng.uniform(-1, 1, 3), 5_000, seed=1_000_000)

# 1. World model: a 7-member Gaussian ensemble fitted on the transitions (holdout split, elites).
model = GaussianEnsemble(obs_dim=11, act_dim=3, hidden=(200, 200))
report = model.fit(data, FitConfig(max_epochs=10))
print(f"holdout MSE {min(report.holdout_mse):.4f} (target variance {report.target_variance:.4f}), "
      f"elites {report.elites}")

# 2.-3. Model env from dataset states, rewarded by r_θ(s, a) − λ·U(s, a), rollouts of horizon 5.
reward = make_reward_model(obs_dim=11, act_dim=3)
env = TransformedEnv(
    EnsembleModelEnv(model, start_states=data["observation"], batch_size=[256], termination="hopper"),
    Compose(LearnedReward(reward), UncertaintyPenalty("max_aleatoric", lam=1.0), StepCounter(max_steps=5)),
)
actor = make_sac_actor(obs_dim=11, act_dim=3)
rollout = env.rollout(5, actor, break_when_any_done=False)
print("model rollout", tuple(rollout.shape), f"mean penalty {rollout['next', 'penalty'].mean():.4f}")

# 4. One reward step: raise r_θ on expert-like pairs relative to the agent's model rollouts.
loss_fn = MLIRLRewardLoss(reward)
opt = torch.optim.Adam(loss_fn.parameters(), lr=1e-4)
expert = data[:256].select("observation", "action")  # stands in for expert demos here
agent = rollout.reshape(-1).select("observation", "action")
loss = loss_fn(TensorDict(expert=expert, agent=agent))
loss["loss_reward"].backward()
opt.step()
print(f"loss_reward {loss['loss_reward']:.4f}")
