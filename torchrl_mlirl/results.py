"""Aggregating run summaries (``benchmarks/results/*.json``) into ``RESULTS.md`` and per-task bar charts.

Every number in the table comes from the JSON files: per cell (task × dataset × method × demos), mean ± std over
seeds of the L10 score (``torchrl_mlirl.protocol``: the mean of the evaluations after each of a run's final 10
iterations) as % of the demonstrator's return, the headline column; the final evaluation, the best one and the mean
of the last three are secondary columns.

Example:
    >>> from torchrl_mlirl.results import aggregate
    >>> rows = aggregate([{"task": "hopper", "dataset": "medium-expert", "method": "bc", "num_demos": 5, "seed": 0,
    ...                    "final_return": 900.0, "best_return": 1000.0, "demonstrator_return": 3000.0,
    ...                    "percent_of_demonstrator": 30.0, "d4rl_normalized": 28.3}])
    >>> rows[0]["percent_mean"], rows[0]["num_seeds"], rows[0]["l10_percent_mean"]  # no L10: an older run
    (30.0, 1, None)
"""

from __future__ import annotations

import dataclasses
import json
from collections import defaultdict
from pathlib import Path

import numpy as np

from .paper import paper_percent
from .protocol import steps_of

KEY = ("task", "dataset", "method", "num_demos")
SETTING_ASIDE = frozenset({"seed", "eval_every", "model_eval_rollouts"})
"""Config fields that :func:`setting_diff` leaves aside, with ``NOT_RESULT_FIELDS``: the seed (the seeds of one
setting are what a cell averages) and the cadence of the learning curve's evaluations, which trains nothing."""
RECOVERY = (("pearson", "reward_pearson"), ("spearman_expert", "reward_spearman_expert"),
            ("pearson_dataset", "reward_pearson_dataset"), ("spearman_dataset", "reward_spearman_dataset"))
"""Reward recovery (``aggregate`` name, summary field): r_θ against the true reward at a run's final evaluation, on
held-out expert transitions (``reward_pearson``: on dataset transitions for a run without held-out expert ones) and
on dataset transitions."""


def load_summaries(folder: str | Path, recursive: bool = False) -> list[dict]:
    """Every run summary in ``folder`` (files with the summary fields; others, e.g. quickstart.json, skipped), and
    with ``recursive`` in its subfolders too.

    A summary ``<cell>.json`` with a ``<cell>.eval.json`` beside it (``scripts/evaluate_policy.py --out``: the final
    policy re-scored on fresh seeds, usually with more episodes) gets its mean return and episode count as
    ``rescored_return`` and ``rescored_episodes``. A reward-recovery field (``RECOVERY``) a summary lacks is read
    from its final evaluation (the last point of its ``curve``), where it was logged."""
    out = []
    for f in sorted(Path(folder).glob("**/*.json" if recursive else "*.json")):
        d = json.loads(f.read_text())
        d.pop("setting_diff", None)  # computed here from the config (is_current), never read from a file
        if all(k in d for k in (*KEY, "seed", "final_return")):
            final = (d.get("curve") or [{}])[-1]  # older summaries lack a recovery field their final evaluation has
            for _, field in RECOVERY[1:]:
                d.setdefault(field, final.get(field))
            rescored = f.with_suffix(".eval.json")
            if rescored.exists():
                e = json.loads(rescored.read_text())
                d["rescored_return"], d["rescored_episodes"] = e["return_mean"], e["num_episodes"]
            d["source"] = str(f)
            out.append(d)
    return out


def setting_diff(summary: dict) -> list[str] | None:
    """How the run's recorded config differs from the config its cell runs under today: ``run_config`` of its
    method, task, dataset and seed, from the committed per-task config file. ``[]``: a run of the current setting;
    else one ``"field: value there, value now"`` per difference; ``None`` for a summary that records no config.
    Left aside: :data:`SETTING_ASIDE`, ``NOT_RESULT_FIELDS`` and the fields the method does not read
    (``config.UNREAD_FIELDS``: the oracle's r_θ settings, ...); a field the run predates counts as its default.
    A transfer run is compared with its own source (``reward_path``) and reward architecture.

    >>> from torchrl_mlirl.config import run_config
    >>> cfg = run_config("bc", "hopper", "medium-expert", seed=2)
    >>> run = {"task": "hopper", "dataset": "medium-expert", "method": "bc", "seed": 2,
    ...        "config": dataclasses.asdict(cfg)}
    >>> setting_diff(run)
    []
    >>> run["config"]["lr"] = 1.0
    >>> setting_diff(run)  # doctest: +ELLIPSIS
    ['lr: 1.0 there, 0.000... now']
    """
    from .checkpoint import NOT_RESULT_FIELDS, config_diff
    from .config import MODEL_FREE_METHODS, UNREAD_FIELDS, load_config, run_config, upgrade_config

    ran = upgrade_config(summary.get("config"))
    if ran is None:
        return None
    method, task, dataset, seed = summary["method"], summary["task"], summary["dataset"], summary["seed"]
    try:
        if method == "transfer":
            keys = ("reward_path", "reward_hidden", "reward_clamp", "reward_output", "extra")
            now = load_config(task, dataset, {"seed": seed, "method": method, **{k: ran[k] for k in keys if k in ran}})
        else:
            now = run_config(method, task, dataset, seed)
    except ValueError:  # a method or task this checkout cannot configure (e.g. an env not installed): not comparable
        return None
    aside = SETTING_ASIDE | NOT_RESULT_FIELDS | (set() if method in MODEL_FREE_METHODS else UNREAD_FIELDS[method])
    return config_diff(ran, dataclasses.asdict(now), aside, dataclasses.asdict(type(now)()))


def _stat(values: list[float | None]) -> tuple[float | None, float | None]:
    v = [x for x in values if x is not None]
    if not v:
        return None, None
    return float(np.mean(v)), float(np.std(v))


def is_current(summary: dict) -> bool:
    """Whether the run was made under its cell's current setting (:func:`setting_diff` is empty; computed once per
    summary, kept under ``"setting_diff"``)."""
    if "setting_diff" not in summary:
        summary["setting_diff"] = setting_diff(summary)
    return summary["setting_diff"] == []


def aggregate(summaries: list[dict]) -> list[dict]:
    """One row per cell and setting with mean/std over seeds of final/best return, % of demonstrator and D4RL score:
    a cell's runs of its current setting (``current``: :func:`is_current`) form one row, and its runs of each other
    setting (the same differences from the current one) a row each (``setting_fields``: the fields that differ)."""
    cells: dict[tuple, list[dict]] = defaultdict(list)
    for s in summaries:
        is_current(s)
        cells[(*(s[k] for k in KEY), tuple(s["setting_diff"] if s["setting_diff"] is not None else ["?"]))].append(s)
    rows = []
    for key, runs in sorted(cells.items(), key=lambda kv: (tuple(str(x) for x in kv[0][:-1]), len(kv[0][-1]),
                                                           kv[0][-1])):
        row = dict(zip(KEY, key))
        row["current"] = key[-1] == ()
        row["setting_fields"] = [d.split(":")[0] for d in key[-1] if d != "?"]
        row["num_seeds"] = len(runs)
        row["seeds"] = sorted(r["seed"] for r in runs)
        for name, field in (("final", "final_return"), ("best", "best_return"), ("percent", "percent_of_demonstrator"),
                            ("d4rl", "d4rl_normalized"),
                            ("l10_percent", "l10_percent_of_demonstrator"), *RECOVERY):
            row[f"{name}_mean"], row[f"{name}_std"] = _stat([r.get(field) for r in runs])
        for name, field in (("best_percent_mean", "best_return"), ("last3_percent_mean", "last_k_mean"),
                            ("rescored_percent_mean", "rescored_return")):
            row[name], _ = _stat([100 * r[field] / r["demonstrator_return"] for r in runs if r.get(field) is not None])
        row["l10_seeds"] = sorted(r["seed"] for r in runs if r.get("l10_percent_of_demonstrator") is not None)
        row["l10_within_std_percent"], _ = _stat([100 * r["l10_within_std"] / r["demonstrator_return"] for r in runs
                                                  if r.get("l10_within_std") is not None])
        row["rescored_episodes"] = sorted({r["rescored_episodes"] for r in runs if "rescored_episodes" in r})
        row["steps"] = sorted({steps_of(r) for r in runs})
        row["l10_d4rl_mean"], row["l10_d4rl_std"] = _stat([_d4rl(r["task"], r.get("l10_return")) for r in runs])
        row["wall_clock_min"], _ = _stat([r["wall_clock_s"] / 60 for r in runs if r.get("wall_clock_s") is not None])
        # transfer cells: the ML-IRL run(s) whose frozen r_θ labelled the data (the reward file's folder)
        row["reward_from"] = sorted({Path(r["config"]["reward_path"]).parent.name for r in runs
                                     if r.get("config", {}).get("reward_path")})
        # the world-model fits the group's seeds trained in (seed of each fit: model_seed, else the run's seed)
        row["model_fits"] = sorted({s for s in map(_fit_seed, runs) if s is not None})
        # the fits' recorded fingerprints (runs since the trainer records one): more than one per fit seed
        # means that seeds meant to share a fit trained in different ones (e.g. a dataset rebuilt in between)
        prints = {(r.get("world_model") or {}).get("fingerprint") for r in runs}
        row["model_fingerprints"] = sorted(prints - {None})
        rows.append(row)
    return rows


def _fit_seed(summary: dict) -> int | None:
    """The seed of the world-model fit a run trained in (``model_seed``, else the run's seed); ``None`` for a
    method without a world model (its config has no ``num_members``) or a summary without a config."""
    cfg = summary.get("config") or {}
    if "num_members" not in cfg:
        return None
    return cfg["model_seed"] if cfg.get("model_seed") is not None else cfg.get("seed", summary["seed"])


def _fits_cell(r: dict) -> str:
    """``model_fits`` as a table cell: one fit shared by several seeds, one per seed, or '–' (no world model),
    and the recorded fingerprints where they outnumber the fit seeds (seeds meant to share a fit that did not)."""
    fits = r["model_fits"]
    if not fits:
        return "–"
    if len(fits) == 1:
        cell = f"1, shared (model_seed {fits[0]})" if r["num_seeds"] > 1 else f"1 (seed {fits[0]})"
    else:
        cell = f"{len(fits)}, one per seed" if len(fits) == r["num_seeds"] else f"{len(fits)} (seeds {fits})"
    prints = r["model_fingerprints"]
    if len(prints) > len(fits):  # the same fit seeds, different world models: the seeds do not compare
        cell += f"; but {len(prints)} different fits recorded ({', '.join(prints)})"
    return cell


def _d4rl(task: str, value: float | None) -> float | None:
    """The D4RL-normalised score of a return (``None`` for none, or a task without D4RL references)."""
    from .tasks import get_task

    if value is None:
        return None
    try:
        return get_task(task).d4rl_normalized(value)
    except ValueError:  # a task this process cannot derive (its env is not installed): no reference
        return None


def compare_at_step(summaries: list[dict], by: str) -> list[dict]:
    """The runs that differ only in ``by`` (``"num_demos"`` or ``"method"``), all read at the same gradient step.

    Runs are grouped on the other cell fields (task, dataset and method or number of demos); in each group with at
    least two values of ``by``, the step is the smallest final step count of its runs, so that a run with a shorter
    budget is not set against a longer run's end. Per value: each run's evaluation at that step (its last curve
    point at or before it) and the mean of its last three evaluations up to it, % of the run's demonstrator, mean
    over seeds. Rows come grouped, most demos (or methods in name order) first.

    Example:
        >>> def s(demos, curve):  # curve: (step, % of demonstrator) per evaluation
        ...     return {"task": "hopper", "dataset": "medium-expert", "method": "mlirl", "num_demos": demos, "seed": 0,
        ...             "sac_updates": curve[-1][0],
        ...             "curve": [{"sac_updates": k, "percent_of_demonstrator": v} for k, v in curve]}
        >>> rows = compare_at_step([s(5, [(10, 20.0), (20, 90.0), (30, 40.0)]), s(1, [(10, 10.0), (20, 60.0)])],
        ...                        by="num_demos")
        >>> [(r["num_demos"], r["steps"], r["last"], r["last3"]) for r in rows]
        [(5, 20, 90.0, 55.0), (1, 20, 60.0, 35.0)]
    """
    group_keys = [k for k in KEY if k != by]
    groups: dict[tuple, dict] = defaultdict(lambda: defaultdict(list))
    for s in summaries:
        if s.get("curve"):
            groups[tuple(s[k] for k in group_keys)][s[by]].append(s)
    rows = []
    for group, by_value in sorted(groups.items()):
        if len(by_value) < 2:
            continue
        step = min(steps_of(r) for runs in by_value.values() for r in runs)
        for value in sorted(by_value, reverse=by == "num_demos"):
            curves = [[c["percent_of_demonstrator"] for c in r["curve"] if steps_of(c) <= step] for r in by_value[value]]
            if not all(curves):  # a run with no evaluation by that step: nothing to compare
                continue
            rows.append({**dict(zip(group_keys, group)), by: value, "steps": step,
                         "seeds": sorted(r["seed"] for r in by_value[value]),
                         "last": float(np.mean([c[-1] for c in curves])),
                         "last3": float(np.mean([np.mean(c[-3:]) for c in curves]))})
    return rows


def _fmt(m, s, digits=1) -> str:
    return "–" if m is None else f"{m:.{digits}f} ± {s:.{digits}f}"


def _l10_cell(r: dict | None, bold: bool = False, ref: float | None = None) -> str:
    """An ``aggregate`` row's L10 as a table cell: mean ± std (% of the demonstrator), the number of seeds in
    brackets, a reference figure in square brackets; '–' without a run that has an L10 score."""
    if r is None or not r["l10_seeds"]:
        return "–"
    value = _fmt(r["l10_percent_mean"], r["l10_percent_std"])
    return (f"{f'**{value}**' if bold else value} ({len(r['l10_seeds'])})"
            + ("" if ref is None else f" [{ref:.0f}]"))


def _by_cell(rows: list[dict]) -> dict:
    """``aggregate`` rows as ``{(task, dataset, num_demos): {method: row}}``."""
    cells = defaultdict(dict)
    for r in rows:
        cells[(r["task"], r["dataset"], r["num_demos"])][r["method"]] = r
    return cells


PAPER_COLUMNS = (("mlirl", "ML-IRL"), ("clare", "CLARE"), ("oracle", "oracle (true reward)"), ("bc", "BC"),
                 ("iqlearn", "IQ-Learn"), ("valuedice_demos", "ValueDICE (demos)"),
                 ("valuedice", "ValueDICE (demos + data)"))
"""The methods of :func:`paper_table`, in its column order."""
DEMOS_ONLY = frozenset({"bc", "valuedice_demos"})
"""Methods that read the demos and no dataset: a task's demos are the same whatever the dataset, so their runs on
one dataset of a task are, bit for bit, their runs on every other (hopper BC, medium against medium-expert, seeds
0-1: identical curves). :func:`paper_table` fills a cell of theirs that has no runs from the task's dataset with
the most seeds."""


def _same_budget(row: dict | None, dataset: str) -> bool:
    """Whether a :data:`DEMOS_ONLY` ``aggregate`` row ran the budget its method has on ``dataset`` of its task."""
    from .config import run_config

    if row is None:
        return False
    try:
        return row["steps"] == [run_config(row["method"], row["task"], dataset).num_steps]
    except ValueError:  # a task or dataset this checkout cannot configure
        return False


def paper_table(rows: list[dict], num_demos: int) -> list[str]:
    """The paper's layout: one line per (task, dataset) with ``num_demos`` demos; the paper's ML-IRL figure, then
    each method's L10 (mean ± std over seeds, % of the demonstrator; the number of seeds in brackets and the
    paper's figure, where it has one, in square brackets), and ML-IRL's L10 D4RL-normalised, its reward Pearson
    (final evaluation, held-out expert transitions) and wall-clock per run. '–': no run with an L10 score. A
    :data:`DEMOS_ONLY` method's cell without runs shows its runs on another dataset of the task, marked
    ``† <dataset>`` (a footnote says why).

    >>> row = {"task": "hopper", "dataset": "medium-expert", "method": "mlirl", "num_demos": 5, "l10_seeds": [0, 1],
    ...        "l10_percent_mean": 97.0, "l10_percent_std": 2.0, "l10_d4rl_mean": 100.0, "l10_d4rl_std": 3.0,
    ...        "pearson_mean": 0.5, "pearson_std": 0.1, "wall_clock_min": 50.0}
    >>> paper_table([row], 5)[-1]
    '| hopper | medium-expert | 95 | **97.0 ± 2.0** (2) [95] | – | – | – | – | – | – | 100.0 ± 3.0 | 0.50 ± 0.10 | 50 |'
    """
    cells = {(task, dataset): by for (task, dataset, demos), by in _by_cell(rows).items() if demos == num_demos}
    lines = ["| task | dataset | paper ML-IRL % | " + " | ".join(name for _, name in PAPER_COLUMNS)
             + " | ML-IRL D4RL-normalised (L10) | ML-IRL reward Pearson | ML-IRL min per run |",
             "|" + "---|" * (len(PAPER_COLUMNS) + 6)]
    runs = defaultdict(list)  # (task, method) -> the DEMOS_ONLY rows of the task's datasets
    for (task, _), by_method in sorted(cells.items()):
        for method in DEMOS_ONLY & by_method.keys():
            runs[task, method].append(by_method[method])
    shared = {key: max(rows, key=lambda r: len(r["l10_seeds"])) for key, rows in runs.items()}  # the most seeds
    borrowed = False
    for (task, dataset), by_method in sorted(cells.items()):
        paper = paper_percent(task, dataset, "mlirl", num_demos)
        out = [task, dataset, "–" if paper is None else f"{paper:.0f}"]
        for method, _ in PAPER_COLUMNS:
            r, ref = by_method.get(method), paper_percent(task, dataset, method, num_demos)
            if (r is None or not r["l10_seeds"]) and _same_budget(shared.get((task, method)), dataset):
                r, borrowed = shared[task, method], True
                out.append(f"{_l10_cell(r, ref=ref)} † {r['dataset']}")
            else:
                out.append(_l10_cell(r, bold=method == "mlirl", ref=ref))
        m = by_method.get("mlirl")
        out += ["–", "–", "–"] if m is None else [
            _fmt(m["l10_d4rl_mean"], m["l10_d4rl_std"]), _fmt(m["pearson_mean"], m["pearson_std"], 2),
            "–" if m.get("wall_clock_min") is None else f"{m['wall_clock_min']:.0f}"]
        lines.append("| " + " | ".join(out) + " |")
    if borrowed:
        lines += ["", ("† BC and ValueDICE (demos) read the demos and no dataset, and a task's demos are the same "
                       "for every dataset: a cell without its own runs shows the task's runs on the dataset named "
                       "(the same computation, not a second measurement).")]
    return lines


def transfer_table(rows: list[dict]) -> list[str]:
    """The reward-transfer table (the paper's Fig. 4): per transfer cell, its L10 next to ML-IRL's and the oracle's
    on the same data (task, dataset, demos), % of the demonstrator, mean ± std over seeds (seeds), and the ML-IRL
    runs whose frozen r_θ labelled the data. No transfer cell: no lines.

    >>> def row(method, l10, **kw):
    ...     return {"task": "hopper", "dataset": "medium-replay", "method": method, "num_demos": 5, "l10_seeds": [0],
    ...             "l10_percent_mean": l10, "l10_percent_std": 0.0, "reward_from": [], **kw}
    >>> transfer_table([row("transfer", 90.0, reward_from=["hopper-medium-expert-mlirl-d5-s0"]),
    ...                 row("oracle", 80.0)])[-1]
    '| hopper | medium-replay | 5 | **90.0 ± 0.0** (1) | – | 80.0 ± 0.0 (1) | `hopper-medium-expert-mlirl-d5-s0` |'
    """
    sub = [(key, by) for key, by in sorted(_by_cell(rows).items()) if "transfer" in by]
    if not sub:
        return []
    lines = ["", "## Reward transfer", "",
             "The paper's Fig. 4: the same model-based SAC with the penalty on the row's dataset, its reward the frozen "
             "r_θ of ML-IRL runs on another dataset (the true reward is not used), next to ML-IRL learning its reward "
             "on this dataset and the oracle (true reward). L10 % of the demonstrator, mean ± std over seeds (seeds).",
             "", "| task | dataset | demos | transfer | ML-IRL | oracle (true reward) | r_θ from |", "|" + "---|" * 7]
    for (task, dataset, demos), by in sub:
        t = by["transfer"]
        lines.append(f"| {task} | {dataset} | {demos} | {_l10_cell(t, bold=True)} | {_l10_cell(by.get('mlirl'))} | "
                     f"{_l10_cell(by.get('oracle'))} | {', '.join(f'`{x}`' for x in t['reward_from']) or '–'} |")
    return lines


def recovery_table(rows: list[dict]) -> list[str]:
    """Reward recovery per cell of a method that learns or reuses r_θ: Pearson and Spearman of r_θ against the true
    reward at the final evaluation, on held-out expert transitions and on dataset transitions, mean ± std over
    seeds (the seeds that have each). Cells with none of the four: left out; no such cell: no lines.

    >>> row = {"task": "hopper", "dataset": "medium", "method": "mlirl", "num_demos": 5, "seeds": [0, 1],
    ...        "pearson_mean": 0.5, "pearson_std": 0.1, "spearman_expert_mean": 0.4,
    ...        "spearman_expert_std": 0.0, "pearson_dataset_mean": None, "pearson_dataset_std": None,
    ...        "spearman_dataset_mean": 0.3, "spearman_dataset_std": 0.2}
    >>> recovery_table([row])[-1]
    '| hopper | medium | mlirl | 5 | 0, 1 | 0.50 ± 0.10 | 0.40 ± 0.00 | – | 0.30 ± 0.20 |'
    """
    sub = [r for r in rows if any(r.get(f"{name}_mean") is not None for name, _ in RECOVERY)]
    if not sub:
        return []
    lines = ["", "## Reward recovery", "",
             "r_θ against the true reward at each run's final evaluation (never used in training), mean ± std over "
             "seeds: on held-out expert transitions (the demonstrator's, not the demos) and on dataset transitions.",
             "", "| task | dataset | method | demos | seeds | Pearson (expert) | Spearman (expert) | Pearson (dataset) | "
             "Spearman (dataset) |", "|" + "---|" * 9]
    for r in sub:
        stats = " | ".join(_fmt(r[f"{name}_mean"], r[f"{name}_std"], 2) for name, _ in RECOVERY)
        lines.append(f"| {r['task']} | {r['dataset']} | {r['method']} | {r['num_demos']} | "
                     f"{', '.join(map(str, r['seeds']))} | {stats} |")
    return lines


def results_markdown(rows: list[dict], command: str, budget_rows: list[dict] = (),
                     demo_rows: list[dict] = ()) -> str:
    """The table of ``aggregate`` rows, then the ``compare_at_step`` rows by method and by demos."""
    lines = ["# Results", "", "Generated from the run summaries (`*.json`) by", "", f"    {command}", "",
             "**L10** (the headline): mean ± std over seeds of each run's L10 score, the mean of the evaluations "
             "after each of its final 10 iterations (10 deterministic real-env episodes each; "
             "`torchrl_mlirl/protocol.py`), with the seeds that have one; '–' for runs made before this protocol "
             "(evaluated every 10 iterations). 'within-run std': the std of those 10 evaluations, mean over seeds: "
             "how much a run swings between iterations. Secondary columns: the **last** evaluation (mean ± std over "
             "seeds), the best evaluation and the mean of the last three. % is of the demonstrator's return (the "
             "mean return of the run's "
             "own demos); D4RL-normalised uses D4RL's random/expert references. '% (final policy, re-scored)': "
             "the last checkpoint's policy scored again on fresh seeds (`scripts/evaluate_policy.py`; episodes in "
             "brackets), where that was done. 'gradient steps': SAC updates (ML-IRL, CLARE, oracle, transfer) or "
             "the baseline's gradient steps, per run. 'paper': the published figure, % of the paper's expert "
             "(`torchrl_mlirl/paper.py`). 'world-model fits': the world models a group's seeds trained in; "
             "'shared' where the seeds share one fit per dataset (`model_seed`, as the reference code does: the "
             "seeds then differ in demos, policy, reward and rollouts, not in the world model).", "",
             "**Current setting**: a run counts for its cell in the tables below (all but 'Every run group') only if "
             "it ran the setting the cell runs under today: its recorded config equals `run_config` of its method on "
             "the committed per-task config (`torchrl_mlirl/configs/<task>-<dataset>.json`), seed, evaluation "
             "cadence, threads and compilation aside (`results.setting_diff`). Runs of a cell's earlier settings "
             "stay in 'Every run group', with the fields in which they differ.", ""]
    current = [r for r in rows if r.get("current", True)]
    for demos in sorted({r["num_demos"] for r in current}, reverse=True):
        lines += [f"## The paper's table, {demos} demo{'s' if demos > 1 else ''}", "",
                  "L10 % of the demonstrator, mean ± std over seeds (seeds), [the paper's figure, % of its expert]. "
                  "The paper's ValueDICE and BC learn from the demos alone.", "",
                  *paper_table(current, demos), ""]
    lines += ["## Every run group", "",
             "| task | dataset | method | demos | setting | seeds | gradient steps | **L10 % of demonstrator** (seeds) | "
             "paper % | within-run std % | final return | % (last) | % (last 3) | % (best) | % (final policy, re-scored) | "
             "D4RL-normalised | reward Pearson | world-model fits |",
             "|" + "---|" * 18]
    if not rows:
        lines.append("| (no run summaries yet) |" + " |" * 17)
    for r in rows:
        best, last3, rescored = ("–" if r[k] is None else f"{r[k]:.1f}"
                                 for k in ("best_percent_mean", "last3_percent_mean", "rescored_percent_mean"))
        if r["rescored_episodes"]:
            rescored += f" ({'/'.join(map(str, r['rescored_episodes']))} ep.)"
        within = "–" if r["l10_within_std_percent"] is None else f"{r['l10_within_std_percent']:.1f}"
        paper = paper_percent(r["task"], r["dataset"], r["method"], r["num_demos"])
        setting = ("current" if r.get("current", True) else
                   ("earlier: " + ", ".join(r["setting_fields"]) if r["setting_fields"]
                    else "unknown (no config recorded, or one this checkout cannot rebuild)"))
        lines.append(f"| {r['task']} | {r['dataset']} | {r['method']} | {r['num_demos']} | {setting} | {r['num_seeds']} "
                     f"({', '.join(map(str, r['seeds']))}) | {'/'.join(f'{k:,}' for k in r['steps'])} | "
                     f"{_fmt(r['l10_percent_mean'], r['l10_percent_std'])}"
                     f"{' (' + ', '.join(map(str, r['l10_seeds'])) + ')' if r['l10_seeds'] else ''} | "
                     f"{'–' if paper is None else f'{paper:.0f}'} | {within} | "
                     f"{_fmt(r['final_mean'], r['final_std'])} | "
                     f"{_fmt(r['percent_mean'], r['percent_std'])} | {last3} | {best} | {rescored} | "
                     f"{_fmt(r['d4rl_mean'], r['d4rl_std'])} | {_fmt(r['pearson_mean'], r['pearson_std'], 2)} | "
                     f"{_fits_cell(r)} |")
    lines += transfer_table(current) + recovery_table(current)
    label = {"method": "method", "num_demos": "demos"}
    for title, lead, rows_at, by, note in (
            ("Equal gradient steps", "Per task, dataset and number of demos, every method's runs", budget_rows,
             "method", ""),
            ("Fewer demos", "Per task, dataset and method, the runs with different numbers of demos", demo_rows,
             "num_demos", (" The paper's point: with few demos, ML-IRL stays well above BC (a method near 0% with "
                           "the most demos has little to lose: compare the levels, not only the drops)."))):
        if not rows_at:
            continue
        group = "num_demos" if by == "method" else "method"
        lines += ["", f"## {title}", "",
                  (f"{lead} read at the same gradient step (the smallest final step count among them), from the "
                   "runs' learning curves: the evaluation at that step and the mean of the last three evaluations up "
                   f"to it, % of each run's demonstrator, mean over seeds.{note}"), "",
                  f"| task | dataset | {label[group]} | at step | {label[by]} | seeds | % (last) | % (last 3) |",
                  "|" + "---|" * 8]
        lines += [f"| {r['task']} | {r['dataset']} | {r[group]} | {r['steps']:,} | {r[by]} | "
                  f"{', '.join(map(str, r['seeds']))} | {r['last']:.1f} | {r['last3']:.1f} |" for r in rows_at]
    return "\n".join(lines) + "\n"


def bar_charts(rows: list[dict], folder: str | Path) -> list[Path]:
    """One PNG per task: L10 % of the demonstrator per (dataset, method, demos), mean with error bars (std) over
    the seeds that have it; a cell of older runs only (no L10) shows its last evaluation instead, hatched."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    for task in sorted({r["task"] for r in rows}):
        sub = [r for r in rows if r["task"] == task
               and (r["l10_percent_mean"] is not None or r["percent_mean"] is not None)]
        if not sub:
            continue
        fig, ax = plt.subplots(figsize=(max(4, 1.1 * len(sub)), 3.6))
        labels = [f"{r['dataset']}\n{r['method']} ({r['num_demos']}d)" for r in sub]
        l10 = [r["l10_percent_mean"] is not None for r in sub]
        for scored, hatch, name in ((True, None, "L10 (seeds with it)"), (False, "//", "last evaluation (no L10)")):
            idx = [i for i, s in enumerate(l10) if s == scored]
            if idx:
                key = "l10_percent" if scored else "percent"
                ax.bar(idx, [sub[i][f"{key}_mean"] for i in idx], yerr=[sub[i][f"{key}_std"] for i in idx],
                       capsize=3, color="C0", alpha=1.0 if scored else 0.45, hatch=hatch, label=name)
        ax.axhline(100, color="k", ls="--", lw=1)
        ax.set_xticks(range(len(sub)), labels, fontsize=7)
        ax.set_ylabel("% of demonstrator")
        ax.legend(fontsize=7)
        ax.set_title(task)
        fig.tight_layout()
        p = Path(folder) / f"bars_{task}.png"
        fig.savefig(p, dpi=110)
        plt.close(fig)
        paths.append(p)
    return paths


# where the table of ``benchmarks/results`` also looks for runs of a current setting (the stability ablations')
DEFAULT_ALSO = ("benchmarks/stability/results",)
EARLIER = "earlier"
"""The subfolder of a results folder that holds the runs of settings since replaced, one folder per change."""


def _run_files(summary: Path) -> list[Path]:
    """A run's files beside its summary ``<cell>.json``: itself, its curve ``<cell>.png`` and its re-scoring
    ``<cell>.eval.json``, those that exist."""
    return [f for f in (summary, summary.with_suffix(".png"), summary.with_suffix(".eval.json")) if f.exists()]


def retire(results: str | Path, name: str, also: tuple[str | Path, ...] = (), fields: tuple[str, ...] = (),
           dry_run: bool = False) -> list[tuple[Path, Path, str]]:
    """File away the runs a change of setting retired, into ``<results>/earlier/<name>/``: every run at the top of
    ``results`` whose setting is not its cell's current one any more (:func:`is_current`; a run that records no
    config, or that this checkout cannot configure, stays) is **moved** there, so that ``scripts/benchmark.py``
    runs its cell again instead of refusing it; from the ``also`` folders (the stability ablations'), every run
    whose setting differs from its cell's current one in some of ``fields`` and nothing else (the fields the change
    adopted, e.g. ``num_iters``: the rows that were the cell's headline just before) is **copied** there, so that
    ``RESULTS.md`` keeps listing them as an earlier setting while their ablation rows stay whole. A run's curve
    (``.png``) and re-scoring (``.eval.json``) go with it. Nothing is overwritten: a file already there with other
    bytes raises before anything moves. Returns ``(from, to, "moved" | "copied")`` per file (with ``dry_run``: what
    it would do, doing nothing).

    >>> import tempfile
    >>> from torchrl_mlirl.config import run_config
    >>> res = Path(tempfile.mkdtemp())
    >>> cfg = dataclasses.asdict(run_config("bc", "hopper", "medium-expert", seed=0))
    >>> run = {"task": "hopper", "dataset": "medium-expert", "method": "bc", "num_demos": 5, "seed": 0,
    ...        "final_return": 1.0}
    >>> _ = (res / "now.json").write_text(json.dumps({**run, "config": cfg}))
    >>> _ = (res / "old.json").write_text(json.dumps({**run, "seed": 1, "config": {**cfg, "seed": 1, "lr": 1.0}}))
    >>> [(a.name, str(b.relative_to(res)), how) for a, b, how in retire(res, "lr_1")]
    [('old.json', 'earlier/lr_1/old.json', 'moved')]
    """
    import shutil

    dest = Path(results) / EARLIER / name
    plan = []
    for s in load_summaries(results):
        if is_current(s) or s["setting_diff"] is None:
            continue
        plan += [(f, dest / f.name, "moved") for f in _run_files(Path(s["source"]))]
    if fields:
        for s in (s for folder in also for s in load_summaries(folder, recursive=True)):
            if not is_current(s) and s["setting_diff"] and {d.split(":")[0] for d in s["setting_diff"]} <= set(fields):
                plan += [(f, dest / f.name, "copied") for f in _run_files(Path(s["source"]))]
    source: dict[Path, Path] = {}
    clash = [f"{b} (from {a})" for a, b, _ in plan if source.setdefault(b, a) != a  # two runs, one name
             or (b.exists() and b.read_bytes() != a.read_bytes())]
    if clash:
        raise FileExistsError(f"{dest} already holds other files of these names, nothing moved: " + ", ".join(clash))
    if not dry_run:
        dest.mkdir(parents=True, exist_ok=True)
        for a, b, how in plan:
            if how == "moved":
                shutil.move(a, b)
            else:
                shutil.copy2(a, b)
    return plan


def write_results(results: str | Path, out: str | Path, command: str,
                  also: tuple[str | Path, ...] = ()) -> tuple[list[dict], list[Path]]:
    """From the summaries in ``results`` and its subfolders (e.g. ``earlier/``, the runs of settings since
    replaced): the table at ``out`` (``RESULTS.md``; ``command`` is the one it names to regenerate it), and in
    ``plots/`` beside it the per-task bar charts and, per task × dataset × demos, learning curves with a band over
    seeds (one line per method), both of current-setting runs only; a ``bars_*``/``curves_*`` chart there that
    no current run draws any more is deleted. The folders in ``also`` (searched the same way,
    e.g. the stability ablations' results) add their runs of a current setting (:func:`is_current`): a run counts
    wherever it was made, once per cell, setting and seed. Returns the table's rows and the charts' paths."""
    from .checkpoint import atomic_write_text
    from .plotting import plot_seed_bands

    summaries, counted = [], set()
    others = [s for folder in also for s in load_summaries(folder, recursive=True)]
    for s in [*load_summaries(results, recursive=True), *(s for s in others if is_current(s))]:
        is_current(s)
        run = (*(s[k] for k in KEY), s["seed"], str(s["setting_diff"]))
        if run in counted:  # one seed of one setting found twice (a copy in another folder): counted once
            continue
        counted.add(run)
        summaries.append(s)
    rows = aggregate(summaries)
    current = [s for s in summaries if is_current(s)]
    md = results_markdown(rows, command, compare_at_step(current, by="method"),
                          compare_at_step(current, by="num_demos"))
    atomic_write_text(md, out)
    plots = Path(out).parent / "plots"
    plots.mkdir(parents=True, exist_ok=True)
    charts = bar_charts([r for r in rows if r["current"]], plots)
    cells: dict[tuple, dict[str, list[dict]]] = defaultdict(lambda: defaultdict(list))
    for s in current:
        cells[(s["task"], s["dataset"], s["num_demos"])][s["method"]].append(s)
    for (task, dataset, demos), by_method in sorted(cells.items()):
        path = plots / f"curves_{task}-{dataset}-d{demos}.png"
        plot_seed_bands(dict(sorted(by_method.items())), path, f"{task} {dataset}, {demos} demos: mean ± std over "
                        "seeds", window=10)
        charts.append(path)
    for stale in {*plots.glob("bars_*.png"), *plots.glob("curves_*.png")} - set(charts):
        stale.unlink()  # a chart of a task or cell that has no current-setting run any more
    return rows, charts
