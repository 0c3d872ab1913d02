"""Typed configuration of an ML-IRL run, and the per-cell config files (``torchrl_mlirl/configs/*.json``).

A cell file (e.g. ``hopper-medium-expert.json``) holds only what differs from the defaults: the rollout horizon,
penalty kind and λ (and mostly the ensemble size) of the ML-IRL reference code's per-dataset settings (tuned by Lu
et al. for MOPO), and the settings adopted per task from ``benchmarks/stability`` (the run's budget ``num_iters``,
the world-model fit shared by the seeds, the policy and reward phases): the fixed setting of the cell's runs.
Command-line overrides go on top.

Example:
    >>> from torchrl_mlirl.config import load_config
    >>> cfg = load_config("hopper", "medium-expert", overrides={"num_iters": 10})
    >>> cfg.num_members, cfg.horizon, cfg.penalty, cfg.penalty_coef, cfg.num_iters
    (7, 43, 'max_aleatoric', 5.9, 10)
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

CONFIG_DIR = Path(__file__).parent / "configs"


@dataclass
class MLIRLConfig:
    # ------------------------------------------------------------------ identity
    task: str = "hopper"
    """Task name (``hopper``, ``halfcheetah``, ``walker2d``)."""
    dataset_type: str = "medium-expert"
    """Dataset type (``medium``, ``medium-replay``, ``medium-expert``; ``--dataset-type``): it picks the cell's
    config file and names the run's files and result rows (the summary's ``dataset``). Where the data comes
    from is the run's ``--dataset`` (a folder or an id), not a config field."""
    seed: int = 0
    """Seed of torch, the model env and the evaluation envs."""
    # ------------------------------------------------------------------ world model
    model_seed: int | None = None
    """Seed of the world-model fit (initial weights, split, bootstrap, minibatch order); ``None``: ``seed``. Runs
    of several seeds that set one value share one fit per dataset, as the reference code does (hours saved; the
    seeds then differ in demos, policy, reward and rollouts, not in the world model)."""
    num_members: int = 7
    """Ensemble size E."""
    num_elites: int = 5
    """Elite members that sample next states."""
    model_hidden: tuple[int, ...] = (200, 200, 200, 200)
    """Hidden widths of each ensemble member."""
    model_holdout_fraction: float = 0.2
    """Holdout share of the transitions for early stopping and elite selection."""
    model_max_holdout: int = 50_000
    """Cap on the holdout size."""
    model_max_epochs: int = 1000
    """Epoch cap of the world-model fit."""
    model_patience: int = 5
    """Epochs without any member improving by > 1% before the fit stops."""
    model_bf16: bool = False
    """Fit the world model under bf16 autocast (``FitConfig.bf16``): 1.43× faster epochs on this project's AMX
    CPUs with the same holdout MSE (``benchmarks/throughput/bf16_fit.md``); off by default to keep the reference numerics."""
    termination: str | None = None
    """Termination of the model rollouts: ``None``: the task's own (``TaskSpec.termination``); ``"learned"``: a
    ``TerminationPredictor`` fitted on the dataset's terminal flags (``train_mlirl.py`` fits it before the world
    model and caches it next to it; ``"never"`` when the dataset has no terminal transition); ``"none"`` or
    ``"never"``: none (only non-finite states end); or a function's name (``register_termination``). See
    ``torchrl_mlirl.modules.resolve_termination``."""
    termination_faces: bool = True
    """With ``termination="learned"``: the predictor also terminates beyond the dataset's non-terminal range on
    each coordinate side that terminal rows cross (``TerminationFitConfig.faces``). Off: the classifier alone,
    which missed most terminal states of hopper's model rollouts
    (``benchmarks/diagnostics/learned_termination_faces.md``)."""
    termination_rule: str = "sampled"
    """Which predicted next states the rollouts' termination reads (``torchrl_mlirl.envs.TERMINATION_RULES``):
    ``"sampled"``, the state each row moves to (one random elite's sample, the reference's rule); ``"any_elite"``,
    also every elite's own sample, so a rollout ends where any elite predicts a fall (pessimistic where the elites
    disagree on it). Every model env of the run uses it: SAC's rollouts, the reward step's agent side and the
    offline estimate."""
    # ------------------------------------------------------------------ policy phase (model-based SAC)
    horizon: int = 5
    """Model rollout length h."""
    penalty: str = "max_aleatoric"
    """Uncertainty penalty kind (see ``torchrl_mlirl.envs.PENALTY_KINDS``)."""
    penalty_coef: float = 1.0
    """λ of ``r_θ − λ·U``."""
    rollout_batch: int = 5_000
    """Start states (parallel model rollouts) per iteration (the reference: 50,000; 5,000 keeps a CPU iteration
    short while the model buffer still holds 5,000 × horizon × ``model_retain_iters`` transitions)."""
    model_retain_iters: int = 5
    """The model buffer holds this many iterations of rollouts (FIFO)."""
    sac_updates_per_iter: int = 1_000
    """SAC gradient updates per iteration."""
    batch_size: int = 256
    """SAC minibatch (real + model transitions)."""
    real_ratio: float = 0.05
    """Share of real dataset transitions in each SAC minibatch (relabelled with r_θ; the true reward is never
    used)."""
    lr: float = 3e-4
    """Adam learning rate of the critics and the temperature, and of the actor unless ``actor_lr`` is set (at the
    start of the run; see ``lr_schedule``)."""
    actor_lr: float | None = None
    """Adam learning rate of the actor alone (the MOPO-family libraries' walker2d setting: actor 1e-4, critics
    3e-4); ``None``: ``lr``. ``lr_schedule`` scales it by the same factor."""
    lr_schedule: str = "constant"
    """How that learning rate moves over the run's budget of ``num_iters`` iterations: ``"constant"``, or
    ``"cosine"``, a half cosine from ``lr`` down to ``lr · lr_final_fraction`` at the end of the budget, set at the
    start of each iteration (``optim.lr_factor``). Annealing shrinks how far the policy moves between the final
    window's evaluations; the reward optimiser keeps ``reward_lr``."""
    lr_final_fraction: float = 0.0
    """With ``lr_schedule="cosine"``: the learning rate at the end of the budget, as a fraction of ``lr``."""
    gamma: float = 0.99
    """Discount of SAC."""
    tau: float = 0.005
    """Target-critic Polyak rate, applied after every update."""
    alpha_init: float = 1.0
    """Initial SAC temperature."""
    target_entropy: float | None = None
    """SAC target entropy; ``None``: −|A|/2 as the reference."""
    num_cells: tuple[int, ...] = (256, 256, 256)
    """Hidden widths of the SAC actor and critics."""
    critic_layer_norm: bool = False
    """A ``LayerNorm`` after each hidden layer of the critics (``make_qvalue(layer_norm=True)``)."""
    actor_ema: float | None = None
    """Polyak rate of a moving average of the actor's parameters, updated after every SAC update; the average is
    then the policy that is evaluated, saved as the run's policy and rolled out for the reward phase's agent side
    (the trained actor still collects the SAC rollouts). ``None``: the actor itself. 0.005 averages over ~200
    updates."""
    bc_coef: float = 0.0
    """TD3+BC's behaviour-cloning term in the actor's loss, on the dataset rows of each SAC minibatch
    (``objectives.SACBCLoss``): ``bc_coef · |loss_actor| · mean (tanh(loc(s)) − a)²``; 0.4 is TD3+BC's weight
    (its α = 2.5). 0: plain ``SACLoss``. Needs ``real_ratio > 0``."""
    num_qvalue_nets: int = 2
    """Critics of ``SACLoss``; the target and the actor's objective take their minimum (2: SAC; 10: SAC-N)."""
    sac_compile: str | None = None
    """``torch.compile`` backend for the SAC loss's forward and backward (``SACLoss`` only; the optimiser and target
    steps stay eager); ``None``: eager. ``"aot_eager"`` (the captured graph run op by op with eager kernels, without
    the TensorDict and module code around them) was 1.08× faster per update on this project's CPUs; ``"inductor"``
    was slower (``THROUGHPUT.md`` §1)."""
    method: str = "mlirl"
    """What trains the policy's reward (the names of ``--method``): ``"mlirl"``, ML-IRL (r_θ learned from the
    demos by ``MLIRLRewardLoss``: the demos against the policy's model rollouts); ``"clare"``, CLARE
    (``CLARERewardLoss``: the demos and the model-certain pairs of dataset ∪ demos, weighted as CLARE, against
    the policy's pairs in the model buffer); ``"oracle"``, the same model-based SAC on the TRUE reward (MOPO: the
    world model's reward head on model transitions, the dataset's reward on real ones, no reward phase; it needs
    a world model fitted with ``predict_reward=True``); ``"transfer"``, reward transfer (the paper's Fig. 4): the
    same model-based SAC on a frozen r_θ read from ``reward_path`` (model and dataset transitions both labelled
    with it), no reward phase. The policy phase is the same for all four."""
    reward_path: str | None = None
    """For ``method="transfer"``: an ML-IRL run's ``checkpoint.pt`` (its ``reward`` entry) or a saved
    ``state_dict`` of the reward net (its architecture must match ``reward_hidden``/``reward_output``)."""
    # ------------------------------------------------------------------ reward phase
    reward_every: int = 1
    """Take reward steps every this many iterations."""
    reward_steps: int = 1
    """Reward gradient steps per reward phase."""
    reward_lr: float = 1e-4
    """Adam learning rate of r_θ."""
    reward_lr_schedule: str = "constant"
    """How r_θ's learning rate moves over the budget of ``num_iters`` iterations, as ``lr_schedule`` moves SAC's:
    ``"constant"``, or ``"cosine"``, a half cosine from ``reward_lr`` down to 0 at the end of the budget, so that
    the reward settles and the final window's policy trains against an r_θ that hardly moves any more (the oracle's
    condition: its reward never moves)."""
    reward_weight_decay: float = 1e-3
    """Adam (coupled L2) weight decay of r_θ (the reference's value)."""
    reward_estimator: str = "mean"
    """``"mean"`` (the reference) or ``"trajectory"`` (the paper's discounted per-trajectory sums)."""
    reward_gamma: float = 0.99
    """Discount of the trajectory estimator."""
    reward_agent_source: str = "rollouts"
    """``"rollouts"``: model rollouts of the current policy from the demos' initial states (the paper);
    ``"buffer"``: a sample of the model buffer (unordered transitions: the ``"mean"`` estimator only)."""
    reward_rollouts_per_demo: int = 10
    """Model rollouts started from each demo's initial state in a reward phase."""
    reward_horizon: int = 1000
    """Length of those rollouts, and the expert prefix compared with them (the reference uses 200)."""
    reward_l2: float = 0.0
    """Coefficient of mean r² (both sides)."""
    reward_grad_penalty: float = 0.0
    """Coefficient of the input-gradient penalty."""
    reward_hidden: tuple[int, ...] = (256, 256)
    """Hidden widths of r_θ."""
    reward_clamp: float | None = None
    """Clamp of r_θ's output (the reference: 10); ``None`` for none."""
    reward_output: str | None = None
    """``None``: a linear output (the reference); ``"softplus"``: a positive reward, i.e. a survival bias in tasks
    whose episodes terminate (see ``RewardMLP``)."""
    reward_std: float | None = None
    """``None``: the policy sees r_θ as learned. A float: the policy sees ``c·r_θ`` (SAC's minibatches, the model
    rollouts, the model estimate; the reward loss trains r_θ itself), where ``c = reward_std / std(r_θ)`` over a
    fixed sample of ``MLIRLTrainer.REWARD_STD_PAIRS`` dataset pairs, re-measured after each reward phase. The loss, a
    difference of means, leaves r_θ's scale free, so without this r_θ's weight against λ·U drifts as θ trains;
    with it λ is in units of r_θ's spread over the data. A rescale, no shift: a terminating task keeps r_θ's sign."""
    clare_threshold: float = 0.5
    """CLARE: a pair of dataset ∪ demos is model-certain when its uncertainty is below this share of the largest
    (the authors' default 0.5; 0.1 for halfcheetah-medium)."""
    clare_uncertainty: str = "max_aleatoric"
    """CLARE: the uncertainty that weights the data, over the elites (a ``PENALTY_KINDS`` name; the authors':
    ``max_aleatoric``)."""
    clare_reg_coef: float = 1.0
    """CLARE: the coefficient of mean r² over the agent and data pairs (the authors': 1)."""
    clare_batch_size: int = 5_000
    """CLARE: pairs drawn from each of demos, dataset ∪ demos and the model buffer for one reward step."""
    # ------------------------------------------------------------------ schedule, evaluation, files
    num_iters: int = 200
    """Iterations (one rollout collection + ``sac_updates_per_iter`` SAC updates each)."""
    eval_every: int = 5
    """Evaluate in the real env every this many iterations, for the learning curve."""
    eval_last: int = 10
    """Also evaluate after each of the final this many iterations: the run's score, L10, is their mean
    (``torchrl_mlirl.protocol``)."""
    eval_episodes: int = 10
    """Deterministic real-env episodes per evaluation."""
    model_eval_rollouts: int = 50
    """At each evaluation, also roll the deterministic policy out this many times in the world model (from the
    demos' initial states, up to the task's episode limit, the same model noise each time) and log the mean
    return under the training reward (r_θ − λ·U; the oracle: the model's reward − λ·U) as ``model_return``: an
    estimate that reads no true reward, i.e. what a user without the env can select a policy by
    (``protocol.model_selection``). It leaves training unchanged; it costs a few seconds per evaluation
    (hopper, 1000 model steps of 50 rollouts: ~6.6 ms a step on one loaded core here). 0: off."""
    checkpoint_every: int = 5
    """Write the full checkpoint every this many iterations (and after the last)."""
    logger: str = "csv"
    """``csv``, ``tensorboard``, ``wandb`` or ``""``."""
    num_threads: int | None = None
    """``torch.set_num_threads`` (``None``: torch's default)."""
    device: str = "cpu"
    """Where the run trains (``cpu``, ``cuda``, ``cuda:1``, …; ``torchrl_mlirl.device``): the world model, its fit
    and rollouts, the model envs, the collector, both replay buffers, SAC and the reward loss. Real-env
    evaluation runs on the CPU (a copy of the policy). A run may resume on another device than it started on."""
    extra: dict = field(default_factory=dict)
    """Free-form notes stored with the results."""

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


RENAMED_FIELDS = {"dataset": "dataset_type", "reward_source": "method", "reward_objective": "method"}
"""Config fields of earlier versions and the field that replaced each (``dataset`` of ``MLIRLConfig``, ``BCConfig``
and ``OfflineILConfig``; ``reward_source``/``reward_objective`` of ``MLIRLConfig``)."""
_LEGACY_METHODS = {"learned": "mlirl", "true": "oracle", "fixed": "transfer"}


def upgrade_config(saved: dict | None) -> dict | None:
    """A config saved by an earlier version (a checkpoint's or a summary's ``config``) under today's field names,
    so that its runs resume and transfer: ``dataset`` → ``dataset_type``; ``reward_source`` (``learned`` /
    ``true`` / ``fixed``) with ``reward_objective`` (``mlirl`` / ``clare``) → ``method`` (``mlirl``, ``clare``,
    ``oracle``, ``transfer``); a learned termination without ``termination_faces`` ran without faces
    (``termination_faces=False``); a model-free baseline's config (``num_steps``) without ``obs_norm`` ran on raw
    observations (``obs_norm=False``). Today's configs (and ``None``, a checkpoint without one) pass unchanged.

    >>> upgrade_config({"dataset": "medium", "reward_source": "learned", "reward_objective": "clare", "lr": 1e-3})
    {'lr': 0.001, 'dataset_type': 'medium', 'method': 'clare'}
    >>> upgrade_config({"dataset": "medium", "reward_source": "true"})["method"]
    'oracle'
    >>> upgrade_config({"task": "hopper", "termination": "learned"})["termination_faces"]
    False
    >>> "termination_faces" in upgrade_config({"task": "InvertedDoublePendulum-v5", "lr": 1e-3})  # e.g. BC's
    False
    >>> upgrade_config({"task": "hopper", "num_steps": 50_000, "lr": 1e-4})["obs_norm"]  # a BC run before obs_norm
    False
    """
    if saved is None:
        return None
    out = {k: v for k, v in saved.items() if k not in RENAMED_FIELDS}
    if "dataset" in saved:
        out["dataset_type"] = saved["dataset"]
    if "reward_source" in saved:
        method = _LEGACY_METHODS[saved["reward_source"]]
        out["method"] = saved.get("reward_objective", "mlirl") if method == "mlirl" else method
    if "termination_faces" not in saved and "termination" in saved and "task" in saved:  # model-based configs
        from .modules.termination import termination_name  # lazy: modules import this module's neighbours

        try:
            if termination_name(saved.get("termination"), saved["task"]) == "learned":
                out["termination_faces"] = False
        except ValueError:  # a task or termination this checkout does not know: left as it is
            pass
    if "num_steps" in saved and "obs_norm" not in saved:  # a model-free baseline from before obs_norm
        out["obs_norm"] = False
    return out


GENERIC_CONFIG = CONFIG_DIR / "generic.json"
"""The config of a (task, dataset) pair without a cell file, e.g. a task derived from a Gymnasium id."""


def config_path(task: str, dataset_type: str) -> Path:
    """The cell's file ``configs/<task>-<dataset_type>.json``, or ``configs/generic.json`` where there is none."""
    cell = CONFIG_DIR / f"{task}-{dataset_type}.json"
    return cell if cell.exists() else GENERIC_CONFIG


def load_config(task: str, dataset_type: str, overrides: dict[str, Any] | None = None,
                path: str | Path | None = None) -> MLIRLConfig:
    """Defaults, then the cell's config file (or ``path``), then ``overrides``; unknown keys raise.

    A (task, dataset) pair without a cell file (any task derived from a Gymnasium id, or a dataset type
    without tuned settings) reads ``configs/generic.json``: it pins the settings the cell files tune to the
    ``MLIRLConfig`` defaults (7 ensemble members, rollout horizon 5, the ``max_aleatoric`` penalty with
    λ = 1); every other field keeps its default. Nothing is printed; ``path`` (``--config``) replaces either
    file.

    >>> load_config("ant_v5", "medium") == MLIRLConfig(task="ant_v5", dataset_type="medium")
    True
    """
    values: dict[str, Any] = {"task": task, "dataset_type": dataset_type}
    file = Path(path) if path is not None else config_path(task, dataset_type)
    if file.exists():
        values.update(json.loads(file.read_text()))
    elif path is not None:
        raise FileNotFoundError(f"no config file {file}")
    values.update(overrides or {})
    return config_from(MLIRLConfig, values)


def config_from(cls, values: dict[str, Any], what: str = "config keys"):
    """``cls(**values)`` for a config dataclass, from JSON-like values (a file, ``parse_overrides``): lists become
    tuples, and keys that are not fields raise a ``ValueError`` naming them, ``unknown <what> [...]`` (a renamed
    one with its new name).

    >>> from torchrl_mlirl.trainers.sac import OnlineSACConfig
    >>> config_from(OnlineSACConfig, {"num_cells": [64, 64]}).num_cells
    (64, 64)
    """
    check_fields(values, {f.name for f in fields(cls)}, what)
    return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in values.items()})


def check_fields(values: dict[str, Any], known, what: str) -> None:
    """Raise a ``ValueError`` naming the keys of ``values`` that are not in ``known`` (a renamed one with its
    new name), as ``unknown <what> [...]``."""
    unknown = sorted(set(values) - set(known))
    if unknown:
        renamed = [f"{k} is now {RENAMED_FIELDS[k]}" for k in unknown if k in RENAMED_FIELDS]
        raise ValueError(f"unknown {what} {unknown}" + (f" ({'; '.join(renamed)})" if renamed else ""))


# ---------------------------------------------------------------------------------------------- a run's config
MODEL_BASED_METHODS = ("mlirl", "clare", "oracle", "transfer")
"""Methods that train SAC in the world model (``MLIRLConfig``, ``MLIRLTrainer``)."""
METHOD_SETTINGS: dict[str, dict[str, Any]] = {
    "clare": {"reward_lr": 5e-5, "reward_weight_decay": 1e-5, "reward_every": 2, "penalty_coef": 0.0,
              "reward_std": None},
}
"""What a model-based method sets on top of the cell's config (``--set`` goes on top of these). CLARE's reward
optimiser follows the authors' code: Adam at 5e-5 with weight decay 1e-5, one step per 2,000 SAC updates (theirs:
50 steps over 90,400 updates). CLARE's conservatism is in its reward (model-uncertain pairs weighted down), and its
authors' policy phase has no uncertainty penalty: λ = 0 here too. Under the cell's λ (hopper medium-expert: 5.9)
CLARE's small reward (≈ 0.08 per step) is far below the penalty (0.6–1.9) and the policy learns to fall at once:
L10 0.2% of the demonstrator, against 86.5% with λ = 0 on the same setting
(``benchmarks/results/mlirl_vs_clare/``). CLARE's reward also keeps its own scale where a cell's config rescales
ML-IRL's (``reward_std``, a weight against a penalty CLARE does not have)."""
MODEL_FREE_METHODS = ("bc", "iqlearn", "valuedice", "valuedice_demos")
"""Methods without a world model: BC (``BCConfig``), IQ-Learn and ValueDICE (``OfflineILConfig``; on demos + dataset,
or, ``valuedice_demos``, on the demos alone as the paper runs it)."""
METHODS = (*MODEL_BASED_METHODS, *MODEL_FREE_METHODS)


def parse_overrides(items: list[str]) -> dict[str, Any]:
    """``["key=value", …]`` → ``{key: value}``, each value read as JSON where it parses (``3``, ``true``,
    ``[64, 64]``), else kept as a string.

    >>> parse_overrides(["num_iters=3", "penalty=ensemble_std", "num_cells=[64,64]"])
    {'num_iters': 3, 'penalty': 'ensemble_std', 'num_cells': [64, 64]}
    """
    out = {}
    for item in items:
        if "=" not in item:
            raise ValueError(f"an override is key=value, got {item!r}")
        k, v = item.split("=", 1)
        try:
            out[k] = json.loads(v)
        except json.JSONDecodeError:
            out[k] = v
    return out


_REWARD_LEARNING = ("reward_every", "reward_steps", "reward_lr", "reward_lr_schedule", "reward_weight_decay",
                    "reward_estimator", "reward_gamma", "reward_agent_source", "reward_rollouts_per_demo",
                    "reward_horizon", "reward_l2", "reward_grad_penalty")
_CLARE = ("clare_threshold", "clare_uncertainty", "clare_reg_coef", "clare_batch_size")
UNREAD_FIELDS: dict[str, frozenset[str]] = {
    "mlirl": frozenset(("reward_path", *_CLARE)),
    "clare": frozenset(("reward_path",)),
    "transfer": frozenset((*_REWARD_LEARNING, *_CLARE)),
    "oracle": frozenset(("reward_path", *_REWARD_LEARNING, *_CLARE, "reward_hidden", "reward_clamp", "reward_output",
                         "reward_std")),
}
"""``MLIRLConfig`` fields a model-based method's training does not read (the oracle learns and uses no r_θ; a
transfer run's r_θ is frozen): two runs that differ only there ran the same setting (``results.setting_diff``)."""


def run_config(method: str, task: str, dataset_type: str, seed: int = 0, overrides: dict[str, Any] | None = None,
               path: str | Path | None = None, reward_from: str | Path | None = None):
    """The config a run of ``method`` on (``task``, ``dataset``) trains under: ``BCConfig`` (bc),
    ``OfflineILConfig`` (iqlearn, valuedice, valuedice_demos) from their defaults and ``overrides``, with the cell's
    budget (``num_steps``: the per-task config's ``num_iters`` × ``sac_updates_per_iter``, unless overridden);
    ``MLIRLConfig`` (mlirl, clare, oracle, transfer) from :func:`load_config` with the method's settings
    (``METHOD_SETTINGS``; transfer: :func:`transfer_overrides` of ``reward_from``) under ``overrides``. Unknown
    fields raise ``ValueError``.

    >>> cfg = run_config("oracle", "hopper", "medium-expert", seed=1)
    >>> cfg.method, cfg.dataset_type, cfg.num_iters * cfg.sac_updates_per_iter
    ('oracle', 'medium-expert', 50000)
    >>> run_config("bc", "hopper", "medium-expert").num_steps  # the same budget
    50000
    """
    overrides = dict(overrides or {})
    if method in MODEL_FREE_METHODS:
        from .trainers import BCConfig, OfflineILConfig

        if "num_steps" not in overrides:  # the cell's budget, the same for every method compared on it
            cell = load_config(task, dataset_type, path=path)
            overrides["num_steps"] = cell.num_iters * cell.sac_updates_per_iter

        cls, extra = ((BCConfig, {}) if method == "bc" else
                      (OfflineILConfig, {"method": "valuedice", "policy_data": "demos"}) if method == "valuedice_demos"
                      else (OfflineILConfig, {"method": method}))
        try:
            return cls(task=task, dataset_type=dataset_type, seed=seed, **extra, **overrides)
        except TypeError as e:
            raise ValueError(f"{method} takes {cls.__name__} fields: {e}") from None
    if method not in METHODS:
        raise ValueError(f"unknown method {method!r}; choose from {METHODS}")
    overrides = {"method": method, **METHOD_SETTINGS.get(method, {}), **overrides}
    if method == "transfer":
        overrides = {**transfer_overrides(reward_from), **overrides}
    return load_config(task, dataset_type, overrides={"seed": seed, **overrides}, path=path)


def transfer_overrides(reward_from: str | Path | None) -> dict[str, Any]:
    """The frozen-reward settings of a reward-transfer run: the source ML-IRL run's checkpoint (a run folder or
    its ``checkpoint.pt``) and its reward network's architecture."""
    from .checkpoint import safe_load

    if not reward_from:
        raise ValueError("reward transfer needs reward_from, the source ML-IRL run (its folder or its "
                         "checkpoint.pt)")
    file = Path(reward_from)
    file = file / "checkpoint.pt" if file.is_dir() else file
    if not file.exists():
        raise ValueError(f"reward_from: {file} does not exist")
    src = upgrade_config(safe_load(file).get("config")) or {}
    if src.get("method", "mlirl") not in ("mlirl", "clare"):
        raise ValueError(f"reward_from: {file} is not a run that learns a reward (method={src.get('method')!r})")
    keys = ("reward_hidden", "reward_clamp", "reward_output")
    return {"method": "transfer", "reward_path": str(file), **{k: src[k] for k in keys if k in src},
            "extra": {"reward_from": str(file), "reward_from_dataset": src.get("dataset_type")}}
