"""A probabilistic dynamics ensemble: E Gaussian MLPs stored as one set of ``[E, in, out]`` weights.

Each member predicts the state change ``Δs = s' − s`` (and, optionally, the reward) as a diagonal Gaussian
``N(μ_i(s, a), exp(lv_i(s, a)))``. Members are a leading parameter dimension evaluated with ``torch.baddbmm``:
there is no Python loop over members. The defaults follow the ML-IRL reference code (after MOPO's): 7 members,
5 elites, 4×200 SiLU, separate mean and log-variance heads, learned soft log-variance bounds, per-layer
weight decay, inputs normalised with dataset statistics and clipped to ±10, raw (unnormalised) targets.

Example:
    >>> import torch
    >>> from torchrl_mlirl.modules import GaussianEnsemble
    >>> model = GaussianEnsemble(obs_dim=11, act_dim=3, num_members=4, num_elites=2, hidden=(32, 32))
    >>> mean, logvar = model(torch.randn(8, 11), torch.randn(8, 3))      # shared input [B, D]
    >>> mean.shape, logvar.shape                                          # [E, B, obs_dim]
    (torch.Size([4, 8, 11]), torch.Size([4, 8, 11]))
    >>> step = model.sample_step(torch.randn(8, 11), torch.rand(8, 3) * 2 - 1)
    >>> step["next_observation"].shape, step["member_sample"].shape
    (torch.Size([8, 11]), torch.Size([4, 8, 11]))
"""

from __future__ import annotations

import hashlib
import math
import os
from collections.abc import Sequence
from typing import TYPE_CHECKING

import torch
from tensordict import TensorDict
from torch import nn

from ..checkpoint import atomic_save, safe_load

if TYPE_CHECKING:
    from .ensemble_fit import FitConfig, FitReport


class BatchedLinear(nn.Module):
    """``E`` independent linear layers: ``x [E, B, in] → x @ W [E, in, out] + b [E, 1, out]``.

    Init as the reference: truncated normal with σ = 1/(2√in), cut at ±2σ; zero bias.
    """

    def __init__(self, num_members: int, in_features: int, out_features: int):
        super().__init__()
        self.weight = nn.Parameter(torch.empty(num_members, in_features, out_features))
        self.bias = nn.Parameter(torch.zeros(num_members, 1, out_features))
        std = 1.0 / (2.0 * math.sqrt(in_features))
        nn.init.trunc_normal_(self.weight, std=std, a=-2 * std, b=2 * std)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.baddbmm(self.bias, x, self.weight)


class GaussianEnsemble(nn.Module):
    """An ensemble of ``num_members`` Gaussian MLPs on ``[normalise(s), normalise(a)]``.

    Args:
        obs_dim, act_dim: sizes of observations and actions.
        num_members: ensemble size ``E`` (leading parameter dim).
        num_elites: members used to sample next states (the best on the holdout after ``fit``).
        hidden: hidden widths (4×200 by default).
        predict_reward: add a reward output (off by default: in IRL the reward is unknown; the oracle baseline
            may use it).
        init_max_logvar, init_min_logvar: initial values of the learned log-variance bounds.

    Shapes: ``forward(obs, action)`` takes ``[B, D]`` (the same input for every member) or ``[E, B, D]``
    (one input per member) and returns ``mean, logvar`` of shape ``[E, B, out_dim]`` with
    ``out_dim = obs_dim (+1 with the reward head)``, the reward last.
    """

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        num_members: int = 7,
        num_elites: int = 5,
        hidden: Sequence[int] = (200, 200, 200, 200),
        predict_reward: bool = False,
        init_max_logvar: float = 0.5,
        init_min_logvar: float = -10.0,
    ):
        super().__init__()
        if not 0 < num_elites <= num_members:
            raise ValueError(f"need 0 < num_elites <= num_members, got {num_elites} and {num_members}")
        self.obs_dim, self.act_dim = int(obs_dim), int(act_dim)
        self.num_members, self.num_elites = int(num_members), int(num_elites)
        self.hidden = tuple(int(h) for h in hidden)
        self.predict_reward = bool(predict_reward)
        self.out_dim = self.obs_dim + int(self.predict_reward)
        in_dim = self.obs_dim + self.act_dim
        sizes = (in_dim, *self.hidden)
        self.layers = nn.ModuleList(BatchedLinear(num_members, i, o) for i, o in zip(sizes[:-1], sizes[1:]))
        self.mean_head = BatchedLinear(num_members, sizes[-1], self.out_dim)
        self.logvar_head = BatchedLinear(num_members, sizes[-1], self.out_dim)
        self.activation = nn.SiLU()
        self.max_logvar = nn.Parameter(torch.full((self.out_dim,), float(init_max_logvar)))
        self.min_logvar = nn.Parameter(torch.full((self.out_dim,), float(init_min_logvar)))
        self.register_buffer("input_mean", torch.zeros(in_dim))
        self.register_buffer("input_std", torch.ones(in_dim))
        self.register_buffer("elites", torch.arange(self.num_elites))
        self.fit_record: dict | None = None
        """What is known of the fit that made these weights (set by ``torchrl_mlirl.world_model.get_world_model``;
        a run's summary records it), or ``None``."""

    # ----------------------------------------------------------------------------------------- forward
    def config(self) -> dict:
        """Constructor arguments (saved with the weights)."""
        return {"obs_dim": self.obs_dim, "act_dim": self.act_dim, "num_members": self.num_members,
                "num_elites": self.num_elites, "hidden": list(self.hidden), "predict_reward": self.predict_reward}

    def set_normalizer(self, obs: torch.Tensor, action: torch.Tensor) -> None:
        """Input statistics: per-dimension mean and population std (std ≤ 1e-12 → 1)."""
        x = torch.cat([obs, action], -1).reshape(-1, self.obs_dim + self.act_dim).double()
        std = x.std(0, unbiased=False)
        std[std <= 1e-12] = 1.0
        self.input_mean.copy_(x.mean(0).float())
        self.input_std.copy_(std.float())

    def _inputs(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        if obs.shape[-1] != self.obs_dim or action.shape[-1] != self.act_dim:
            raise ValueError(
                f"expected observation [..., {self.obs_dim}] and action [..., {self.act_dim}], got "
                f"{tuple(obs.shape)} and {tuple(action.shape)}"
            )
        x = torch.cat([obs, action], -1)
        return ((x - self.input_mean) / self.input_std).clamp(-10.0, 10.0)

    def _features(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        x = self._inputs(obs, action)
        if x.dim() == 2:
            x = x.unsqueeze(0).expand(self.num_members, -1, -1)
        elif x.dim() != 3 or x.shape[0] != self.num_members:
            raise ValueError(f"inputs must be [B, D] or [{self.num_members}, B, D], got {tuple(x.shape)}")
        return x

    def forward(self, obs: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        h = self._features(obs, action)
        for layer in self.layers:
            h = self.activation(layer(h))
        # float32 heads' outputs: under bf16 autocast the bounds and the loss still run in full precision
        return self.mean_head(h).float(), self._bound_logvar(self.logvar_head(h).float())

    def _bound_logvar(self, logvar: torch.Tensor) -> torch.Tensor:
        hi, lo = self.max_logvar, self.min_logvar  # [out_dim], shared by the members
        logvar = hi - nn.functional.softplus(hi - logvar)
        return lo + nn.functional.softplus(logvar - lo)

    def forward_members(self, obs: torch.Tensor, action: torch.Tensor,
                        member: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Mean and log-variance ``[B, out_dim]`` of row ``i`` under member ``member[i]`` only: ``1/E`` of
        :meth:`forward`'s work (one ``addmm`` chain per distinct member), for rollouts that need no ensemble
        statistics."""
        x = self._inputs(obs, action)
        if x.dim() != 2 or member.shape != x.shape[:1]:
            raise ValueError(f"forward_members needs [B, D] inputs and member [B], got {tuple(x.shape)}, "
                             f"{tuple(member.shape)}")
        order = member.argsort(stable=True)
        counts = torch.bincount(member, minlength=self.num_members).tolist()
        xs = x[order]
        layers = [(layer.weight, layer.bias) for layer in self.layers]
        heads = [(h.weight, h.bias) for h in (self.mean_head, self.logvar_head)]
        means, logvars, start = [], [], 0
        for m, c in enumerate(counts):  # contiguous row blocks, one per member
            if not c:
                continue
            h = xs[start : start + c]
            start += c
            for w, b in layers:
                h = self.activation(torch.addmm(b[m], h, w[m]))
            means.append(torch.addmm(heads[0][1][m], h, heads[0][0][m]))
            logvars.append(self._bound_logvar(torch.addmm(heads[1][1][m], h, heads[1][0][m])))
        mean, logvar = torch.empty(x.shape[0], self.out_dim, dtype=x.dtype), torch.empty(x.shape[0], self.out_dim,
                                                                                        dtype=x.dtype)
        mean[order], logvar[order] = torch.cat(means), torch.cat(logvars)
        return mean, logvar

    # ----------------------------------------------------------------------------------------- sampling
    @torch.no_grad()
    def predict(self, obs: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Per-member mean and variance of the next state ``s + Δs`` (and of the reward): ``[E, B, out_dim]``."""
        mean, logvar = self(obs, action)
        d = self.obs_dim
        mean = torch.cat([obs.expand(*mean.shape[:-1], d) + mean[..., :d], mean[..., d:]], -1)
        return mean, logvar.exp()

    @torch.no_grad()
    def sample_step(
        self, obs: torch.Tensor, action: torch.Tensor, generator: torch.Generator | None = None,
        all_members: bool = True,
    ) -> dict[str, torch.Tensor]:
        """One model step for a batch ``obs [B, obs_dim]``, ``action [B, act_dim]``.

        Every member samples ``ŝ'_i = s + Δs_i`` (``Δs_i ~ N(μ_i, σ_i²)``); each row then takes the sample of one
        elite chosen uniformly at random. Returns a dict with

        - ``next_observation [B, obs_dim]`` (and ``reward [B, 1]`` with the reward head),
        - ``member [B]``: the member each row used,
        - ``member_loc [E, B, obs_dim]``: member means of the next state ``s + μ_i``,
        - ``member_scale [E, B, obs_dim]``: aleatoric std ``σ_i`` of the state dims,
        - ``member_sample [E, B, obs_dim]``: every member's sampled next state.

        With ``all_members=False`` only each row's chosen elite is evaluated (:meth:`forward_members`, ``E``×
        less work) and the three ``member_*`` entries are left out: the same distribution of ``s'``, for
        rollouts that need no uncertainty (the reward step's).
        """
        if not all_members:
            B, d = obs.shape[0], self.obs_dim
            member = self.elites[torch.randint(self.num_elites, (B,), generator=generator, device=obs.device)]
            mean, logvar = self.forward_members(obs, action, member)
            noise = torch.randn(mean.shape, generator=generator, dtype=mean.dtype, device=mean.device)
            chosen = mean + (0.5 * logvar).exp() * noise
            out = {"next_observation": obs + chosen[:, :d], "member": member}
            if self.predict_reward:
                out["reward"] = chosen[:, d:]
            return out
        mean, logvar = self(obs, action)
        std = (0.5 * logvar).exp()
        noise = torch.randn(mean.shape, generator=generator, dtype=mean.dtype, device=mean.device)
        sample = mean + std * noise
        B = obs.shape[0]
        pick = torch.randint(self.num_elites, (B,), generator=generator, device=obs.device)
        member = self.elites[pick]
        rows = torch.arange(B, device=obs.device)
        chosen = sample[member, rows]
        d = self.obs_dim
        out = {
            "next_observation": obs + chosen[:, :d],
            "member": member,
            "member_loc": obs + mean[..., :d],
            "member_scale": std[..., :d],
            "member_sample": obs + sample[..., :d],
        }
        if self.predict_reward:
            out["reward"] = chosen[:, d:]
        return out

    @torch.no_grad()
    def nonfinite_fraction(self, obs: torch.Tensor, action: torch.Tensor) -> float:
        """Share of the elites' next-state predictions (mean or variance, ``[B, ·]`` inputs) that hold NaN/inf: a
        diverged or damaged model's rows, which a model env ends at once."""
        mean, var = self.predict(obs, action)
        d = self.obs_dim
        bad = ~(torch.isfinite(mean[..., :d]) & torch.isfinite(var[..., :d])).all(-1)  # [E, B]
        return float(bad[self.elites].float().mean())

    # ----------------------------------------------------------------------------------------- training
    def nll_loss(self, obs: torch.Tensor, action: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        """Σ_members mean[lv + (y − μ)² e^{−lv}] + 0.01·(Σ max_logvar − Σ min_logvar); inputs ``[E, B, ·]``."""
        mean, logvar = self(obs, action)
        per_member = (logvar + (target - mean).pow(2) * (-logvar).exp()).mean((1, 2))
        return per_member.sum() + 0.01 * (self.max_logvar.sum() - self.min_logvar.sum())

    @torch.no_grad()
    def holdout_mse(self, obs: torch.Tensor, action: torch.Tensor, target: torch.Tensor, chunk: int = 8192) -> torch.Tensor:
        """Per-member MSE of the mean prediction on ``[N, ·]`` inputs: ``[E]``."""
        total = torch.zeros(self.num_members, dtype=torch.float64, device=obs.device)
        for i in range(0, obs.shape[0], chunk):
            mean, _ = self(obs[i : i + chunk], action[i : i + chunk])
            total += (mean - target[i : i + chunk]).pow(2).sum((1, 2)).double()
        return (total / (obs.shape[0] * self.out_dim)).float()

    def targets(self, data: TensorDict) -> torch.Tensor:
        """Training targets ``[N, out_dim]``: ``s' − s`` (and the reward with the reward head)."""
        y = data["next", "observation"] - data["observation"]
        if self.predict_reward:
            y = torch.cat([y, data["next", "reward"].reshape(-1, 1)], -1)
        return y

    def fit(self, transitions: TensorDict, config: FitConfig | None = None) -> FitReport:
        """Fit on ``transitions`` (:func:`~torchrl_mlirl.modules.ensemble_fit.fit_ensemble`: holdout split,
        per-member bootstrap, early stopping, best-weight restore, elites; resumable). Returns a ``FitReport``."""
        from .ensemble_fit import fit_ensemble

        return fit_ensemble(self, transitions, config)

    # ----------------------------------------------------------------------------------------- files
    def save(self, path: str | os.PathLike, **extra) -> None:
        """Save config and weights (loads with ``torch.load(weights_only=True)``); ``extra`` is stored too."""
        atomic_save({"config": self.config(), "state_dict": self.state_dict(), "extra": extra}, path)

    @classmethod
    def load(cls, path: str | os.PathLike) -> GaussianEnsemble:
        ck = safe_load(path)
        model = cls(**ck["config"])
        model.load_state_dict(ck["state_dict"])
        return model

    def fingerprint(self) -> str:
        """A short hash of the weights and buffers (12 hex digits): two runs report the same one exactly when they
        ran on bit-identical world models (a refit on another machine, or on a dataset rebuilt there, may differ).

        Example:
            >>> m = GaussianEnsemble(obs_dim=3, act_dim=1, num_members=2, num_elites=1, hidden=(8,))
            >>> m.fingerprint() == m.fingerprint(), len(m.fingerprint())
            (True, 12)
        """
        digest = hashlib.sha1()
        for name, tensor in sorted(self.state_dict().items()):
            digest.update(name.encode())
            digest.update(tensor.detach().cpu().reshape(-1).contiguous().view(torch.uint8).numpy().tobytes())
        return digest.hexdigest()[:12]
