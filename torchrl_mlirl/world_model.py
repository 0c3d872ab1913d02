"""A run's world model: its cache file, and the fit that makes it (once per dataset and fit settings).

The ensemble a run trains in is keyed by what changes its weights: the dataset, the architecture (members, elites,
hidden widths, a reward head for the oracle), the fit settings (holdout, epochs, patience, bf16) and the fit's
seed (``MLIRLConfig.model_seed``, else the run's ``seed``). Seeds that share one ``model_seed`` share one fit, as
the reference code does. The file lies next to a local dataset (``<dataset>/../world_models/``), else in the data
cache; the fit's per-epoch checkpoint (``*.fit.pt``) beside it makes a killed fit resume, and a fit with a higher
``model_max_epochs`` continues it (a lower cap fits beside it: ``resumable_fit_path``).

Example:
    >>> from torchrl_mlirl.config import MLIRLConfig
    >>> from torchrl_mlirl.world_model import world_model_files
    >>> path, fit_path = world_model_files("d4rl:hopper-medium-expert-v2", MLIRLConfig(model_seed=0), "/data")
    >>> path.parent.as_posix(), path.name.startswith("hopper-medium-expert-E7-"), fit_path.suffixes
    ('/data/world_models', True, ['.fit', '.pt'])
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

from tensordict import TensorDict

from .checkpoint import file_lock, safe_load, seed_everything
from .config import MLIRLConfig
from .device import resolve_device
from .modules import FitConfig, GaussianEnsemble
from .tasks import get_task


def model_seed(cfg: MLIRLConfig) -> int:
    """The seed of the world-model fit: ``model_seed``, or the run's ``seed`` when it is not set."""
    return cfg.seed if cfg.model_seed is None else cfg.model_seed


def world_model_files(dataset_source: str, cfg: MLIRLConfig, cache_root: str | Path | None = None
                      ) -> tuple[Path, Path]:
    """``(world-model file, fit checkpoint)`` of a run on ``dataset_source`` (a local folder, ``d4rl:<id>`` or
    ``minari:<id>``): under ``cache_root/world_models/``; ``cache_root`` defaults to the dataset folder's parent
    for a local dataset, else the data cache. The fit checkpoint is keyed without the stopping rule
    (``model_max_epochs``, ``model_patience``), which does not change the fit's trajectory: a fit started with one
    cap can be stopped earlier or continued later by rerunning with another, without refitting."""
    if cache_root is None:
        from .data import default_cache_dir

        cache_root = Path(dataset_source).parent if Path(dataset_source).exists() else default_cache_dir()
    return (_cache_file(dataset_source, cfg, Path(cache_root), stopping=True, suffix=".pt"),
            _cache_file(dataset_source, cfg, Path(cache_root), stopping=False, suffix=".fit.pt"))


def _cache_file(dataset_source: str, cfg: MLIRLConfig, cache_root: Path, stopping: bool, suffix: str) -> Path:
    reward_head = cfg.method == "oracle"
    key = {"dataset": dataset_source, "members": cfg.num_members, "elites": cfg.num_elites,
           **({"reward_head": True} if reward_head else {}),
           "hidden": list(cfg.model_hidden), "holdout": cfg.model_holdout_fraction,
           "max_holdout": cfg.model_max_holdout, "seed": model_seed(cfg), **({"bf16": True} if cfg.model_bf16 else {})}
    if stopping:
        key.update(epochs=cfg.model_max_epochs, patience=cfg.model_patience)
    digest = hashlib.sha1(json.dumps(key, sort_keys=True).encode()).hexdigest()[:10]
    tag = "-rew" if reward_head else ""
    return cache_root / "world_models" / f"{cfg.task}-{cfg.dataset_type}-E{cfg.num_members}{tag}-{digest}{suffix}"


def get_world_model(transitions: TensorDict, cfg: MLIRLConfig, path: str | Path, fit_path: str | Path | None = None
                    ) -> GaussianEnsemble:
    """The ensemble saved at ``path``, or a fit of one on ``transitions`` saved there (resuming from ``fit_path``
    if a killed fit left it). Processes started side by side with one ``path`` (seeds sharing ``model_seed``) fit
    it once: the others wait on the file lock, then read the file. The initial weights depend on
    ``model_seed(cfg)`` alone, not on what ran before; the oracle's ensemble (``method="oracle"``) also
    predicts the reward. The fit runs on ``cfg.device`` and the model is returned there (the file is read on any
    device; the cache key leaves the device out: a GPU fit differs from a CPU one by rounding only)."""
    path = Path(path)
    with file_lock(path.with_suffix(".lock")):
        if path.exists():
            print(f"world model: reusing {path}", flush=True)
            wm = GaussianEnsemble.load(path).to(resolve_device(cfg.device))
            wm.fit_record = _fit_record(safe_load(path)["extra"].get("report"), path)
            return wm
        spec = get_task(cfg.task)
        seed_everything(model_seed(cfg))
        wm = GaussianEnsemble(spec.obs_dim, spec.act_dim, cfg.num_members, cfg.num_elites, cfg.model_hidden,
                              predict_reward=cfg.method == "oracle").to(resolve_device(cfg.device))
        fit_path = resumable_fit_path(fit_path, cfg.model_max_epochs)
        fit = FitConfig(holdout_fraction=cfg.model_holdout_fraction, max_holdout=cfg.model_max_holdout,
                        max_epochs=cfg.model_max_epochs, patience=cfg.model_patience, seed=model_seed(cfg),
                        bf16=cfg.model_bf16, checkpoint_path=None if fit_path is None else str(fit_path))
        report = wm.fit(transitions, fit)
        saved = json.dumps({"holdout_mse": report.holdout_mse, "elites": report.elites, "epochs": report.epochs,
                            "target_variance": report.target_variance, "wall_clock_s": report.wall_clock_s})
        wm.save(path, report=saved)
        wm.fit_record = _fit_record(saved, path)
        print(f"world model: {report.epochs} epochs, holdout MSE {min(report.holdout_mse):.4g} "
              f"(target variance {report.target_variance:.4g}), saved to {path}", flush=True)
        return wm


def resumable_fit_path(fit_path: str | Path | None, max_epochs: int) -> Path | None:
    """The fit checkpoint a fit capped at ``max_epochs`` resumes from and writes: ``fit_path``, unless a longer fit
    of the same model has already run past that cap there (its weights are not those of a ``max_epochs``-epoch
    fit), then a sibling keyed by the cap (``…-max<epochs>.fit.pt``), so that the longer fit's checkpoint stays.

    Example:
        >>> import tempfile, torch
        >>> d = Path(tempfile.mkdtemp())
        >>> torch.save({"epoch": 150}, d / "wm.fit.pt")
        >>> resumable_fit_path(d / "wm.fit.pt", 150).name, resumable_fit_path(d / "wm.fit.pt", 40).name
        ('wm.fit.pt', 'wm-max40.fit.pt')
    """
    if fit_path is None:
        return None
    fit_path = Path(fit_path)
    if not fit_path.exists() or safe_load(fit_path)["epoch"] <= max_epochs:
        return fit_path
    return fit_path.with_name(fit_path.name.removesuffix(".fit.pt") + f"-max{max_epochs}.fit.pt")


def _fit_record(report: str | None, path: Path) -> dict:
    """What a run's summary records of its world model's fit (``summary["world_model"]``): the cache file's name,
    and, from the fit report saved in it, the epochs, the best holdout MSE (mean over the elites and the best
    member) and the target variance it compares with."""
    out: dict = {"file": path.name}
    if report:
        rep = json.loads(report)
        mse = [rep["holdout_mse"][i] for i in rep["elites"]]
        out.update(epochs=rep["epochs"], holdout_mse_elites=sum(mse) / len(mse), holdout_mse_best=min(mse),
                   target_variance=rep["target_variance"])
    return out
