"""Learning-curve plots (matplotlib, headless).

Example:
    >>> import tempfile, os
    >>> from torchrl_mlirl.plotting import plot_curve
    >>> s = {"task": "hopper", "dataset": "medium-expert", "method": "mlirl", "demonstrator_return": 3000.0,
    ...      "curve": [{"sac_updates": 0, "return_mean": 10.0, "return_std": 1.0},
    ...                {"sac_updates": 1000, "return_mean": 900.0, "return_std": 50.0}]}
    >>> p = os.path.join(tempfile.mkdtemp(), "c.png"); plot_curve(s, p); os.path.exists(p)
    True
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from .protocol import steps_of


def plot_curve(summary: dict, path: str | Path, title: str | None = None) -> None:
    """Real-env return (mean ± std over evaluation episodes) against SAC updates, with the demonstrator's
    return as a dashed line, and the reward correlation on a second axis where recorded."""
    curve = summary.get("curve") or []
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    if curve:
        x = [c["sac_updates"] for c in curve]
        y = [c["return_mean"] for c in curve]
        s = [c.get("return_std", 0.0) for c in curve]
        ax.plot(x, y, marker="o", label=f"{summary.get('method', 'policy')} (deterministic eval)")
        ax.fill_between(x, [a - b for a, b in zip(y, s)], [a + b for a, b in zip(y, s)], alpha=0.2)
        corr = [c.get("reward_pearson_expert") for c in curve]
        if any(v is not None for v in corr):
            ax2 = ax.twinx()
            ax2.plot(x, [float("nan") if v is None else v for v in corr], color="tab:green", ls=":", label="reward Pearson (expert)")
            ax2.set_ylim(-1, 1)
            ax2.set_ylabel("Pearson r_θ vs true reward")
            ax2.legend(loc="lower right", fontsize=8)
    demo = summary.get("demonstrator_return")
    if demo is not None:
        ax.axhline(demo, color="k", ls="--", label=f"demonstrator ({demo:.0f})")
    ax.set_xlabel("SAC updates")
    ax.set_ylabel("return (real env)")
    n = summary.get("num_demos")
    ax.set_title(title or f"{summary.get('task')} {summary.get('dataset')} — {summary.get('method')} "
                          f"(seed {summary.get('seed')}, {n} demo{'' if n == 1 else 's'})", fontsize=10)
    ax.legend(loc="upper left", fontsize=8)
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_seed_bands(groups: dict[str, list[dict]], path: str | Path, title: str, window: int | None = None) -> None:
    """Learning curves with a band over seeds: per label of ``groups`` (e.g. a method, or an ablation row), the
    mean ± std over its runs' summaries of the % of the demonstrator at each evaluated step; a run contributes at
    the steps it evaluated. ``window``: shade the L10 window (the last ``window`` iterations of 1000 steps), where
    every label's runs end at the same step (the same budget).

    Example:
        >>> import tempfile, os
        >>> run = lambda s: {"curve": [{"sac_updates": k * 1000, "percent_of_demonstrator": k * s} for k in (1, 2)]}
        >>> p = os.path.join(tempfile.mkdtemp(), "b.png")
        >>> plot_seed_bands({"mlirl": [run(10), run(20)]}, p, "hopper"); os.path.exists(p)
        True
    """
    import numpy as np

    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    ends = set()
    for label, runs in groups.items():
        at: dict[int, list[float]] = {}
        for r in runs:
            for c in r.get("curve") or []:
                step = steps_of(c)
                if c.get("percent_of_demonstrator") is not None:
                    at.setdefault(step, []).append(c["percent_of_demonstrator"])
        if not at:
            continue
        x = sorted(at)
        m = np.array([np.mean(at[k]) for k in x])
        s = np.array([np.std(at[k]) for k in x])
        ax.plot(x, m, marker=".", label=f"{label} ({len(runs)} seed{'' if len(runs) == 1 else 's'})")
        ax.fill_between(x, m - s, m + s, alpha=0.2)
        ends.add(x[-1])
    if window and len(ends) == 1:
        (last,) = ends
        ax.axvspan(last - (window - 1) * 1000, last, color="0.9", zorder=0, label=f"L{window} window")
    ax.axhline(100, color="k", ls="--", lw=1, label="demonstrator")
    ax.set_xlabel("gradient steps (SAC updates for the model-based methods)")
    ax.set_ylabel("% of demonstrator (real env)")
    ax.set_title(title, fontsize=10)
    ax.legend(loc="best", fontsize=7)
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
