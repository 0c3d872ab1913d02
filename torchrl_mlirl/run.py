"""One run of any method, from its config to ``summary.json``: the logic behind ``scripts/train_mlirl.py`` and
each cell of ``scripts/benchmark.py``.

A run reads its dataset (:func:`load_run_dataset`) and demos (:func:`load_run_demos`), trains (:func:`train`:
BC on the demos; IQ-Learn / ValueDICE on demos + dataset; ML-IRL, the oracle and reward transfer in the world
model, which is fitted once per dataset and cached, :mod:`torchrl_mlirl.world_model`), and :func:`finish_run`
plots its curve and copies the summary to a results folder under the cell's name
(:func:`run_name`). ``summary.json`` names the commits the run was started and resumed on
(:func:`torchrl_mlirl.checkpoint.record_commit`, called before training).

Example (tiny sizes; ``scripts/train_mlirl.py`` does the same from its command line):
    >>> from torchrl_mlirl.config import run_config                                             # doctest: +SKIP
    >>> from torchrl_mlirl.run import finish_run, load_run_demos, run_name, train               # doctest: +SKIP
    >>> cfg = run_config("mlirl", "hopper", "medium-expert", seed=0, overrides={"num_iters": 2})  # doctest: +SKIP
    >>> demos, held = load_run_demos("hopper", 5, experts="../shared/experts")                 # doctest: +SKIP
    >>> summary = train("mlirl", cfg, demos, "runs/x", eval_expert=held)                       # doctest: +SKIP
    >>> finish_run(summary, "runs/x", run_name("hopper", "medium-expert", "mlirl", 5, 0))       # doctest: +SKIP
"""

from __future__ import annotations

import shutil
from pathlib import Path

from tensordict import TensorDict

from .checkpoint import check_resume_config, safe_load
from .config import MODEL_FREE_METHODS, upgrade_config
from .data import ExpertDemos, default_cache_dir, load_transitions
from .world_model import get_world_model, model_seed, world_model_files


def run_name(task: str, dataset: str, method: str, num_demos: int, seed: int) -> str:
    """A cell's name, which names its run folder and result files: ``<task>-<dataset>-<method>-d<N>-s<seed>``."""
    return f"{task}-{dataset}-{method}-d{num_demos}-s{seed}"


def load_run_dataset(task: str, dataset_type: str, dataset: str | None = None, root: str | None = None
                     ) -> tuple[str, TensorDict]:
    """``(source, transitions)``: ``dataset`` (a local folder, ``d4rl:<id>``, ``minari:<id>`` under ``root``)
    or the builder's cache ``<cache>/<task>/<dataset_type>``, validated for ``task``."""
    source = dataset or str(default_cache_dir() / task / dataset_type)
    transitions = load_transitions(source, task=task, root=root)
    print(f"dataset {source}: {transitions.shape[0]} transitions", flush=True)
    return source, transitions


def load_run_demos(task: str, num_demos: int, heldout_demos: int = 2, seed: int = 0, demos: str | None = None,
                   experts: str | None = None, root: str | None = None) -> tuple[ExpertDemos, TensorDict | None]:
    """The first ``num_demos`` complete trajectories of ``demos`` (a saved ``ExpertDemos`` file or a dataset
    split at its episode ends) or of fresh rollouts of the ``experts`` actors (seeded by ``seed``), and up to
    ``heldout_demos`` more as held-out transitions for the reward metric (``None`` when none are left, or when
    they carry no rewards). Bad counts or sources raise ``ValueError`` before any rollout."""
    if num_demos < 1:
        raise ValueError(f"num_demos must be at least 1, got {num_demos}")
    if heldout_demos < 0:
        raise ValueError(f"heldout_demos must be at least 0, got {heldout_demos}")
    wanted = num_demos + heldout_demos
    if demos:
        try:
            everything = ExpertDemos.from_source(demos, task, wanted, min_trajectories=num_demos, root=root)
        except (ValueError, FileNotFoundError) as e:
            raise ValueError(f"demos: {e}") from None
    elif experts:
        everything = ExpertDemos.from_expert(experts, task, wanted, seed=seed)
    else:
        raise ValueError("no demos: give experts (expert actors to roll out) or demos (saved demos or a dataset)")
    chosen, rest = everything.split(num_demos)
    held = None if rest is None else rest.transitions()
    if not chosen.has_returns:
        print(f"note: the demos of {demos} carry no rewards (NaN): training works, but the demonstrator's "
              f"return is NaN and percent_of_demonstrator is undefined", flush=True)
    if held is not None and not bool(held["next", "reward"].isfinite().all()):
        print("note: the held-out demos carry no rewards (NaN): the expert reward metric is off", flush=True)
        held = None
    return chosen, held


def prepare_world_model(cfg, dataset: str | None = None, root: str | None = None):
    """The run's dataset, world model and rollout termination: ``(transitions, world_model, termination_fn)``.
    A ``"learned"`` termination is fitted (or read from its cache file next to the world model) first."""
    from .modules.termination import TerminationFitConfig, predictor_path, resolve_termination

    source, transitions = load_run_dataset(cfg.task, cfg.dataset_type, dataset, root)
    wm_path, fit_path = world_model_files(source, cfg)
    fit = TerminationFitConfig(faces=cfg.termination_faces)
    term_path = predictor_path(wm_path.parent, f"{cfg.task}-{cfg.dataset_type}", source, model_seed(cfg), fit=fit)
    termination_fn = resolve_termination(cfg.termination, cfg.task, transitions, path=term_path,
                                         seed=model_seed(cfg), fit=fit)
    return transitions, get_world_model(transitions, cfg, wm_path, fit_path), termination_fn


def train(method: str, cfg, demos: ExpertDemos, workdir: str | Path, *, eval_expert: TensorDict | None = None,
          dataset: str | None = None, root: str | None = None) -> dict:
    """Train ``method`` under ``cfg`` (:func:`torchrl_mlirl.config.run_config`) in ``workdir`` (resuming its
    checkpoint) and return the summary. A model-based run whose checkpoint was written under other settings is
    refused before its world model is prepared (which may mean a fit of an hour)."""
    from .trainers import BCTrainer, MLIRLTrainer, OfflineILTrainer

    workdir = Path(workdir)
    if method == "bc":  # demos only: no dataset, no world model
        return BCTrainer(cfg, demos, workdir).train()
    if method in MODEL_FREE_METHODS:  # demos + the reward-free dataset (or the demos alone), no world model
        data = None if cfg.policy_data == "demos" else load_run_dataset(cfg.task, cfg.dataset_type, dataset, root)[1]
        return OfflineILTrainer(cfg, data, demos, workdir).train()
    ckpt = workdir / "checkpoint.pt"
    if ckpt.exists():
        check_resume_config(upgrade_config(safe_load(ckpt).get("config")), cfg.to_dict(), ckpt, defaults=type(cfg)().to_dict())
    transitions, wm, termination_fn = prepare_world_model(cfg, dataset, root)
    trainer = MLIRLTrainer(cfg, transitions, demos, wm, workdir, eval_expert=eval_expert,
                           termination_fn=termination_fn)
    try:
        return trainer.train()
    finally:
        trainer.close()


def finish_run(summary: dict, workdir: str | Path, name: str, results_dir: str | Path | None = None) -> None:
    """Plot the curve next to ``summary.json``, copy both to ``results_dir`` as ``<name>.json`` / ``<name>.png``,
    and print the scores."""
    from .plotting import plot_curve

    workdir = Path(workdir)
    plot_curve(summary, workdir / "curve.png")
    if results_dir:
        out = Path(results_dir)
        out.mkdir(parents=True, exist_ok=True)
        shutil.copy(workdir / "summary.json", out / f"{name}.json")
        shutil.copy(workdir / "curve.png", out / f"{name}.png")
    pct = summary["percent_of_demonstrator"]
    print(f"{summary['method']}: final return {summary['final_return']:.1f} "
          f"({'n/a' if pct is None else f'{pct:.1f}'}% of the demonstrator's {summary['demonstrator_return']:.1f}); "
          f"best {summary['best_return']:.1f}; reward Pearson {summary['reward_pearson']}", flush=True)
