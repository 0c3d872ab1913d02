"""Online SAC on the real MuJoCo env (TorchRL ``SACLoss`` + ``Collector``), used to build D4RL-style data.

It trains until its (stochastic, by default) return is confirmed within ``target_tolerance`` of ``target_return``
(D4RL's "medium" policy: one third of the expert's return; see ``OnlineSACConfig``), checkpointing the whole state
(networks, targets, α, optimiser, replay buffer, RNG, counters) atomically at every evaluation so that a killed run
resumes.

Example:
    >>> import tempfile
    >>> from torchrl_mlirl.trainers.sac import OnlineSACConfig, OnlineSACTrainer
    >>> cfg = OnlineSACConfig(total_frames=300, init_random_frames=200, frames_per_batch=100, eval_every=300,
    ...                       eval_episodes=1, eval_max_steps=20, batch_size=32, num_cells=(32, 32), utd=0.2)
    >>> trainer = OnlineSACTrainer("hopper", cfg, tempfile.mkdtemp(), logger=None)
    >>> state = trainer.train()
    >>> state["frames"], state["updates"], len(trainer.replay_buffer)
    (300, 40, 300)
"""

from __future__ import annotations

import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import torch
from tensordict import TensorDict
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs.utils import ExplorationType
from torchrl.objectives import LossModule, SACLoss, SoftUpdate
from tqdm.auto import tqdm

from ..checkpoint import atomic_save, rng_state, safe_load, set_rng_state
from ..envs.real_env import make_real_env
from ..evaluation import evaluate_policy
from ..loggers import log_metrics, make_logger, rewind_logger
from ..modules.actor_critic import make_qvalue, make_sac_actor
from ..optim import adam
from ..tasks import get_task

TRANSITION_KEYS = (
    "observation",
    "action",
    ("next", "observation"),
    ("next", "reward"),
    ("next", "terminated"),
    ("next", "truncated"),
    ("next", "done"),
)


def compile_loss(loss_module: LossModule, backend: str | None):
    """``loss_module`` under ``torch.compile(backend=backend)`` (forward and its backward), or itself for ``None``.

    The compiled wrapper shares the module's parameters and state, so optimisers, target updaters and checkpoints
    keep using ``loss_module``. Example::

        >>> from torchrl.objectives import SACLoss
        >>> from torchrl_mlirl.modules import make_qvalue, make_sac_actor
        >>> actor, qvalue = make_sac_actor(3, 1, (8,)), make_qvalue(3, 1, (8,))
        >>> loss = SACLoss(actor, qvalue, action_spec=actor.spec)
        >>> compile_loss(loss, None) is loss
        True
    """
    if backend is None:
        return loss_module
    backends = torch._dynamo.list_backends(exclude_tags=())
    if backend not in backends:
        raise ValueError(f"unknown torch.compile backend {backend!r}; available: {sorted(backends)}")
    return torch.compile(loss_module, backend=backend)


def sac_step(loss_module: SACLoss, optimizer: torch.optim.Optimizer, target_updater: SoftUpdate,
             batch: TensorDict) -> TensorDict:
    """One SAC update: every ``loss_*`` term of ``loss_module`` (actor, critics, α, and ``SACBCLoss``'s BC term) in
    a single backward (their gradients do not interact: the actor loss uses detached critic parameters and the α
    loss a detached log-prob), then the target update. ``loss_module`` may be the :func:`compile_loss` wrapper of
    the ``SACLoss`` (or of a loss around it) that ``target_updater`` tracks."""
    out = loss_module(batch)
    loss = sum(out[k] for k in out.keys() if k.startswith("loss_"))
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    optimizer.step()
    target_updater.step()
    return out.detach()


@dataclass
class OnlineSACConfig:
    total_frames: int = 1_000_000
    """Environment steps at most (training also stops once ``target_return`` is reached)."""
    init_random_frames: int = 5_000
    """Steps of the uniform-random policy before learning starts."""
    frames_per_batch: int = 1_000
    """Steps collected between rounds of updates."""
    utd: float = 1.0
    """Gradient updates per environment step."""
    batch_size: int = 256
    """SAC minibatch size."""
    lr: float = 3e-4
    """Adam learning rate of actor, critics and temperature."""
    gamma: float = 0.99
    """Discount."""
    tau: float = 0.005
    """Polyak rate of the target critics (``SoftUpdate(tau=...)``), applied after every update."""
    alpha_init: float = 1.0
    """Initial entropy temperature."""
    target_entropy: float | str = "auto"
    """``"auto"`` (−|A|) or a number."""
    num_cells: tuple[int, ...] = (256, 256)
    """Hidden sizes of actor and critics (D4RL's SAC used 2×256)."""
    buffer_size: int = 2_000_000
    """Replay capacity; the whole buffer becomes the ``medium-replay`` dataset."""
    eval_every: int = 5_000
    """Environment steps between evaluations (and checkpoints)."""
    eval_every_near_target: int | None = 1_000
    """Once an evaluation scores at least ``near_target`` × ``target_return``, evaluate every this many steps
    instead, so that the run stops close to the target (hopper's return can double within 5k steps)."""
    near_target: float = 0.5
    """See ``eval_every_near_target``."""
    eval_episodes: int = 10
    """Episodes per evaluation."""
    eval_max_steps: int = 1_000
    """Step limit of an evaluation episode."""
    eval_stochastic: bool = True
    """Score the stochastic policy for the stopping rule (the ``medium`` dataset is sampled from it); the
    deterministic return is logged too."""
    target_return: float | None = None
    """Stop once the policy's return is confirmed close to this (see ``target_tolerance``; ``None``: train
    ``total_frames``)."""
    target_tolerance: float = 0.15
    """Stopping band, as a fraction of ``|target_return|``. An evaluation that reaches ``target − tolerance``
    triggers a confirmation with ``confirm_episodes`` more episodes; the run stops if their mean reaches it too
    (a confirmed mean above ``target + tolerance`` stops it as well, flagged ``overshoot``). With 10 episodes
    alone hopper's estimate has a ±25% standard error, and stopping at the first estimate above the target gave
    medium datasets at 128% and 139% of it: hopper's return can jump from 950 to 1300 within 3k steps."""
    confirm_episodes: int = 50
    """Episodes of the confirmation evaluation (``0``: stop on the evaluation itself)."""
    snapshots: bool = False
    """Also save the actor's ``state_dict`` at every evaluation, as ``workdir/snapshots/actor_<frames>.pt``
    (``snapshot_path``): a policy of a given level can then be picked from the run afterwards (the medium
    policy of ``torchrl_mlirl.demonstrator_data``)."""
    seed: int = 0
    """Seed of torch, the env and the buffer sampling."""
    num_threads: int | None = None
    """``torch.set_num_threads`` for this run (``None``: leave as is)."""


class OnlineSACTrainer:
    """Online SAC with a resumable state in ``workdir/checkpoint.pt``.

    Args:
        task: task name (``"hopper"``) or Gymnasium id.
        config: an :class:`OnlineSACConfig`.
        workdir: folder for the checkpoint, the CSV logs and ``policy.pt``.
        logger: ``"csv"`` (default), ``"tensorboard"``, ``"wandb"`` or ``None``.
    """

    def __init__(self, task: str, config: OnlineSACConfig, workdir: str | os.PathLike, logger: str | None = "csv"):
        self.task = get_task(task)
        self.cfg = config
        self.workdir = Path(workdir)
        self.workdir.mkdir(parents=True, exist_ok=True)
        if config.num_threads:
            torch.set_num_threads(config.num_threads)
        torch.manual_seed(config.seed)
        obs_dim, act_dim = self.task.obs_dim, self.task.act_dim
        self.actor = make_sac_actor(obs_dim, act_dim, config.num_cells)
        self.qvalue = make_qvalue(obs_dim, act_dim, config.num_cells)
        self.loss = SACLoss(
            self.actor,
            self.qvalue,
            num_qvalue_nets=2,
            loss_function="l2",
            alpha_init=config.alpha_init,
            target_entropy=config.target_entropy,
            delay_qvalue=True,
            action_spec=self.actor.spec,
        )
        self.loss.make_value_estimator(gamma=config.gamma)
        self.updater = SoftUpdate(self.loss, tau=config.tau)
        self.optimizer = adam(self.loss.parameters(), lr=config.lr)
        self.replay_buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(config.buffer_size))
        self.logger = make_logger(logger, str(self.workdir), "sac")
        self.state = {"frames": 0, "updates": 0, "history": [], "reached_target": False, "wall_clock_s": 0.0}
        self.ckpt_path = self.workdir / "checkpoint.pt"
        if self.ckpt_path.exists():
            self._load()

    # ----------------------------------------------------------------------------------------------- state
    def _save(self) -> None:
        n = len(self.replay_buffer)
        data = self.replay_buffer[:n].select(*TRANSITION_KEYS).to_dict() if n else {}
        atomic_save(
            {
                "loss": self.loss.state_dict(),
                "optimizer": self.optimizer.state_dict(),
                "buffer": data,
                "buffer_len": n,
                "state": self.state,
                "rng": rng_state(),
                "config": asdict(self.cfg),
            },
            self.ckpt_path,
        )

    def _load(self) -> None:
        ck = safe_load(self.ckpt_path)
        self.loss.load_state_dict(ck["loss"])
        self.optimizer.load_state_dict(ck["optimizer"])
        self.state = ck["state"]
        set_rng_state(ck["rng"])
        rewind_logger(self.logger, self.state["frames"])
        n = ck["buffer_len"]
        if n:
            data = TensorDict(ck["buffer"], batch_size=[n])
            if not self.state["reached_target"]:
                # The interrupted episode ends here: the next stored step starts a new one.
                data["next", "truncated"][-1] = True
                data["next", "done"][-1] = True
            self.replay_buffer.extend(data)

    # ----------------------------------------------------------------------------------------------- train
    def _update(self) -> dict[str, float]:
        out = sac_step(self.loss, self.optimizer, self.updater, self.replay_buffer.sample(self.cfg.batch_size))
        return {"loss_actor": out["loss_actor"].item(), "loss_qvalue": out["loss_qvalue"].item(),
                "alpha": out["alpha"].item()}

    def _evaluate(self) -> dict[str, float]:
        env = make_real_env(self.task.name, seed=self.cfg.seed + 10_000 + self.state["frames"])
        det = evaluate_policy(env, self.actor, self.cfg.eval_episodes, True, self.cfg.eval_max_steps)
        sto = evaluate_policy(env, self.actor, self.cfg.eval_episodes, False, self.cfg.eval_max_steps)
        env.close()
        return {"frames": self.state["frames"], "return_deterministic": det.mean, "return_stochastic": sto.mean,
                "return_stochastic_std": sto.std}

    def _check_target(self, ev: dict, score: float) -> bool:
        """The stopping rule of ``target_return`` / ``target_tolerance`` / ``confirm_episodes``; adds the
        confirmation's numbers to ``ev``. True when the run should stop."""
        cfg = self.cfg
        if cfg.target_return is None:
            return False
        band = cfg.target_tolerance * abs(cfg.target_return)
        if score < cfg.target_return - band:
            return False
        if cfg.confirm_episodes:
            env = make_real_env(self.task.name, seed=cfg.seed + 20_000 + self.state["frames"])
            res = evaluate_policy(env, self.actor, cfg.confirm_episodes, deterministic=not cfg.eval_stochastic,
                                  max_steps=cfg.eval_max_steps)
            env.close()
            score = res.mean
            ev.update(confirmed_return=res.mean, confirmed_return_std=res.std,
                      confirmed_episodes=cfg.confirm_episodes)
        if score < cfg.target_return - band:
            return False
        ev["overshoot"] = bool(score > cfg.target_return + band)
        return True

    def train(self) -> dict:
        """Train until ``total_frames`` or ``target_return``; returns the state (counters, eval history).

        Calling it again after ``total_frames`` was raised continues the run."""
        cfg, st = self.cfg, self.state
        remaining = cfg.total_frames - st["frames"]
        if st["reached_target"] or remaining <= 0:
            return st
        # Round to whole batches: the collector wants multiples of frames_per_batch.
        remaining = -(-remaining // cfg.frames_per_batch) * cfg.frames_per_batch
        init_random = max(0, cfg.init_random_frames - st["frames"])
        init_random = -(-init_random // cfg.frames_per_batch) * cfg.frames_per_batch
        env = make_real_env(self.task.name, seed=cfg.seed + st["frames"])
        collector = Collector(
            env, self.actor, frames_per_batch=cfg.frames_per_batch, total_frames=remaining,
            init_random_frames=init_random or None, exploration_type=ExplorationType.RANDOM,
            auto_register_policy_transforms=False,
        )
        next_eval = (st["frames"] // cfg.eval_every + 1) * cfg.eval_every
        t0 = time.perf_counter()
        bar = tqdm(total=cfg.total_frames, initial=st["frames"], desc=f"SAC {self.task.name}", unit="step")
        try:
            for data in collector:
                self.replay_buffer.extend(data.reshape(-1).select(*TRANSITION_KEYS))
                st["frames"] += data.numel()
                bar.update(data.numel())
                if st["frames"] >= cfg.init_random_frames:
                    logs = {}
                    for _ in range(int(cfg.utd * data.numel())):
                        logs = self._update()
                        st["updates"] += 1
                    log_metrics(self.logger, logs, st["frames"])
                if st["frames"] >= next_eval or st["frames"] >= cfg.total_frames:
                    ev = self._evaluate()
                    st["history"].append(ev)
                    score = ev["return_stochastic" if cfg.eval_stochastic else "return_deterministic"]
                    near = (cfg.target_return is not None and cfg.eval_every_near_target
                            and score >= cfg.near_target * cfg.target_return)
                    next_eval = st["frames"] + (cfg.eval_every_near_target if near else cfg.eval_every)
                    bar.set_postfix(ret=f"{score:.0f}", target=cfg.target_return)
                    st["reached_target"] = self._check_target(ev, score)
                    log_metrics(self.logger, {k: v for k, v in ev.items() if k not in ("frames", "overshoot")},
                                st["frames"])
                    st["wall_clock_s"] += time.perf_counter() - t0
                    t0 = time.perf_counter()
                    if cfg.snapshots:
                        atomic_save(self.actor.state_dict(), self.snapshot_path(st["frames"]))
                    self._save()
                    if st["reached_target"]:
                        break
        finally:
            collector.shutdown()
            bar.close()
        st["wall_clock_s"] += time.perf_counter() - t0
        self._save()
        return st

    def snapshot_path(self, frames: int) -> Path:
        """Where ``snapshots=True`` keeps the actor evaluated at ``frames`` environment steps."""
        return self.workdir / "snapshots" / f"actor_{frames:09d}.pt"

    def transitions(self) -> TensorDict:
        """All transitions collected so far (``[N]``, TED keys), in collection order."""
        return self.replay_buffer[: len(self.replay_buffer)].select(*TRANSITION_KEYS)
