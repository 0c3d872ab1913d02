"""``MLIRLTrainer``: Offline ML-IRL as a collector-driven loop that alternates a policy and a reward optimiser.

One iteration:

1. a ``Collector`` over ``TransformedEnv(EnsembleModelEnv, LearnedReward → UncertaintyPenalty → StepCounter(h))``
   collects ``rollout_batch × h`` model transitions from dataset start states with the SAC actor, into a FIFO
   model buffer;
2. ``sac_updates_per_iter`` SAC (TorchRL ``SACLoss``) updates on minibatches that mix model transitions and real
   dataset transitions (``real_ratio``), drawn ``SAMPLE_CHUNK`` at a time and relabelled at sample time with the
   *current* ``r_θ(s, a) − λ·U(s, a)`` (``U = 0`` for real data; ``c·r_θ`` with ``reward_std``, which holds r_θ's
   spread over the data fixed); with ``bc_coef``, ``SACBCLoss`` adds TD3+BC's behaviour-cloning term on the real
   rows. **The dataset's true reward is never stored in the buffers**: it is kept apart for the evaluation metrics
   only;
3. every ``reward_every`` iterations, ``reward_steps`` steps of ``MLIRLRewardLoss``: the expert side from the demos,
   the agent side from model rollouts of the current policy started at the demos' initial states (or from the
   model buffer). With ``method="clare"``, ``CLARERewardLoss`` instead (CLARE: the demos and the
   model-certain pairs of dataset ∪ demos against model-buffer pairs; the policy phase is unchanged);
4. every ``eval_every`` iterations and after each of the final ``eval_last`` (the L10 window of
   ``torchrl_mlirl.protocol``): deterministic episodes in the real MuJoCo env, the percentage of the
   demonstrator's return, the D4RL-normalised score, and reward-recovery correlations (r_θ vs. the true reward on
   held-out expert transitions and on dataset transitions).

``method="oracle"`` is the oracle (MOPO on the true reward, no reward phase) and ``method="transfer"``
reward transfer (the same loop on a frozen r_θ loaded from ``reward_path``, no reward phase).

Everything needed to continue (networks, targets, α, reward net, optimisers, model buffer, RNG states, counters,
history) is checkpointed atomically; ``MLIRLTrainer(..., resume=True)`` continues a killed run.

Example (tiny sizes):
    >>> import tempfile, numpy as np, torch                                        # doctest: +SKIP
    >>> from torchrl_mlirl.trainers import MLIRLTrainer                             # doctest: +SKIP
    >>> trainer = MLIRLTrainer(config, transitions, demos, world_model, workdir)   # doctest: +SKIP
    >>> summary = trainer.train()                                                  # doctest: +SKIP
"""

from __future__ import annotations

import copy
import math
import os
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDict
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs import Compose, StepCounter, TransformedEnv
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.objectives import SACLoss, SoftUpdate
from tqdm.auto import tqdm

from ..checkpoint import (
    atomic_save,
    atomic_write_json,
    check_resume_config,
    remove_stale_tmp,
    rng_state,
    safe_load,
    seed_everything,
    set_rng_state,
)
from ..config import MODEL_BASED_METHODS, MLIRLConfig, upgrade_config
from ..data.datasets import validate_transitions
from ..data.demos import ExpertDemos
from ..device import resolve_device, restore_generator
from ..envs import EnsembleModelEnv, LearnedReward, UncertaintyPenalty, pair_uncertainty, rollout_until_done
from ..evaluation import run_summary, training_evaluation
from ..loggers import log_metrics, make_logger, rewind_logger
from ..metrics import pearson, spearman
from ..modules import GaussianEnsemble, make_qvalue, make_reward_model, make_sac_actor, resolve_termination
from ..objectives import CLARERewardLoss, MLIRLRewardLoss, SACBCLoss, clare_weights
from ..optim import adam, lr_factor
from ..protocol import is_eval_iteration
from ..tasks import get_task
from .sac import compile_loss, sac_step


class MLIRLTrainer:
    """Offline ML-IRL.

    Args:
        config: an :class:`~torchrl_mlirl.config.MLIRLConfig`.
        transitions: canonical TED transitions ``[N]`` (``torchrl_mlirl.data.load_transitions``). Only
            ``observation``, ``action``, ``("next", "observation")`` and the done flags enter training; the true
            ``("next", "reward")``, if present, is used for evaluation metrics only.
        demos: :class:`~torchrl_mlirl.data.ExpertDemos` (the expert side of the reward loss).
        world_model: a fitted :class:`GaussianEnsemble` (it is not trained here).
        workdir: folder for ``checkpoint.pt``, logs, ``summary.json`` and the curve plot.
        eval_expert: held-out expert transitions with true rewards, for the reward-recovery metric (optional).
        resume: continue from ``workdir/checkpoint.pt`` if it exists.
        termination_fn: the model rollouts' termination (``next_obs [*B, d] → bool [*B, 1]``), e.g. a fitted
            ``TerminationPredictor``; ``None``: ``resolve_termination(config.termination, task)`` (the task's
            own function by default; ``"learned"`` then raises: it needs a fitted predictor).
    """

    KEYS = ("observation", "action", ("next", "observation"), ("next", "terminated"), ("next", "done"))
    SAMPLE_CHUNK = 50
    """SAC minibatches drawn and relabelled together (one replay-buffer call and one r_θ forward for 50)."""
    REWARD_STD_PAIRS = 20_000
    """Dataset pairs over which ``reward_std`` measures r_θ's spread (a fixed sample, drawn once from the seed)."""

    def __init__(self, config: MLIRLConfig, transitions: TensorDict, demos: ExpertDemos,
                 world_model: GaussianEnsemble, workdir: str | os.PathLike, eval_expert: TensorDict | None = None,
                 resume: bool = True, termination_fn: Callable[[torch.Tensor], torch.Tensor] | None = None):
        self.cfg = cfg = config
        self.task = get_task(cfg.task)
        self.workdir = Path(workdir)
        self.workdir.mkdir(parents=True, exist_ok=True)
        if cfg.num_threads:
            torch.set_num_threads(cfg.num_threads)
        seed_everything(cfg.seed)
        self.device = resolve_device(cfg.device)
        self._check_inputs(transitions, demos, world_model)
        self.world_model = world_model.to(self.device).requires_grad_(False)
        self.world_model_record = {"fingerprint": world_model.fingerprint(), **(world_model.fit_record or {})}
        self.demos = demos
        # the order below is the order in which the networks draw their initial weights from the seeded RNG
        self._build_sac()
        self._build_reward(transitions, demos)
        self._build_buffers(transitions, eval_expert)
        self._build_envs(transitions, demos, termination_fn)
        self.state = {"iteration": 0, "sac_updates": 0, "reward_steps": 0, "model_frames": 0, "history": [],
                      "wall_clock_s": 0.0}
        self.logger = make_logger(cfg.logger, str(self.workdir), self.method)
        self.ckpt_path = self.workdir / "checkpoint.pt"
        remove_stale_tmp(self.workdir)  # what the atomic writes of a killed run left (checkpoint.pt.<random>.tmp)
        if resume and self.ckpt_path.exists():
            self.load_checkpoint(self.ckpt_path)
            rewind_logger(self.logger, self.state["sac_updates"])
            print(f"resuming from {self.ckpt_path}: iteration {self.state['iteration']}, "
                  f"{self.state['sac_updates']} SAC updates", flush=True)

    def _check_inputs(self, transitions: TensorDict, demos: ExpertDemos, world_model: GaussianEnsemble) -> None:
        """Dims of data, demos and world model, and the reward settings, checked before anything is built."""
        cfg, d, a = self.cfg, self.task.obs_dim, self.task.act_dim
        validate_transitions(transitions, task=cfg.task)
        if (world_model.obs_dim, world_model.act_dim) != (d, a):
            raise ValueError(f"world model has dims {(world_model.obs_dim, world_model.act_dim)}, task {cfg.task} has "
                             f"{(d, a)}")
        if demos.data["observation"].shape[-1] != d:
            raise ValueError(f"demos have obs dim {demos.data['observation'].shape[-1]}, task {cfg.task} has {d}")
        if cfg.method not in MODEL_BASED_METHODS:
            raise ValueError(f"method must be one of {MODEL_BASED_METHODS}, got {cfg.method!r}")
        if cfg.method == "oracle" and not world_model.predict_reward:
            raise ValueError("the oracle (method='oracle') needs a world model with predict_reward=True")
        if cfg.method == "transfer" and not cfg.reward_path:
            raise ValueError("reward transfer (method='transfer') needs reward_path")
        if cfg.method == "mlirl" and cfg.reward_agent_source not in ("rollouts", "buffer"):
            raise ValueError(f"unknown reward_agent_source {cfg.reward_agent_source!r}; choose 'rollouts' or 'buffer'")
        if cfg.method == "mlirl" and cfg.reward_agent_source == "buffer" and cfg.reward_estimator == "trajectory":
            raise ValueError("reward_estimator='trajectory' sums r_θ along trajectories, and reward_agent_source="
                             "'buffer' samples unordered model transitions: use reward_agent_source='rollouts' or "
                             "reward_estimator='mean'")
        lr_factor(cfg.lr_schedule, 0, cfg.num_iters, cfg.lr_final_fraction)  # raises on an unknown schedule
        lr_factor(cfg.reward_lr_schedule, 0, cfg.num_iters, field="reward_lr_schedule")
        if cfg.bc_coef < 0 or (cfg.bc_coef > 0 and round(cfg.batch_size * cfg.real_ratio) == 0):
            raise ValueError(f"bc_coef={cfg.bc_coef} needs bc_coef ≥ 0, and > 0 needs dataset rows in each SAC "
                             f"minibatch (real_ratio {cfg.real_ratio} × batch_size {cfg.batch_size} rounds to 0)")
        if cfg.reward_std is not None and not (math.isfinite(cfg.reward_std) and cfg.reward_std > 0):
            raise ValueError(f"reward_std must be a positive number or None, got {cfg.reward_std!r}")
        self.method = cfg.method
        self.oracle = cfg.method == "oracle"
        self.learns_reward = cfg.method in ("mlirl", "clare")

    def _build_sac(self) -> None:
        """The actor, the critics, ``SACLoss`` (compiled or not), its target updater and optimiser, and the
        evaluated policy (the actor or its moving average)."""
        cfg, d, a = self.cfg, self.task.obs_dim, self.task.act_dim
        self.actor = make_sac_actor(d, a, cfg.num_cells).to(self.device)
        self.qvalue = make_qvalue(d, a, cfg.num_cells, layer_norm=cfg.critic_layer_norm).to(self.device)
        target_entropy = cfg.target_entropy if cfg.target_entropy is not None else -a / 2
        self.sac_loss = SACLoss(self.actor, self.qvalue, num_qvalue_nets=cfg.num_qvalue_nets, loss_function="l2",
                                alpha_init=cfg.alpha_init, target_entropy=target_entropy, delay_qvalue=True,
                                action_spec=self.actor.spec)
        self.sac_loss.make_value_estimator(gamma=cfg.gamma)
        self.sac_loss.to(self.device)  # its α and target-entropy buffers
        # the loss the update calls (SAC, or SAC with the BC term on the dataset rows); compiled or not, the
        # parameters and the checkpointed state are self.sac_loss's
        loss = self.sac_loss if not cfg.bc_coef else SACBCLoss(self.sac_loss, coef=cfg.bc_coef)
        self._sac_forward = compile_loss(loss, cfg.sac_compile)
        self.target_updater = SoftUpdate(self.sac_loss, tau=cfg.tau)
        # the policy that is evaluated and gives the reward phase's agent side: the actor, or its moving average
        self.policy = self.actor if cfg.actor_ema is None else copy.deepcopy(self.actor).requires_grad_(False)
        self._ema_pairs = (list(self.policy.parameters()), list(self.actor.parameters()))
        self.sac_optim = adam(self._sac_param_groups(), lr=cfg.lr)

    def _sac_param_groups(self) -> list[dict]:
        """``SACLoss``'s parameters as Adam groups, each with its ``base_lr`` (the rate that ``lr_schedule``
        scales): one group at ``lr``, or with ``actor_lr`` set, the actor's parameters apart at ``actor_lr``."""
        cfg, named = self.cfg, list(self.sac_loss.named_parameters())
        if cfg.actor_lr is None:
            return [{"params": [p for _, p in named], "base_lr": cfg.lr}]
        actor = [p for n, p in named if n.startswith("actor_network_params.")]
        rest = [p for n, p in named if not n.startswith("actor_network_params.")]
        return [{"params": actor, "lr": cfg.actor_lr, "base_lr": cfg.actor_lr}, {"params": rest, "base_lr": cfg.lr}]

    def _build_reward(self, transitions: TensorDict, demos: ExpertDemos) -> None:
        """r_θ (frozen from ``reward_path`` for reward transfer), its loss (ML-IRL's or CLARE's) and optimiser."""
        cfg, d, a = self.cfg, self.task.obs_dim, self.task.act_dim
        self.reward = make_reward_model(d, a, cfg.reward_hidden, output_clamp=cfg.reward_clamp,
                                        output_activation=cfg.reward_output).to(self.device)
        self.clare_data = self.clare_stats = None
        if self.method == "clare":
            self.reward_loss = self._clare_loss(transitions, demos)
        else:
            self.reward_loss = MLIRLRewardLoss(self.reward, estimator=cfg.reward_estimator, gamma=cfg.reward_gamma,
                                               l2_coef=cfg.reward_l2, grad_penalty_coef=cfg.reward_grad_penalty)
        self.reward_optim = adam(self.reward_loss.parameters(), lr=cfg.reward_lr, weight_decay=cfg.reward_weight_decay)
        if cfg.method == "transfer":
            ck = safe_load(cfg.reward_path)
            self.reward.load_state_dict(ck["reward"] if "reward" in ck else ck)
            self.reward.requires_grad_(False)
        # reward_std: the factor c of c·r_θ that the policy sees, shared by reference with every LearnedReward
        self.reward_scale = torch.ones((), device=self.device)
        self._std_pairs = None
        if cfg.reward_std is not None and self.method != "oracle":
            n = transitions.shape[0]
            g = torch.Generator().manual_seed(cfg.seed + 3)
            idx = torch.randperm(n, generator=g)[: min(n, self.REWARD_STD_PAIRS)]
            self._std_pairs = transitions[idx].select("observation", "action").to(self.device)
            self.rescale_reward()

    def _build_buffers(self, transitions: TensorDict, eval_expert: TensorDict | None) -> None:
        """The real-data buffer (the true reward left out, but for the oracle), the FIFO model buffer, and the
        transitions the reward-recovery metrics read."""
        cfg = self.cfg
        ukey = ("uncertainty", cfg.penalty)
        n = transitions.shape[0]
        dev = self.device
        real = transitions.select(*self.KEYS).to(dev).clone()  # the true reward is left behind here...
        if self.oracle:  # ...except for the oracle baseline, which is trained on it by definition
            real.set(("next", "reward"), transitions["next", "reward"].reshape(n, 1).to(dev).clone())
            if not torch.isfinite(real["next", "reward"]).all():
                raise ValueError("the oracle needs the true reward, but the dataset's reward has NaN/inf values")
        else:
            real.set(("next", "reward"), torch.zeros(n, 1, device=dev))
        real.set(("next", *ukey), torch.zeros(n, 1, device=dev))
        self.relabel = None if self.oracle else Compose(*self._reward_transforms())
        self.real_buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(n, device=dev))
        self.real_buffer.extend(real)
        capacity = cfg.rollout_batch * cfg.horizon * cfg.model_retain_iters
        self.model_buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(capacity, device=dev))
        self.buffer_keys = (*self.KEYS, ("next", "reward"), ("next", *ukey))
        g = torch.Generator().manual_seed(cfg.seed)
        self.eval_dataset = None
        if ("next", "reward") in transitions.keys(include_nested=True):
            idx = torch.randperm(n, generator=g)[: min(n, 20_000)]
            sub = transitions[idx].select("observation", "action", ("next", "reward"))
            if torch.isfinite(sub["next", "reward"]).all():
                self.eval_dataset = sub.to(dev)
        self.eval_expert = (None if eval_expert is None
                            else eval_expert.select("observation", "action", ("next", "reward")).to(dev))

    def _build_envs(self, transitions: TensorDict, demos: ExpertDemos,
                    termination_fn: Callable[[torch.Tensor], torch.Tensor] | None) -> None:
        """The model envs (SAC's rollouts, the reward phase's agent side, the offline estimate) and the collector."""
        cfg, world_model = self.cfg, self.world_model
        termination = (termination_fn if termination_fn is not None
                       else resolve_termination(cfg.termination, self.task))
        if isinstance(termination, torch.nn.Module):  # a TerminationPredictor runs on the rollouts' device
            termination = termination.to(self.device)

        def model_env(starts: torch.Tensor, batch: int, seed: int, **kw) -> EnsembleModelEnv:
            """What the three model envs share: the world model, termination, device and rule."""
            return EnsembleModelEnv(world_model, starts, [batch], termination, seed=seed, device=self.device,
                                    termination_rule=cfg.termination_rule, **kw)

        self.model_env = TransformedEnv(
            model_env(transitions["observation"], cfg.rollout_batch, cfg.seed, uncertainty_kinds=(cfg.penalty,),
                      use_model_reward=self.oracle),
            Compose(*self._reward_transforms(), StepCounter(max_steps=cfg.horizon)),
        )
        starts = demos.initial_states().repeat_interleave(cfg.reward_rollouts_per_demo, 0).to(self.device)
        # the model env of the reward phase's agent side: the policy's rollouts from the demos' initial states
        self.agent_env = model_env(starts, starts.shape[0], cfg.seed + 1, uncertainty_kinds=())
        self._reward_starts = starts
        self.estimate_env = None  # the offline estimate of each evaluated policy (model_eval_rollouts)
        self._selected_policy = None  # the evaluated policy with the best estimate of the final window (_select)
        if cfg.model_eval_rollouts:
            init = demos.initial_states()
            self._estimate_starts = init[torch.arange(cfg.model_eval_rollouts) % init.shape[0]].to(self.device)
            self.estimate_env = TransformedEnv(
                model_env(self._estimate_starts, cfg.model_eval_rollouts, cfg.seed + 2,
                          uncertainty_kinds=(cfg.penalty,), use_model_reward=self.oracle),
                Compose(*self._reward_transforms()),
            )
        self.collector = Collector(self.model_env, self.actor, frames_per_batch=cfg.rollout_batch * cfg.horizon,
                                   total_frames=-1, reset_at_each_iter=True, auto_register_policy_transforms=False,
                                   exploration_type=ExplorationType.RANDOM, device=self.device)
        self._collector_iter = None

    def _reward_transforms(self) -> list:
        """``r_θ − λ·U`` for ML-IRL; ``r − λ·U`` (the env's or dataset's true reward) for the oracle."""
        pen = UncertaintyPenalty(self.cfg.penalty, self.cfg.penalty_coef)
        scale = None if self._std_pairs is None else self.reward_scale
        return [pen] if self.oracle else [LearnedReward(self.reward, scale=scale), pen]

    @torch.no_grad()
    def rescale_reward(self) -> float:
        """With ``reward_std``: set the policy's factor ``c = reward_std / std(r_θ)`` over the fixed dataset pairs
        (in place: every ``LearnedReward`` reads it); returns ``c`` (1 without ``reward_std``)."""
        if self._std_pairs is None:
            return 1.0
        std = self.reward(self._std_pairs.copy())["learned_reward"].std()
        self.reward_scale.copy_(self.cfg.reward_std / std.clamp_min(1e-6))
        return float(self.reward_scale)

    # ------------------------------------------------------------------------------------------------- steps
    def collect(self) -> TensorDict:
        """One collector batch of model rollouts ``[rollout_batch, h]`` into the model buffer."""
        if self._collector_iter is None:
            self._collector_iter = iter(self.collector)
        data = next(self._collector_iter)
        self.model_buffer.extend(data.reshape(-1).select(*self.buffer_keys))
        self.state["model_frames"] += data.numel()
        return data

    def sample_batch(self, num_batches: int | None = None) -> TensorDict:
        """A SAC minibatch ``[batch_size]`` (or ``num_batches`` of them, ``[num_batches, batch_size]``, drawn at
        once): ``real_ratio`` real and the rest model transitions, rewards from the current r_θ − λ·U."""
        cfg = self.cfg
        k = num_batches or 1
        n_real = int(round(cfg.batch_size * cfg.real_ratio))
        parts = []
        if n_real:
            parts.append(self.real_buffer.sample(k * n_real).select(*self.buffer_keys).reshape(k, n_real))
        n_model = cfg.batch_size - n_real
        parts.append(self.model_buffer.sample(k * n_model).select(*self.buffer_keys).reshape(k, n_model))
        batch = torch.cat(parts, 1)
        if cfg.bc_coef:  # the rows whose action is the dataset's, for SACBCLoss
            batch.set("real", (torch.arange(cfg.batch_size, device=batch.device) < n_real).expand(k, -1))
        # ML-IRL relabels the minibatches with the current r_θ (stored rewards go stale as θ moves); the oracle's
        # stored rewards are the true ones and never go stale.
        batch = batch if self.relabel is None else self.relabel(batch)
        return batch if num_batches else batch[0]

    def sac_update(self, batch: TensorDict) -> TensorDict:
        """One SAC step (actor, critics and α in one backward), the target update and, with ``actor_ema``, the
        moving average of the actor."""
        out = sac_step(self._sac_forward, self.sac_optim, self.target_updater, batch)
        if self.policy is not self.actor:
            with torch.no_grad():
                torch._foreach_lerp_(*self._ema_pairs, self.cfg.actor_ema)
        return out

    @torch.no_grad()
    def agent_batch(self) -> TensorDict:
        """The agent side of the reward loss (shape ``[R, T]`` with ``mask``, or a flat buffer sample)."""
        cfg = self.cfg
        if cfg.reward_agent_source == "buffer":
            return self.model_buffer.sample(len(self.demos.transitions(cfg.reward_horizon))).select("observation",
                                                                                                 "action")
        env = self.agent_env
        td = env.reset(TensorDict(observation=self._reward_starts, batch_size=env.batch_size), set_state=True)
        with set_exploration_type(ExplorationType.RANDOM):
            steps = rollout_until_done(env, self.policy, td, cfg.reward_horizon)
        return steps.select("observation", "action", "mask")

    def expert_batch(self) -> TensorDict:
        T = self.cfg.reward_horizon
        return self.demos.trajectories()[:, :T].to(self.device)

    def reward_update(self) -> TensorDict:
        """``reward_steps`` steps of the reward loss. ML-IRL: the agent side is refreshed once per phase; CLARE:
        each step draws ``clare_batch_size`` pairs of demos, dataset ∪ demos (with their weights) and model buffer."""
        if self.clare_data is not None:
            B = self.cfg.clare_batch_size
            for _ in range(self.cfg.reward_steps):
                out = self._reward_step(TensorDict(
                    expert=self._expert_pairs[torch.randint(self._expert_pairs.shape[0], (B,))],
                    data=self.clare_data[torch.randint(self.clare_data.shape[0], (B,))],
                    agent=self.model_buffer.sample(B).select("observation", "action")))
            out["agent_pairs"] = torch.tensor(float(B), device=self.device)
            return out
        agent = self.agent_batch()
        expert = self.expert_batch()
        if self.cfg.reward_estimator == "mean":
            agent = agent[agent["mask"]] if "mask" in agent.keys() else agent
            expert = expert[expert["mask"]]
        td = TensorDict(expert=expert, agent=agent)
        for _ in range(self.cfg.reward_steps):
            out = self._reward_step(td)
        out["agent_pairs"] = torch.tensor(float(agent["mask"].sum() if "mask" in agent.keys() else agent.numel()),
                                          device=self.device)
        return out

    def _reward_step(self, td: TensorDict) -> TensorDict:
        """One gradient step of the reward loss on ``td``; returns its (detached) terms."""
        out = self.reward_loss(td)
        loss = sum(v for k, v in out.items() if k.startswith("loss_"))
        self.reward_optim.zero_grad(set_to_none=True)
        loss.backward()
        self.reward_optim.step()
        self.state["reward_steps"] += 1
        return out.detach()

    def _clare_loss(self, transitions: TensorDict, demos: ExpertDemos) -> CLARERewardLoss:
        """CLARE's loss, and its data ``D = dataset ∪ demos`` with the weights β from the world model's
        uncertainty (:func:`~torchrl_mlirl.objectives.clare_weights`), computed once: the world model is fixed."""
        cfg = self.cfg
        self._expert_pairs = demos.transitions().select("observation", "action").to(self.device)
        obs = torch.cat([transitions["observation"].to(self.device), self._expert_pairs["observation"]])
        act = torch.cat([transitions["action"].to(self.device), self._expert_pairs["action"]])
        n_data = transitions.shape[0]
        is_expert = torch.arange(obs.shape[0], device=self.device) >= n_data
        u = pair_uncertainty(self.world_model, obs, act, cfg.clare_uncertainty, seed=cfg.seed)
        beta, z = clare_weights(u, is_expert, cfg.clare_threshold)
        self.clare_data = TensorDict(observation=obs, action=act, weight=beta, batch_size=[obs.shape[0]])
        u_bar = u / u.max()
        self.clare_stats = {"pairs": obs.shape[0], "expert_pairs": int(is_expert.sum()),
                            "certain_pairs": int((u_bar < cfg.clare_threshold).sum()),
                            "uncertain_expert_pairs": int((is_expert & (u_bar > cfg.clare_threshold)).sum()),
                            "certain_weight": float(beta.max()), "normalizer": z}
        return CLARERewardLoss(self.reward, normalizer=z, reg_coef=cfg.clare_reg_coef)

    # ------------------------------------------------------------------------------------------------- eval
    @torch.no_grad()
    def reward_correlations(self) -> dict[str, float | None]:
        """Pearson/Spearman of r_θ vs. the true reward (held-out expert and dataset transitions)."""
        out = {}
        for name, td in (("expert", self.eval_expert), ("dataset", self.eval_dataset)):
            if td is None:
                out[f"reward_pearson_{name}"] = out[f"reward_spearman_{name}"] = None
                continue
            r = self.reward(td.select("observation", "action").copy())["learned_reward"]
            for kind, fn in (("pearson", pearson), ("spearman", spearman)):
                v = fn(r, td["next", "reward"])
                out[f"reward_{kind}_{name}"] = v if np.isfinite(v) else None  # undefined for a constant reward
        return out

    @torch.no_grad()
    def model_estimate(self) -> dict[str, float]:
        """The evaluated policy's return in the world model under the training reward (``r_θ − λ·U``; the
        oracle's: the model's reward − λ·U), deterministic actions, from the demos' initial states up to the
        task's episode limit: ``model_return`` (mean over ``model_eval_rollouts``) and ``model_length``. The
        model's noise is reseeded each time, so successive policies meet the same draws; the global RNG is
        left as it was (training is unchanged)."""
        env, n = self.estimate_env, self.cfg.model_eval_rollouts
        with torch.random.fork_rng(devices=[]), set_exploration_type(ExplorationType.DETERMINISTIC):
            env.set_seed(self.cfg.seed + 2)
            td = env.reset(TensorDict(observation=self._estimate_starts, batch_size=[n]), set_state=True)
            steps = rollout_until_done(env, self.policy, td, self.task.max_episode_steps or 1000)
        mask = steps["mask"]
        ret = (steps["next", "reward"].reshape(mask.shape) * mask).sum(1)
        return {"model_return": float(ret.mean()), "model_length": float(mask.sum(1).float().mean())}

    def evaluate(self) -> dict:
        st = self.state
        ev = {"iteration": st["iteration"], "sac_updates": st["sac_updates"], "reward_steps": st["reward_steps"],
              **training_evaluation(self.task, self.policy, self.demos.mean_return, self.cfg.seed, st["iteration"],
                                    self.cfg.eval_episodes),
              **({} if self.oracle else self.reward_correlations()),
              **({} if self.estimate_env is None else self.model_estimate())}
        return ev

    # ------------------------------------------------------------------------------------------------- loop
    def run_iteration(self) -> dict[str, float]:
        """One iteration without evaluation or checkpoint: collect model rollouts, ``sac_updates_per_iter`` SAC
        updates on mixed minibatches, and (every ``reward_every`` iterations) the reward phase. Returns its logs."""
        cfg, st = self.cfg, self.state
        t0 = time.perf_counter()
        # the SAC learning rate of this iteration, from the budget in the config (not a train(num_iters) override)
        factor = lr_factor(cfg.lr_schedule, st["iteration"], cfg.num_iters, cfg.lr_final_fraction)
        for group in self.sac_optim.param_groups:
            group["lr"] = group["base_lr"] * factor
        lr = cfg.lr * factor
        data = self.collect()
        # model_reward: the mean per-step reward SAC sees on these rollouts (r_θ − λ·U; the oracle's: r − λ·U). In a
        # task that terminates, a policy whose reward is below 0 gains by ending its episode: near 0, it swings.
        logs = {"model_done_rate": float(data["next", "done"].float().mean()),
                "model_penalty": float(data["next", "penalty"].mean()),
                "model_reward": float(data["next", "reward"].mean()), "sac_lr": lr}
        # a broken world model (NaN/inf weights, a diverged fit) ends every rollout at once; the model env hides its
        # NaN states, so SAC would train silently on one-step episodes: stop here instead. (The share that ended
        # counts from 200 rollouts on: a tiny test model ends ~80% of 64 at once.)
        first = data[:, 0]  # the first step of each rollout, from dataset start states
        nonfinite = self.world_model.nonfinite_fraction(first["observation"][:1024], first["action"][:1024])
        ended = float(first["next", "terminated"].float().mean())
        if nonfinite > 0.5 or (ended >= 0.99 and first.shape[0] >= 200):
            raise RuntimeError(
                f"the world model's rollouts are broken at iteration {st['iteration']}: {nonfinite:.0%} of its "
                f"next-observation predictions are NaN/inf and {ended:.0%} of the rollouts ended at their first "
                "step. Check the world model (its file or fit: NaN/inf weights, a diverged fit, a holdout MSE far "
                f"above the target variance), that it was fitted on this dataset, and the {self.task.name} "
                "termination function"
            )
        t_collect = time.perf_counter()
        done = 0
        while done < cfg.sac_updates_per_iter:  # r_θ is fixed during the policy phase: draw minibatches in chunks
            chunk = self.sample_batch(min(self.SAMPLE_CHUNK, cfg.sac_updates_per_iter - done))
            for i in range(chunk.shape[0]):
                out = self.sac_update(chunk[i])
                st["sac_updates"] += 1
            done += chunk.shape[0]
        t_sac = time.perf_counter()
        logs.update({k: float(out[k]) for k in ("loss_actor", "loss_qvalue", "loss_alpha", "alpha", "entropy",
                                                 "loss_bc", "bc_mse") if k in out.keys()})
        if self.learns_reward and st["iteration"] % cfg.reward_every == 0:
            logs["reward_lr"] = cfg.reward_lr * lr_factor(cfg.reward_lr_schedule, st["iteration"], cfg.num_iters)
            for group in self.reward_optim.param_groups:
                group["lr"] = logs["reward_lr"]
            logs.update({k: float(v) for k, v in self.reward_update().items()})
            if self._std_pairs is not None:
                logs["reward_scale"] = self.rescale_reward()
        # where an iteration's wall-clock goes (seconds): the budget of a run is mostly these three and evaluation
        logs.update(time_collect_s=t_collect - t0, time_sac_s=t_sac - t_collect,
                    time_reward_s=time.perf_counter() - t_sac)
        st["iteration"] += 1
        return logs

    def train(self, num_iters: int | None = None) -> dict:
        """Run until ``num_iters`` iterations in total (default ``config.num_iters``); returns the summary."""
        cfg, st = self.cfg, self.state
        total = num_iters if num_iters is not None else cfg.num_iters
        bar = tqdm(total=total, initial=st["iteration"], unit="iter",
                   desc=f"{self.method} {self.task.name}")
        t0 = time.perf_counter()
        try:
            while st["iteration"] < total:
                logs = self.run_iteration()
                last = st["iteration"] >= total
                if is_eval_iteration(st["iteration"], total, cfg.eval_every, cfg.eval_last):
                    t_eval = time.perf_counter()
                    ev = self.evaluate()
                    logs["time_eval_s"] = time.perf_counter() - t_eval
                    st["history"].append(ev)
                    self._select(ev, total)
                    logs.update({f"eval_{k}": v for k, v in ev.items() if isinstance(v, (int, float))})
                    bar.set_postfix(ret=f"{ev['return_mean']:.0f}", demo=f"{self.demos.mean_return:.0f}")
                log_metrics(self.logger, logs, st["sac_updates"])
                bar.update(1)
                if st["iteration"] % cfg.checkpoint_every == 0 or last:
                    st["wall_clock_s"] += time.perf_counter() - t0
                    t0 = time.perf_counter()
                    self.save_checkpoint(self.ckpt_path)
        finally:
            bar.close()
        st["wall_clock_s"] += time.perf_counter() - t0
        summary = self.summary()
        atomic_write_json(summary, self.workdir / "summary.json")
        return summary

    def _select(self, ev: dict, total: int) -> None:
        """Keep the policy an offline user would deploy: within the final ``eval_last`` iterations, the one with
        the highest world-model estimate so far (``protocol.model_selection`` scores the same choice), saved
        with the checkpoint (``load_actor(run, which="selected")``). Reads no true reward."""
        if ev.get("model_return") is None or ev["iteration"] <= total - self.cfg.eval_last:
            return
        held = self.state.get("selected")
        if held is None or held["iteration"] <= total - self.cfg.eval_last or ev["model_return"] > held["model_return"]:
            self.state["selected"] = {k: ev[k] for k in ("iteration", "sac_updates", "model_return")}
            self._selected_policy = {k: v.detach().clone() for k, v in self.policy.state_dict().items()}

    def summary(self) -> dict:
        final = self.state["history"][-1] if self.state["history"] else {}
        st = self.state
        return run_summary(
            self.task.name, self.cfg.dataset_type, self.method, self.cfg.seed, self.demos,
            st["history"], window=self.cfg.eval_last, unit=self.cfg.sac_updates_per_iter, workdir=self.workdir,
            budget={"iterations": self.cfg.num_iters, "sac_updates": self.cfg.num_iters * self.cfg.sac_updates_per_iter},
            uses_true_reward=self.oracle,
            reward_pearson=final.get("reward_pearson_expert", final.get("reward_pearson_dataset")),
            reward_pearson_dataset=final.get("reward_pearson_dataset"),
            reward_spearman_expert=final.get("reward_spearman_expert"),
            reward_spearman_dataset=final.get("reward_spearman_dataset"),
            sac_updates=st["sac_updates"], reward_steps=st["reward_steps"], iterations=st["iteration"],
            wall_clock_s=st["wall_clock_s"], world_model=self.world_model_record, config=self.cfg.to_dict(),
            **({} if self.clare_stats is None else {"clare": self.clare_stats}),
        )

    def close(self) -> None:
        self.collector.shutdown()

    # ------------------------------------------------------------------------------------------------- files
    def save_checkpoint(self, path: str | os.PathLike) -> None:
        n = len(self.model_buffer)
        storage = self.model_buffer.storage
        atomic_save({
            "sac_loss": self.sac_loss.state_dict(), "sac_optim": self.sac_optim.state_dict(),
            **({} if self.policy is self.actor else {"actor_ema": self.policy.state_dict()}),
            **({} if self._selected_policy is None else {"selected_policy": self._selected_policy}),
            "reward": self.reward.state_dict(), "reward_optim": self.reward_optim.state_dict(),
            "model_buffer": storage[:n].to_dict() if n else {}, "model_buffer_len": n,
            "model_buffer_writer": self.model_buffer._writer.state_dict(),
            "model_env_rng": self.model_env.base_env.rng.get_state(), "agent_env_rng": self.agent_env.rng.get_state(),
            "rng": rng_state(), "state": self.state, "config": self.cfg.to_dict(),
        }, path)

    def load_checkpoint(self, path: str | os.PathLike) -> None:
        ck = safe_load(path)
        check_resume_config(upgrade_config(ck.get("config")), self.cfg.to_dict(), path, defaults=MLIRLConfig().to_dict())
        self.sac_loss.load_state_dict(ck["sac_loss"])
        if self.policy is not self.actor:
            self.policy.load_state_dict(ck["actor_ema"])
        self._selected_policy = ck.get("selected_policy")
        base_lrs = [g["base_lr"] for g in self.sac_optim.param_groups]
        self.sac_optim.load_state_dict(ck["sac_optim"])
        for group, base_lr in zip(self.sac_optim.param_groups, base_lrs):  # a checkpoint from before ``actor_lr``
            group.setdefault("base_lr", base_lr)
        self.reward.load_state_dict(ck["reward"])
        self.rescale_reward()  # c is a function of θ and the fixed pairs: recomputed, not stored
        self.reward_optim.load_state_dict(ck["reward_optim"])
        n = ck["model_buffer_len"]
        if n:
            # same storage positions as before; the FIFO cursor is restored after the refill
            self.model_buffer.extend(TensorDict(ck["model_buffer"], batch_size=[n]).to(self.device))
            self.model_buffer._writer.load_state_dict(ck["model_buffer_writer"])
        # (saved on another device, the envs' generator states do not fit: reseeded, see restore_generator;
        # checkpoints written before the rename call the agent env's reward_env_rng)
        it = ck["state"]["iteration"]
        restore_generator(self.model_env.base_env.rng, ck["model_env_rng"], self.cfg.seed + it)
        restore_generator(self.agent_env.rng, ck["agent_env_rng"] if "agent_env_rng" in ck else ck["reward_env_rng"],
                          self.cfg.seed + 1 + it)
        set_rng_state(ck["rng"])
        self.state = ck["state"]
