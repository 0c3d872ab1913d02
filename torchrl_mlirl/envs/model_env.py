"""``EnsembleModelEnv``: a batched TorchRL ``ModelBasedEnvBase`` that steps a :class:`GaussianEnsemble`.

Each ``step`` samples ``s'`` from a random elite per row, applies the task's termination function (to that
sample; with ``termination_rule="any_elite"`` a row also ends where any elite's own sample meets it), ends rows whose
prediction is non-finite or exploding (``|s'| > max_abs_state``; their ``s'`` is replaced by ``s`` so no NaN
reaches SAC), and writes the ensemble uncertainty that penalties need under ``("uncertainty", kind)`` (and, with
``member_stats=True``, the per-member ``ensemble_loc``/``ensemble_scale``/``ensemble_sample`` ``[B, E, d]``).
The reward is zero (a :class:`LearnedReward` transform sets it), or the ensemble's reward head with
``use_model_reward=True`` (the oracle baseline, which uses the true reward). With no ``uncertainty_kinds`` and no
``member_stats`` (the reward step's rollouts), a step evaluates only each row's chosen elite: 1/E of the work, the
same distribution of ``s'``.

``reset()`` — plain, from a collector, or the auto-reset after ``done`` — draws fresh start states uniformly from
``start_states`` (dataset states for policy training, expert initial states for the reward step);
``reset(td, set_state=True)`` starts from ``td["observation"]``.

Example:
    >>> import torch
    >>> from torchrl.envs.utils import check_env_specs
    >>> from torchrl_mlirl.modules import GaussianEnsemble
    >>> from torchrl_mlirl.envs import EnsembleModelEnv
    >>> model = GaussianEnsemble(11, 3, num_members=3, num_elites=2, hidden=(32, 32))
    >>> env = EnsembleModelEnv(model, start_states=torch.randn(100, 11) * 0.1 + 1.0, batch_size=[16],
    ...                        termination="hopper")
    >>> check_env_specs(env)
    >>> env.rollout(4, break_when_any_done=False)["next", "uncertainty", "max_aleatoric"].shape
    torch.Size([16, 4, 1])
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.envs.model_based import ModelBasedEnvBase

from ..modules.ensemble import GaussianEnsemble
from .penalty import PENALTY_KINDS, compute_uncertainty
from .termination import get_termination_fn

TERMINATION_RULES = ("sampled", "any_elite")
"""Which predicted next states the termination function reads: ``sampled``, the state the row moves to (one elite's
sample); ``any_elite``, also every elite's own sample, so that a row ends where any elite predicts the end (a
pessimistic termination, in the spirit of MOReL's halt where the models disagree)."""


def rollout_terminations(termination_fn: Callable[[torch.Tensor], torch.Tensor], next_obs: torch.Tensor,
                         step: dict[str, torch.Tensor], elites: torch.Tensor, rule: str) -> torch.Tensor:
    """``terminated [B, 1]`` of one model step by ``rule`` (``TERMINATION_RULES``): ``termination_fn`` on the
    sampled ``next_obs [B, d]``, or, for ``any_elite``, on every elite's sample ``step["member_sample"][elites]``
    (``[K, B, d]``; the sampled state is one of them), ended where any elite's does."""
    states = step["member_sample"][elites] if rule == "any_elite" else next_obs.unsqueeze(0)
    return termination_fn(states.flatten(0, 1)).reshape(states.shape[0], -1, 1).any(0)


class EnsembleModelEnv(ModelBasedEnvBase):
    """Batched model env over a :class:`GaussianEnsemble`.

    Args:
        world_model: the fitted ensemble (shared, not copied: refits show up at once).
        start_states: ``[N, obs_dim]`` states that resets draw from.
        batch_size: ``[B]``, the number of parallel model rollouts.
        termination: a task name (``hopper``, ``walker2d``, ``halfcheetah``, ``never``) or a function
            ``next_obs [*B, d] → bool [*B, 1]``.
        uncertainty_kinds: penalty kinds to precompute under ``("uncertainty", kind)`` (see ``PENALTY_KINDS``).
        member_stats: also write the per-member tensors ``[B, E, d]`` (memory-heavy; for custom penalties).
        max_abs_state: rows with any ``|s'_j|`` above this (or non-finite) terminate.
        use_model_reward: take the reward from the ensemble's reward head (needs ``predict_reward=True``).
        seed: seed of the env's own generator (start states and model noise).
        termination_rule: one of ``TERMINATION_RULES``; ``any_elite`` evaluates every member at each step (as
            the uncertainty kinds do), so it costs nothing more where those are asked for.
    """

    _supports_set_state = True

    def __init__(
        self,
        world_model: GaussianEnsemble,
        start_states: torch.Tensor,
        batch_size: Sequence[int] | torch.Size,
        termination: str | Callable[[torch.Tensor], torch.Tensor] = "never",
        uncertainty_kinds: Sequence[str] = PENALTY_KINDS,
        member_stats: bool = False,
        max_abs_state: float = 1e3,
        use_model_reward: bool = False,
        seed: int | None = None,
        device: str | torch.device = "cpu",
        termination_rule: str = "sampled",
    ):
        super().__init__(world_model, device=device, batch_size=torch.Size(batch_size))
        if len(self.batch_size) != 1:
            raise ValueError(f"batch_size must be [B], got {list(self.batch_size)}")
        unknown = set(uncertainty_kinds) - set(PENALTY_KINDS)
        if unknown:
            raise ValueError(f"unknown uncertainty kinds {sorted(unknown)}; known: {PENALTY_KINDS}")
        if use_model_reward and not world_model.predict_reward:
            raise ValueError("use_model_reward=True needs a GaussianEnsemble with predict_reward=True")
        if termination_rule not in TERMINATION_RULES:
            raise ValueError(f"unknown termination_rule {termination_rule!r}; known: {TERMINATION_RULES}")
        self.termination_fn = get_termination_fn(termination) if isinstance(termination, str) else termination
        self.termination_rule = termination_rule
        self.uncertainty_kinds = tuple(uncertainty_kinds)
        self.member_stats = bool(member_stats)
        self.max_abs_state = float(max_abs_state)
        self.use_model_reward = bool(use_model_reward)
        self.rng = torch.Generator(device=device)
        self.rng.manual_seed(int(torch.initial_seed() if seed is None else seed) % (2**63))
        self.set_start_states(start_states)

        bs, d, E = self.batch_size, world_model.obs_dim, world_model.num_members
        obs_spec = Composite(observation=Unbounded((*bs, d)), shape=bs)
        if self.uncertainty_kinds:
            obs_spec["uncertainty"] = Composite({k: Unbounded((*bs, 1)) for k in self.uncertainty_kinds}, shape=bs)
        if self.member_stats:
            for k in ("ensemble_loc", "ensemble_scale", "ensemble_sample"):
                obs_spec[k] = Unbounded((*bs, E, d))
        self.observation_spec = obs_spec
        self.state_spec = Composite(observation=Unbounded((*bs, d)), shape=bs)
        self.action_spec = Bounded(-1.0, 1.0, (*bs, world_model.act_dim))
        self.reward_spec = Unbounded((*bs, 1))

    def set_start_states(self, start_states: torch.Tensor) -> None:
        """Replace the states that resets draw from (``[N, obs_dim]``, finite)."""
        start_states = torch.as_tensor(start_states, dtype=torch.float32, device=self.device)
        d = self.world_model.obs_dim
        if start_states.dim() != 2 or start_states.shape[-1] != d or start_states.shape[0] == 0:
            raise ValueError(f"start_states must be [N, {d}] with N > 0, got {tuple(start_states.shape)}")
        if not torch.isfinite(start_states).all():
            raise ValueError("start_states hold NaN/inf values")
        self.start_states = start_states

    def _set_seed(self, seed: int | None) -> None:
        if seed is not None:
            self.rng.manual_seed(int(seed) % (2**63))

    def _empty_stats(self, td: TensorDict) -> TensorDict:
        bs, d, E = self.batch_size, self.world_model.obs_dim, self.world_model.num_members
        if self.uncertainty_kinds:
            td["uncertainty"] = TensorDict({k: torch.zeros(*bs, 1, device=self.device) for k in self.uncertainty_kinds},
                                           batch_size=bs)
        if self.member_stats:
            for k in ("ensemble_loc", "ensemble_scale", "ensemble_sample"):
                td[k] = torch.zeros(*bs, E, d, device=self.device)
        return td

    def _reset(self, tensordict: TensorDictBase | None = None, set_state: bool = False, **kwargs) -> TensorDictBase:
        obs = None
        if tensordict is not None and set_state:
            obs = tensordict.get("observation", None)
            if obs is None:
                raise KeyError("reset(td, set_state=True) needs td['observation']")
        if obs is None:
            idx = torch.randint(self.start_states.shape[0], self.batch_size, generator=self.rng, device=self.device)
            obs = self.start_states[idx]
        z = torch.zeros(*self.batch_size, 1, dtype=torch.bool, device=self.device)
        td = TensorDict(observation=obs.clone(), done=z, terminated=z.clone(), batch_size=self.batch_size,
                        device=self.device)
        return self._empty_stats(td)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        obs, act = tensordict.get("observation"), tensordict.get("action")
        needs_members = bool(self.uncertainty_kinds) or self.member_stats or self.termination_rule == "any_elite"
        out = self.world_model.sample_step(obs, act, generator=self.rng, all_members=needs_members)
        nxt = out["next_observation"]
        invalid = ~torch.isfinite(nxt).all(-1, keepdim=True) | (nxt.abs() > self.max_abs_state).any(-1, keepdim=True)
        nxt = torch.where(invalid, obs, nxt)
        terminated = rollout_terminations(self.termination_fn, nxt, out, self.world_model.elites,
                                          self.termination_rule) | invalid
        if self.use_model_reward:
            reward = torch.nan_to_num(out["reward"], nan=0.0, posinf=0.0, neginf=0.0)
        else:
            reward = torch.zeros(*self.batch_size, 1, device=self.device)
        td = TensorDict(observation=nxt, reward=reward, done=terminated.clone(), terminated=terminated,
                        batch_size=self.batch_size, device=self.device)
        if not needs_members:
            return td
        lim = self.max_abs_state
        stats = {k: torch.nan_to_num(out[f"member_{k}"], nan=lim, posinf=lim, neginf=-lim).clamp(-lim, lim)
                 for k in ("loc", "scale", "sample")}
        if self.uncertainty_kinds:
            td["uncertainty"] = TensorDict(
                {k: compute_uncertainty(k, stats["loc"], stats["scale"], stats["sample"]) for k in self.uncertainty_kinds},
                batch_size=self.batch_size,
            )
        if self.member_stats:
            for k, v in stats.items():
                td[f"ensemble_{k}"] = v.transpose(0, 1)
        return td
