"""A learned termination: a small classifier ``s' → terminated`` fitted on a dataset's terminal flags.

For a task without a hand-written termination function (``TaskSpec.termination == "learned"``, e.g. one
derived from its Gymnasium id), :class:`TerminationPredictor` learns ``P(terminated | s')`` from the dataset's
``("next", "terminated")`` flags: a ReLU MLP on the normalised next observation (optionally on
``(s, a, s')``) and on per-coordinate ReLU units (:class:`CoordinateUnits`), trained with BCE (optionally
class-weighted), a seeded stratified holdout split (terminals are rare, ~0.1–2% of the rows: both sides get
their share), early stopping on the holdout loss and a decision threshold that maximises the holdout F1.
Its *faces* add a rule learned from the same flags: on each coordinate side that terminal rows cross (a value
beyond the range of all the non-terminal rows), states beyond that range terminate. A MuJoCo termination is a
state leaving a box (a height, an angle), and the model's rollouts go where the classifier has no data: on the
states of hopper ML-IRL runs in their world model, the classifier alone caught 19% of the terminal states, the
faces all of them (``benchmarks/diagnostics/learned_termination_faces.md``).
Called on ``next_obs [*B, d]`` it returns ``terminated [*B, 1]`` (bool), the contract of
``torchrl_mlirl.envs.termination``, so it goes wherever a termination function does (``EnsembleModelEnv``,
``MLIRLTrainer(..., termination_fn=...)``). :func:`resolve_termination` turns ``MLIRLConfig.termination`` into
the function a run uses (fitting or reusing a cached predictor for ``"learned"``).

Example:
    >>> import torch
    >>> from tensordict import TensorDict
    >>> from torchrl_mlirl.modules import TerminationFitConfig, TerminationPredictor
    >>> _ = torch.manual_seed(0)
    >>> nxt = torch.randn(2000, 4)
    >>> flags = (nxt[:, :1] < -1.5)                                        # ~7% terminal rows
    >>> data = TensorDict({"next": {"observation": nxt, "terminated": flags}}, batch_size=[2000])
    >>> pred = TerminationPredictor(obs_dim=4)
    >>> report = pred.fit(data, TerminationFitConfig(max_steps=1000, seed=0))
    >>> report.f1 > 0.8, report.positives == int(flags.sum())
    (True, True)
    >>> out = pred(torch.tensor([[-3.0, 0, 0, 0], [0.0, 0, 0, 0], [float("nan"), 0, 0, 0]]))
    >>> out.shape, out.dtype, out.squeeze(-1).tolist()                    # [*B, 1] bool; NaN → terminated
    (torch.Size([3, 1]), torch.bool, [True, False, True])
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import json
import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import torch
from tensordict import TensorDict
from torch import nn
from torchrl.modules import MLP

from ..checkpoint import atomic_save, safe_load

DEFAULT_HIDDEN = (64, 64)
"""Hidden widths of the predictor ``resolve_termination`` fits."""

DEFAULT_COORDINATE_UNITS = 16
"""Per-coordinate ReLU units of the predictor (see :class:`CoordinateUnits`)."""

NO_TERMINATION = ("none", "never")
"""``MLIRLConfig.termination`` values that turn termination off (only non-finite states terminate)."""


@dataclass
class TerminationFitConfig:
    holdout_fraction: float = 0.2
    """Share of each class (terminal / non-terminal) held out for early stopping and the threshold."""
    batch_size: int = 512
    """Minibatch size."""
    lr: float = 3e-3
    """Initial Adam learning rate; it follows a cosine to 0 over ``max_steps``."""
    weight_decay: float = 0.0
    """Adam (coupled L2) weight decay."""
    max_steps: int = 20_000
    """Cap on the gradient steps (~40 epochs of 250k transitions)."""
    eval_every: int = 500
    """Gradient steps between two holdout evaluations."""
    patience: int = 10
    """Holdout evaluations without the loss improving by > 0.1% before the fit stops (the best weights are
    kept)."""
    pos_weight: float | None = 1.0
    """BCE weight of the terminal rows; ``None``: balanced, ``#non-terminal / #terminal`` of the train split.
    Unweighted by default: the rarity of terminals is handled by the threshold (the holdout's max F1), and
    balanced weighting drew a blurrier boundary on hopper medium-expert
    (``benchmarks/diagnostics/learned_termination.md``)."""
    faces: bool = True
    """Also terminate beyond the non-terminal rows' range on each coordinate side that at least
    ``face_min_terminals`` terminal rows of the train split cross (see :class:`TerminationPredictor`)."""
    face_min_terminals: int = 1
    """Terminal rows beyond a coordinate side's non-terminal range for that side to become a face."""
    seed: int = 0
    """Seed of the initial weights, the split and the minibatch order."""

    def cache_key(self) -> dict:
        """The fields that identify a fit (the face fields only with ``faces``, so that the cache files of
        predictors fitted before faces existed still match ``faces=False``)."""
        key = dataclasses.asdict(self)
        if not self.faces:
            del key["faces"], key["face_min_terminals"]
        return key


@dataclass
class TerminationReport:
    precision: float
    """Holdout precision of the predictor (the classifier at the chosen threshold, or the faces), against the
    dataset's flags."""
    recall: float
    """Holdout recall of the predictor."""
    f1: float
    """Holdout F1 of the predictor (the threshold maximises it, given the faces)."""
    threshold: float
    """Decision threshold on the logit (``terminated = logit > threshold``)."""
    positives: int
    """Terminal rows among the (finite) transitions fitted on, train and holdout together."""
    epochs: float
    """Passes over the train split run (the weights are those of the best holdout loss)."""
    train_size: int
    holdout_size: int
    holdout_positives: int
    holdout_loss: float
    """Best holdout loss (the training loss: BCE with ``pos_weight``)."""
    pos_weight: float
    """The BCE weight of the terminal rows used."""
    wall_clock_s: float = 0.0
    steps: int = 0
    """Gradient steps run."""
    history: list[dict] = field(default_factory=list)
    """Per holdout evaluation: the steps so far, the mean train loss since the last one, the holdout loss."""
    faces: list[dict] = field(default_factory=list)
    """One entry per face: ``coordinate`` (of the inputs), ``side`` (``"low"``: terminated below ``bound``;
    ``"high"``: above), ``bound`` and ``terminals_beyond`` (train terminal rows beyond it)."""

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


class CoordinateUnits(nn.Module):
    """``K`` ReLU units on each input coordinate alone: ``x [*B, D] → relu(w_dk · x_d + b_dk) [*B, D·K]``.

    A termination rule is most often a coordinate leaving an interval (the height, an angle): a step along one
    axis. An MLP on the raw coordinates draws that boundary blurred by the other coordinates; these units
    give it a sharp one along each axis (on hopper medium-expert, where the states just before a fall lie
    within 0.01 of the height limit: ``benchmarks/diagnostics/learned_termination.md``).

    >>> CoordinateUnits(11, 16)(torch.randn(4, 11)).shape
    torch.Size([4, 176])
    """

    def __init__(self, in_dim: int, units: int):
        super().__init__()
        self.weight = nn.Parameter(torch.empty(in_dim, units))
        self.bias = nn.Parameter(torch.empty(in_dim, units))
        self.reset_parameters()

    def reset_parameters(self) -> None:
        nn.init.normal_(self.weight)  # hinges at -b/w: spread over a few std of the normalised inputs
        nn.init.normal_(self.bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.relu(x.unsqueeze(-1) * self.weight + self.bias).flatten(-2)


class TerminationPredictor(nn.Module):
    """``next_obs [*B, d] → terminated [*B, 1]`` (bool): a ReLU MLP classifier on normalised inputs, and faces.

    ``logit = MLP([x, CoordinateUnits(x)])`` with ``x`` the normalised next observation; terminated iff
    ``logit > threshold`` (set by :meth:`fit`), or an input lies beyond a face (``x_j < face_low_j`` or
    ``x_j > face_high_j``, raw inputs; ±inf where a side is no face), or any input is non-finite.

    Args:
        obs_dim: observation size ``d``.
        act_dim: action size (only with ``transition_inputs``).
        hidden: hidden widths (2×64 by default).
        coordinate_units: :class:`CoordinateUnits` per input coordinate (0: the MLP on the inputs alone).
        transition_inputs: classify ``(s, a, s')`` instead of ``s'`` alone; calls then need ``obs`` and
            ``action`` too, so such a predictor is not a termination function (``EnsembleModelEnv`` passes
            ``s'`` only). The MuJoCo tasks terminate on the state reached: the default, ``s'`` alone,
            suffices there.

    Before :meth:`fit` the threshold is ``+inf`` and there is no face (nothing but non-finite states
    terminates). Inputs are
    normalised with the train split's mean and std and clipped to ±10; rows with any non-finite input are
    always terminated.
    """

    def __init__(self, obs_dim: int, act_dim: int = 0, hidden: Sequence[int] = DEFAULT_HIDDEN,
                 transition_inputs: bool = False, coordinate_units: int = DEFAULT_COORDINATE_UNITS):
        super().__init__()
        self.obs_dim, self.act_dim = int(obs_dim), int(act_dim)
        self.hidden = tuple(int(h) for h in hidden)
        self.transition_inputs = bool(transition_inputs)
        if self.transition_inputs and self.act_dim <= 0:
            raise ValueError("transition_inputs=True needs act_dim > 0")
        in_dim = 2 * self.obs_dim + self.act_dim if self.transition_inputs else self.obs_dim
        self.in_dim = in_dim
        self.coordinate_units = int(coordinate_units)
        self.coordinates = CoordinateUnits(in_dim, self.coordinate_units) if self.coordinate_units else None
        self.net = MLP(in_features=in_dim * (1 + self.coordinate_units), out_features=1,
                       num_cells=list(self.hidden), activation_class=nn.ReLU)
        self.register_buffer("input_mean", torch.zeros(in_dim))
        self.register_buffer("input_std", torch.ones(in_dim))
        self.register_buffer("threshold", torch.tensor(float("inf")))
        self.register_buffer("face_low", torch.full((in_dim,), -float("inf")))
        self.register_buffer("face_high", torch.full((in_dim,), float("inf")))
        self.report: dict | None = None  # the last fit's TerminationReport as a dict (saved with the weights)

    def config(self) -> dict:
        """Constructor arguments (saved with the weights)."""
        return {"obs_dim": self.obs_dim, "act_dim": self.act_dim, "hidden": list(self.hidden),
                "transition_inputs": self.transition_inputs, "coordinate_units": self.coordinate_units}

    # ----------------------------------------------------------------------------------------- forward
    def _inputs(self, next_obs: torch.Tensor, obs: torch.Tensor | None = None,
                action: torch.Tensor | None = None) -> torch.Tensor:
        if next_obs.shape[-1] != self.obs_dim:
            raise ValueError(f"expected next_obs [..., {self.obs_dim}], got {tuple(next_obs.shape)}")
        if not self.transition_inputs:
            return next_obs.to(self.input_mean.dtype)
        if obs is None or action is None:
            raise ValueError("this predictor classifies (s, a, s') (transition_inputs=True): call it with "
                             "next_obs, obs and action")
        if obs.shape[-1] != self.obs_dim or action.shape[-1] != self.act_dim:
            raise ValueError(f"expected obs [..., {self.obs_dim}] and action [..., {self.act_dim}], got "
                             f"{tuple(obs.shape)} and {tuple(action.shape)}")
        return torch.cat([obs, action, next_obs], -1).to(self.input_mean.dtype)

    def _logits(self, x: torch.Tensor) -> torch.Tensor:
        x = torch.nan_to_num(x, nan=0.0, posinf=0.0, neginf=0.0)  # those rows are terminated anyway
        x = ((x - self.input_mean) / self.input_std).clamp(-10.0, 10.0)
        return self.net(x if self.coordinates is None else torch.cat([x, self.coordinates(x)], -1))

    def logits(self, next_obs: torch.Tensor, obs: torch.Tensor | None = None,
               action: torch.Tensor | None = None) -> torch.Tensor:
        """The classifier's logit ``[*B, 1]`` (``terminated = logit > threshold``, or a non-finite input)."""
        return self._logits(self._inputs(next_obs, obs, action))

    def _beyond_faces(self, x: torch.Tensor) -> torch.Tensor:
        return ((x < self.face_low) | (x > self.face_high)).any(-1, keepdim=True)

    def forward(self, next_obs: torch.Tensor, obs: torch.Tensor | None = None,
                action: torch.Tensor | None = None) -> torch.Tensor:
        """``terminated [*B, 1]`` (bool) for ``next_obs [*B, d]`` (and ``obs``, ``action`` with
        ``transition_inputs``)."""
        with torch.no_grad():
            x = self._inputs(next_obs, obs, action)
            return ((self._logits(x) > self.threshold) | self._beyond_faces(x)
                    | ~torch.isfinite(x).all(-1, keepdim=True))

    def _fit_faces(self, x: torch.Tensor, y: torch.Tensor, min_terminals: int) -> list[dict]:
        """Set the faces from train inputs ``x [N, D]`` and flags ``y [N]``; returns their report entries."""
        lo, hi = x[~y].min(0).values, x[~y].max(0).values
        below, above = (x[y] < lo).sum(0), (x[y] > hi).sum(0)
        self.face_low.copy_(torch.where(below >= min_terminals, lo, -torch.inf))
        self.face_high.copy_(torch.where(above >= min_terminals, hi, torch.inf))
        return [{"coordinate": j, "side": side, "bound": float(bound[j]), "terminals_beyond": int(n[j])}
                for j in range(x.shape[-1])
                for side, bound, n in (("low", lo, below), ("high", hi, above)) if n[j] >= min_terminals]

    # ----------------------------------------------------------------------------------------- fit
    def _dataset(self, transitions: TensorDict) -> tuple[torch.Tensor, torch.Tensor]:
        need = [("next", "observation"), ("next", "terminated")]
        if self.transition_inputs:
            need += ["observation", "action"]
        missing = [k for k in need if k not in transitions.keys(include_nested=True)]
        if missing:
            raise ValueError(f"transitions lack keys {missing}")
        if transitions.batch_dims != 1:
            raise ValueError(f"transitions must be a flat TensorDict [N], got batch "
                             f"{tuple(transitions.shape)}")
        x = self._inputs(transitions["next", "observation"], transitions.get("observation", None),
                         transitions.get("action", None))
        y = transitions["next", "terminated"].reshape(-1).bool()
        finite = torch.isfinite(x).all(-1)  # non-finite rows are terminated by rule: nothing to learn there
        return x[finite], y[finite]

    def fit(self, transitions: TensorDict, config: TerminationFitConfig | None = None,
            progress: Callable[[dict], None] | None = None) -> TerminationReport:
        """Fit on transitions ``[N]`` with ``("next", "observation")`` and ``("next", "terminated")`` (and
        ``observation``, ``action`` with ``transition_inputs``); returns a :class:`TerminationReport` (also
        kept as ``self.report``). ``progress`` is called with each holdout evaluation's history entry.

        Raises ``ValueError`` if the data hold fewer than 2 terminal or 2 non-terminal (finite) rows.
        """
        cfg = config or TerminationFitConfig()
        if cfg.face_min_terminals < 1:
            raise ValueError(f"face_min_terminals must be >= 1, got {cfg.face_min_terminals}")
        t_start = time.perf_counter()
        x, y = self._dataset(transitions)
        n_pos, n_neg = int(y.sum()), int((~y).sum())
        if n_pos < 2 or n_neg < 2:
            hint = " (use termination 'never')" if n_pos == 0 else ""
            raise ValueError(f"a termination predictor needs at least 2 terminal and 2 non-terminal "
                             f"transitions, got {n_pos} and {n_neg}{hint}")
        g = torch.Generator().manual_seed(cfg.seed)
        hold_idx, train_idx = [], []
        # stratified: train and holdout both get terminal rows
        for cls in (y.nonzero().squeeze(-1), (~y).nonzero().squeeze(-1)):
            cls = cls[torch.randperm(len(cls), generator=g)]
            k = min(max(1, round(cfg.holdout_fraction * len(cls))), len(cls) - 1)
            hold_idx.append(cls[:k])
            train_idx.append(cls[k:])
        hold_idx, train_idx = torch.cat(hold_idx), torch.cat(train_idx)
        xt, yt = x[train_idx], y[train_idx].float().unsqueeze(-1)
        xh, yh = x[hold_idx], y[hold_idx].float().unsqueeze(-1)
        std = xt.double().std(0, unbiased=False)
        std[std <= 1e-12] = 1.0
        self.input_mean.copy_(xt.double().mean(0).float())
        self.input_std.copy_(std.float())
        train_pos = int(yt.sum())
        pos_weight = cfg.pos_weight if cfg.pos_weight is not None else (len(yt) - train_pos) / train_pos
        loss_fn = nn.BCEWithLogitsLoss(pos_weight=torch.tensor(float(pos_weight)))
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(cfg.seed)
            for m in self.modules():
                if m is not self and hasattr(m, "reset_parameters"):
                    m.reset_parameters()
        opt = torch.optim.Adam(self.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
        cosine = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=max(1, cfg.max_steps))

        def holdout_loss() -> float:
            with torch.no_grad():
                return float(loss_fn(self._logits(xh), yh))

        best_loss, best_state, since, history, step = holdout_loss(), self._weights(), 0, [], 0
        order, pos = torch.randperm(len(xt), generator=g), 0
        while step < cfg.max_steps and since < cfg.patience:
            losses = []
            for _ in range(min(cfg.eval_every, cfg.max_steps - step)):
                if pos >= len(order):
                    order, pos = torch.randperm(len(xt), generator=g), 0
                idx = order[pos : pos + cfg.batch_size]
                pos += cfg.batch_size
                loss = loss_fn(self._logits(xt[idx]), yt[idx])
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
                cosine.step()
                losses.append(loss.detach())
            step += len(losses)
            hl = holdout_loss()
            if hl < best_loss * (1 - 1e-3):
                best_loss, best_state, since = hl, self._weights(), 0
            else:
                since += 1
            history.append({"step": step, "train_loss": float(torch.stack(losses).mean()),
                            "holdout_loss": hl})
            if progress is not None:
                progress(history[-1])
        self.load_state_dict({**self.state_dict(), **best_state})
        self.face_low.fill_(-torch.inf)
        self.face_high.fill_(torch.inf)
        faces = self._fit_faces(xt, yt.squeeze(-1).bool(), cfg.face_min_terminals) if cfg.faces else []
        with torch.no_grad():
            logits = self._logits(xh).squeeze(-1)
        beyond = self._beyond_faces(xh).squeeze(-1)
        # the threshold that maximises the holdout F1 of classifier and faces together (+inf: faces alone)
        thr, _ = best_f1_threshold(torch.where(beyond, torch.inf, logits), y[hold_idx])
        self.threshold.fill_(thr)
        precision, recall, f1 = binary_scores((logits > thr) | beyond, y[hold_idx])
        report = TerminationReport(
            precision=precision, recall=recall, f1=f1, threshold=thr, positives=n_pos,
            epochs=step * cfg.batch_size / len(train_idx), train_size=len(train_idx),
            holdout_size=len(hold_idx), holdout_positives=int(yh.sum()), holdout_loss=best_loss,
            pos_weight=float(pos_weight), wall_clock_s=time.perf_counter() - t_start, steps=step,
            history=history, faces=faces)
        self.report = report.to_dict()
        return report

    def _weights(self) -> dict[str, torch.Tensor]:
        return {k: v.detach().clone() for k, v in self.named_parameters()}

    # ----------------------------------------------------------------------------------------- files
    def save(self, path: str | os.PathLike, **extra) -> None:
        """Save config, weights, threshold and the fit report (it loads with
        ``torch.load(weights_only=True)``)."""
        atomic_save({"config": self.config(), "state_dict": self.state_dict(), "report": self.report,
                     "extra": extra}, path)

    @classmethod
    def load(cls, path: str | os.PathLike) -> TerminationPredictor:
        ck = safe_load(path)
        model = cls(**ck["config"])
        model.load_state_dict({**model.state_dict(), **ck["state_dict"]})  # files from before faces have none
        model.report = ck.get("report")
        return model


def binary_scores(pred: torch.Tensor, target: torch.Tensor) -> tuple[float, float, float]:
    """``(precision, recall, F1)`` of bool predictions against bool targets (any equal shapes); a ratio with a
    zero denominator is 0 (``precision`` of no positive prediction, ``recall`` of no positive target).

    >>> binary_scores(torch.tensor([True, True, False, False]), torch.tensor([True, False, True, False]))
    (0.5, 0.5, 0.5)
    """
    pred, target = pred.reshape(-1).bool(), target.reshape(-1).bool()
    tp = int((pred & target).sum())
    npred, npos = int(pred.sum()), int(target.sum())
    precision = tp / npred if npred else 0.0
    recall = tp / npos if npos else 0.0
    f1 = 2 * tp / (npred + npos) if npred + npos else 0.0
    return precision, recall, f1


def best_f1_threshold(logits: torch.Tensor, target: torch.Tensor) -> tuple[float, tuple[float, float, float]]:
    """The threshold on ``logits [N]`` that maximises F1 against ``target [N]`` (bool; ``logit > threshold``
    predicts True), halfway between two distinct sorted logits, and its ``(precision, recall, F1)``.

    >>> best_f1_threshold(torch.tensor([3.0, 1.0, -1.0, -2.0]), torch.tensor([True, True, False, False]))
    (0.0, (1.0, 1.0, 1.0))
    """
    s, order = torch.sort(logits.reshape(-1).double(), descending=True)
    lab = target.reshape(-1).bool()[order]
    tp = lab.double().cumsum(0)
    k = torch.arange(1, len(s) + 1, dtype=torch.float64)
    f1 = 2 * tp / (k + lab.sum())
    cut = torch.ones_like(lab)  # a cut after position i only where the next logit is smaller (ties stay)
    cut[:-1] = s[:-1] > s[1:]
    f1 = torch.where(cut, f1, torch.full_like(f1, -1.0))
    i = int(f1.argmax())
    thr = float((s[i] + s[i + 1]) / 2) if i + 1 < len(s) else float(s[i]) - 1.0
    return thr, binary_scores(logits.reshape(-1).double() > thr, target)


def predictor_path(folder: str | os.PathLike, name: str, dataset: str, seed: int,
                   hidden: Sequence[int] = DEFAULT_HIDDEN, fit: TerminationFitConfig | None = None) -> Path:
    """The cache file of a predictor fitted by :func:`resolve_termination`: one per (dataset, seed, predictor
    settings), ``folder/<name>-termination-<digest>.pt``."""
    fit = fit or TerminationFitConfig()
    key = {"dataset": dataset, "seed": int(seed), "hidden": list(hidden), "units": DEFAULT_COORDINATE_UNITS,
           "fit": {**fit.cache_key(), "seed": int(seed)}}
    digest = hashlib.sha1(json.dumps(key, sort_keys=True).encode()).hexdigest()[:10]
    return Path(folder) / f"{name}-termination-{digest}.pt"


def termination_name(setting: str | None, task) -> str:
    """The termination ``setting`` (``MLIRLConfig.termination``) stands for, checked without any data:
    ``"learned"``, ``"never"`` (also for ``"none"``) or a registered function's name; ``None``: the task's own
    (``task``: a ``TaskSpec`` or a name ``get_task`` knows). Raises ``ValueError`` for an unknown name.

    >>> termination_name(None, "hopper"), termination_name("none", "hopper")
    ('hopper', 'never')
    >>> termination_name(None, "InvertedDoublePendulum-v5")  # a task derived from its env
    'learned'
    """
    from ..envs.termination import LEARNED, TERMINATION_FNS
    from ..tasks import get_task

    spec = get_task(task) if isinstance(task, str) else task
    name = spec.termination if setting is None else setting
    if name in NO_TERMINATION:
        return "never"
    if name != LEARNED and name not in TERMINATION_FNS:
        raise ValueError(f"unknown termination {name!r}: None (the task's own), 'learned', 'none', 'never' "
                         f"or a registered function: {sorted(TERMINATION_FNS)} (add one with "
                         f"register_termination)")
    return name


def resolve_termination(setting: str | None, task, transitions: TensorDict | None = None, *,
                        predictor: TerminationPredictor | None = None, path: str | os.PathLike | None = None,
                        seed: int = 0, hidden: Sequence[int] = DEFAULT_HIDDEN,
                        fit: TerminationFitConfig | None = None, log: Callable[[str], None] | None = None):
    """The termination function (``next_obs [*B, d] → bool [*B, 1]``) of a run, from
    ``MLIRLConfig.termination``.

    Args:
        setting: ``None``: the task's own (``TaskSpec.termination``); ``"none"``/``"never"``: no termination
            (only non-finite states); ``"learned"``: a :class:`TerminationPredictor` (``predictor``, or one
            read from ``path``, or fitted on ``transitions`` and saved to ``path``); any other name: a
            registered function (``torchrl_mlirl.envs.termination``).
        task: a ``TaskSpec`` or a name ``get_task`` knows.
        transitions: the dataset a learned predictor is fitted on. With no terminal row ``"learned"`` gives
            ``never`` (one line is logged).
        seed, hidden, fit: the predictor's fit (``fit.seed`` is replaced by ``seed``).
        log: where the one-line messages go (``None``: ``print``, flushed).

    Raises ``ValueError`` for an unknown name, and for ``"learned"`` with neither ``predictor`` nor
    ``transitions``.

    >>> resolve_termination(None, "hopper").__name__, resolve_termination("never", "hopper").__name__
    ('hopper_termination', 'never_termination')
    """
    from ..envs.termination import LEARNED, get_termination_fn, never_termination
    from ..tasks import get_task

    spec = get_task(task) if isinstance(task, str) else task
    log = log or functools.partial(print, flush=True)
    name = termination_name(setting, spec)
    if name == "never":
        return never_termination
    if name != LEARNED:
        return get_termination_fn(name)
    if predictor is not None:
        return predictor
    if transitions is None:
        raise ValueError(
            f"termination 'learned' ({'MLIRLConfig.termination' if setting else f'the task {spec.name!r}'}) "
            "needs a fitted TerminationPredictor: pass it (e.g. MLIRLTrainer(..., termination_fn=...)), get "
            "one from resolve_termination('learned', task, transitions), or set termination='never' or a "
            "registered function's name")
    flags = transitions.get(("next", "terminated"), None)
    if flags is None:
        raise ValueError("termination 'learned': the transitions lack ('next', 'terminated')")
    if not bool(flags.any()):
        log(f"termination: 'learned' for {spec.name}, but the dataset has no terminal transitions: using "
            "'never' (only non-finite states terminate)")
        return never_termination
    obs_dim = transitions["next", "observation"].shape[-1]
    if path is not None and Path(path).exists():
        pred = TerminationPredictor.load(path)
        if pred.obs_dim != obs_dim or pred.transition_inputs:
            raise ValueError(f"termination predictor {path} takes obs dim {pred.obs_dim} "
                             f"(transition_inputs={pred.transition_inputs}), the dataset has {obs_dim}; "
                             "delete it to refit")
        log(f"termination: reusing {path} ({_summary(pred.report)})")
        return pred
    fit = dataclasses.replace(fit or TerminationFitConfig(), seed=int(seed))
    pred = TerminationPredictor(obs_dim, hidden=hidden)
    report = pred.fit(transitions, fit)
    if path is not None:
        pred.save(path)
    log(f"termination: learned predictor fitted on {report.train_size} transitions ({_summary(pred.report)})"
        + (f", saved to {path}" if path is not None else ""))
    return pred


def _summary(report: dict | None) -> str:
    if not report:
        return "no fit report"
    faces = ", ".join(f"x{f['coordinate']} {'<' if f['side'] == 'low' else '>'} {f['bound']:.4g}"
                      for f in report.get("faces", []))
    return (f"holdout precision {report['precision']:.3f}, recall {report['recall']:.3f}, "
            f"F1 {report['f1']:.3f} on {report['holdout_positives']} terminal of {report['holdout_size']}, "
            f"{report['steps']} steps; faces: {faces or 'none'}")
