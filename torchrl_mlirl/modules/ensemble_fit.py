"""Fitting a ``GaussianEnsemble``: the fit's settings, its report and its resumable training loop, apart from the
network (as mbrl-lib separates its models from their trainer).

``fit_ensemble`` (also ``GaussianEnsemble.fit``) runs on the model's device (``model.to("cuda")`` first for a GPU
fit; the split, bootstraps and minibatch order are drawn on the CPU, the same on any device), splits off a holdout, gives every member its own bootstrap of the
rest, minimises the Gaussian NLL with the reference's per-layer weight decay, keeps each member's best weights on
the holdout, stops when no member improves for ``patience`` epochs and sets the elites. With
``FitConfig.checkpoint_path`` the whole state is saved after every epoch and a later fit resumes it exactly.

Example:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> from torchrl_mlirl.modules import GaussianEnsemble
    >>> from torchrl_mlirl.modules.ensemble_fit import FitConfig, fit_ensemble
    >>> obs, act = torch.randn(500, 3), torch.rand(500, 1) * 2 - 1
    >>> data = TensorDict(observation=obs, action=act, next=TensorDict(observation=obs + 0.1 * act,
    ...                   batch_size=[500]), batch_size=[500])
    >>> model = GaussianEnsemble(3, 1, num_members=3, num_elites=2, hidden=(16,))
    >>> report = fit_ensemble(model, data, FitConfig(max_epochs=3, progress=False))
    >>> report.epochs, len(report.holdout_mse), report.holdout_size
    (3, 3, 100)
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import torch
from tensordict import TensorDict
from tqdm.auto import tqdm

from ..checkpoint import atomic_save, remove_stale_tmp, safe_load
from ..device import module_device
from ..optim import adam
from .ensemble import GaussianEnsemble

_REF_WEIGHT_DECAY = (2.5e-5, 5e-5, 7.5e-5, 7.5e-5, 1e-4, 1e-4)


@dataclass
class FitConfig:
    holdout_fraction: float = 0.2
    """Fraction of the transitions held out to rank members and stop early."""
    max_holdout: int | None = 50_000
    """Cap on the holdout size (``None``: no cap)."""
    batch_size: int = 256
    """Minibatch per member."""
    lr: float = 1e-3
    """Adam learning rate."""
    weight_decay: tuple[float, ...] | None = None
    """Coupled L2 per layer: one value per hidden layer, then mean head and log-variance head. ``None``: the
    reference's 2.5e-5, 5e-5, 7.5e-5, 7.5e-5 for the hidden layers (7.5e-5 beyond the fourth), 1e-4 for heads."""
    max_epochs: int = 1000
    """Hard cap on epochs."""
    patience: int = 5
    """Stop after this many consecutive epochs in which no member improved."""
    improvement: float = 0.01
    """A member improves when its holdout MSE drops by more than this fraction of its best."""
    bootstrap: bool = True
    """Give each member its own resample (with replacement) of the train split."""
    seed: int = 0
    """Seed of the split, the bootstrap and the minibatch order."""
    bf16: bool = False
    """Run the training forward/backward under ``torch.autocast(<the model's device>, torch.bfloat16)`` (weights, Adam, the loss
    and the holdout MSE stay float32). Worth it on CPUs with AMX/AVX512-BF16, where the 7×256 step is ~1.5× faster;
    see ``benchmarks/throughput/THROUGHPUT.md`` for the speed and the fit quality it gives."""
    checkpoint_path: str | None = None
    """If set, the fit state is saved there after every epoch and a later ``fit`` resumes from it."""
    progress: bool = True
    """Show a tqdm bar over epochs."""


@dataclass
class FitReport:
    holdout_mse: list[float]
    """Best holdout MSE of each member (mean over output dims, mean prediction only)."""
    elites: list[int]
    """Indices of the elite members (lowest holdout MSE first)."""
    epochs: int
    """Epochs run in total (including those before a resume)."""
    train_size: int
    holdout_size: int
    target_variance: float
    """Mean over output dims of the holdout targets' variance: an MSE well below it means the model learned."""
    history: list[dict] = field(default_factory=list)
    """Per epoch: mean train loss and the holdout MSE of each member."""
    wall_clock_s: float = 0.0


def ensemble_optimizer(model: GaussianEnsemble, cfg: FitConfig) -> torch.optim.Adam:
    """Adam with the per-layer coupled weight decay of ``cfg`` (the reference's by default)."""
    wd = cfg.weight_decay
    if wd is None:
        hid = [_REF_WEIGHT_DECAY[min(i, 3)] for i in range(len(model.layers))]
        wd = (*hid, _REF_WEIGHT_DECAY[4], _REF_WEIGHT_DECAY[5])
    if len(wd) != len(model.layers) + 2:
        raise ValueError(f"weight_decay needs {len(model.layers) + 2} values (hidden layers, mean, logvar heads)")
    layers = [*model.layers, model.mean_head, model.logvar_head]
    groups = [{"params": [l.weight], "weight_decay": wd} for l, wd in zip(layers, wd)]
    groups.append({"params": [l.bias for l in layers] + [model.max_logvar, model.min_logvar], "weight_decay": 0.0})
    return adam(groups, lr=cfg.lr)

def fit_ensemble(model: GaussianEnsemble, transitions: TensorDict, config: FitConfig | None = None) -> FitReport:
    """Fit on a TensorDict of transitions (``observation``, ``action``, ``("next", "observation")``, and
    ``("next", "reward")`` with the reward head), with a holdout split, per-member bootstrap, early stopping,
    best-weight restore and elite selection. See :class:`FitConfig`.

    Raises ``ValueError`` on missing keys, wrong shapes or non-finite data, and ``FloatingPointError`` if the
    loss becomes non-finite; the model is then left as a fit stopped after the last finished epoch leaves it
    (each member's best weights, the log-variance bounds and buffers of that epoch, the elites).

    With ``checkpoint_path``, temporaries that interrupted checkpoint writes left in its folder are deleted
    first (those untouched for a minute: other runs may share the folder).
    """
    cfg = config or FitConfig()
    t_start = time.perf_counter()
    device = module_device(model)  # the fit runs where the model is; the split and minibatch order do not depend on it
    obs, act, y = (t.to(device) for t in _fit_tensors(model, transitions))
    n = obs.shape[0]
    if cfg.checkpoint_path:
        remove_stale_tmp(Path(cfg.checkpoint_path).parent, min_age_s=60.0)
    ck = _load_fit_state(cfg.checkpoint_path, n)
    g = torch.Generator().manual_seed(cfg.seed)
    opt = ensemble_optimizer(model, cfg)
    E = model.num_members
    if ck is None:
        perm = torch.randperm(n, generator=g)
        n_hold = int(round(cfg.holdout_fraction * n))
        if cfg.max_holdout is not None:
            n_hold = min(n_hold, cfg.max_holdout)
        n_hold = max(1, min(n_hold, n - 1))
        hold_idx, train_idx = perm[:n_hold], perm[n_hold:]
        if cfg.bootstrap:
            boot = train_idx[torch.randint(len(train_idx), (E, len(train_idx)), generator=g)]
        else:
            boot = train_idx.expand(E, -1).clone()
        next_obs = transitions["next", "observation"].float().to(device)
        model.set_normalizer(torch.cat([obs[train_idx], next_obs[train_idx]]),
                            torch.cat([act[train_idx], act[train_idx]]))
        best_mse = model.holdout_mse(obs[hold_idx], act[hold_idx], y[hold_idx])
        best_state = _member_state(model)
        epoch, since_update, history, prior_time = 0, 0, [], 0.0
    else:
        if ck["epoch"] > cfg.max_epochs:
            raise ValueError(f"fit checkpoint {cfg.checkpoint_path} is at epoch {ck['epoch']}, past max_epochs="
                             f"{cfg.max_epochs}: its weights are not those of a {cfg.max_epochs}-epoch fit; "
                             "delete it to refit, or raise max_epochs")
        model.load_state_dict(ck["model"])
        opt.load_state_dict(ck["optimizer"])
        hold_idx, train_idx, boot = ck["hold_idx"], ck["train_idx"], ck["boot"]
        best_mse, best_state = ck["best_mse"].to(device), {k: v.to(device) for k, v in ck["best_state"].items()}
        epoch, since_update, history, prior_time = ck["epoch"], ck["since_update"], ck["history"], ck["time"]
        g.set_state(ck["generator"])
    shared = _shared_state(model)  # the bounds and buffers of the last finished epoch
    ho, ha, hy = obs[hold_idx], act[hold_idx], y[hold_idx]
    n_train = boot.shape[1]
    bar = tqdm(total=cfg.max_epochs, initial=epoch, desc="ensemble fit", unit="epoch", disable=not cfg.progress)
    members = torch.arange(E).unsqueeze(1)
    try:
        while epoch < cfg.max_epochs and since_update < cfg.patience:
            order = torch.argsort(torch.rand(E, n_train, generator=g), dim=1)
            shuffled = boot[members, order].to(device)
            losses = []
            for i in range(0, n_train, cfg.batch_size):
                idx = shuffled[:, i : i + cfg.batch_size]
                with torch.autocast(device.type, dtype=torch.bfloat16, enabled=cfg.bf16):
                    loss = model.nll_loss(obs[idx], act[idx], y[idx])
                if not torch.isfinite(loss):
                    _restore_best(model, best_state, best_mse, shared)
                    refit = f" (then delete {cfg.checkpoint_path} to refit)" if cfg.checkpoint_path else ""
                    raise FloatingPointError(
                        f"ensemble loss became {loss.item()} at epoch {epoch}, batch {i // cfg.batch_size}; "
                        "the best weights so far were restored (and the log-variance bounds of the last "
                        f"finished epoch). Check the data scale or lower the lr{refit}."
                    )
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
                losses.append(loss.detach())
            shared = _shared_state(model)
            mse = model.holdout_mse(ho, ha, hy)
            improved = (best_mse - mse) / best_mse.clamp_min(1e-12) > cfg.improvement
            if improved.any():
                best_mse = torch.where(improved, mse, best_mse)
                _store_member_state(model, best_state, improved)
                since_update = 0
            else:
                since_update += 1
            epoch += 1
            history.append({"epoch": epoch, "train_loss": float(torch.stack(losses).mean()),
                            "holdout_mse": mse.tolist()})
            bar.update(1)
            bar.set_postfix(holdout=f"{float(mse.min()):.4g}", stale=since_update)
            if cfg.checkpoint_path:
                atomic_save(
                    {"model": model.state_dict(), "optimizer": opt.state_dict(), "hold_idx": hold_idx,
                     "train_idx": train_idx, "boot": boot, "best_mse": best_mse, "best_state": best_state,
                     "epoch": epoch, "since_update": since_update, "history": history, "n": n,
                     "generator": g.get_state(), "time": prior_time + time.perf_counter() - t_start},
                    cfg.checkpoint_path,
                )
    finally:
        bar.close()
    _restore_best(model, best_state, best_mse)
    return FitReport(
        holdout_mse=best_mse.tolist(),
        elites=model.elites.tolist(),
        epochs=epoch,
        train_size=len(train_idx),
        holdout_size=len(hold_idx),
        target_variance=float(hy.var(0).mean()),
        history=history,
        wall_clock_s=prior_time + time.perf_counter() - t_start,
    )

def _fit_tensors(model: GaussianEnsemble, td: TensorDict) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    need = ["observation", "action", ("next", "observation")] + ([("next", "reward")] if model.predict_reward else [])
    missing = [k for k in need if k not in td.keys(include_nested=True)]
    if missing:
        raise ValueError(f"transitions lack keys {missing}")
    if td.batch_dims != 1 or td.shape[0] < 2:
        raise ValueError(f"transitions must be a flat TensorDict of at least 2 rows, got batch {tuple(td.shape)}")
    obs, act = td["observation"].float(), td["action"].float()
    if obs.shape[-1] != model.obs_dim or act.shape[-1] != model.act_dim:
        raise ValueError(f"expected obs dim {model.obs_dim} and action dim {model.act_dim}, "
                         f"got {obs.shape[-1]} and {act.shape[-1]}")
    y = model.targets(td).float()
    bad = ~(torch.isfinite(obs).all(-1) & torch.isfinite(act).all(-1) & torch.isfinite(y).all(-1))
    if bad.any():
        rows = bad.nonzero().squeeze(-1)
        raise ValueError(f"{len(rows)} transitions hold NaN/inf values (first rows: {rows[:10].tolist()}); "
                         "clean the dataset first")
    return obs, act, y

def _shared_state(model: GaussianEnsemble) -> dict[str, torch.Tensor]:
    """Copies of the entries that are not per-member weights: the log-variance bounds and the buffers."""
    member = {k for k, v in model.named_parameters() if v.dim() == 3}
    return {k: v.detach().clone() for k, v in model.state_dict().items() if k not in member}

@torch.no_grad()
def _restore_best(model: GaussianEnsemble, best_state: dict[str, torch.Tensor], best_mse: torch.Tensor,
                  shared: dict[str, torch.Tensor] | None = None) -> None:
    """The end of a fit: each member's best weights (and ``shared``: the bounds and buffers of the last
    finished epoch), and the elites."""
    if shared is not None:
        own = model.state_dict(keep_vars=True)
        for k, v in shared.items():
            own[k].copy_(v)
    _load_member_state(model, best_state, torch.ones(model.num_members, dtype=torch.bool, device=best_mse.device))
    model.elites.copy_(torch.argsort(best_mse)[: model.num_elites])

def _member_state(model: GaussianEnsemble) -> dict[str, torch.Tensor]:
    return {k: v.detach().clone() for k, v in model.named_parameters() if v.dim() == 3}

def _store_member_state(model: GaussianEnsemble, state: dict[str, torch.Tensor], mask: torch.Tensor) -> None:
    for k, v in model.named_parameters():
        if k in state:
            state[k][mask] = v.detach()[mask]

@torch.no_grad()
def _load_member_state(model: GaussianEnsemble, state: dict[str, torch.Tensor], mask: torch.Tensor) -> None:
    for k, v in model.named_parameters():
        if k in state:
            v[mask] = state[k][mask]


def _load_fit_state(path: str | None, n: int) -> dict | None:
    if not path or not Path(path).exists():
        return None
    ck = safe_load(path)
    if ck["n"] != n:
        raise ValueError(f"fit checkpoint {path} was made on {ck['n']} transitions, not {n}; delete it to refit")
    return ck
