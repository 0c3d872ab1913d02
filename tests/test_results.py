import json
import sys
from pathlib import Path

import pytest

from torchrl_mlirl.results import aggregate, load_summaries, results_markdown

ROOT = Path(__file__).resolve().parents[1]


def run(task, method, seed, final, best, demos=5):
    return {"task": task, "dataset": "medium-expert", "method": method, "num_demos": demos, "seed": seed,
            "final_return": final, "best_return": best, "demonstrator_return": 1000.0,
            "percent_of_demonstrator": final / 10, "d4rl_normalized": final / 11, "reward_pearson": None,
            "last_k_mean": final - 100,
            **({"sac_updates": 0, "gradient_steps": 3000} if method == "bc" else {"sac_updates": 100_000})}


def test_aggregate_means_over_seeds():
    rows = aggregate([run("hopper", "mlirl", 0, 800, 900), run("hopper", "mlirl", 1, 600, 950),
                      run("hopper", "bc", 0, 300, 400, demos=1)])
    by = {(r["method"], r["num_demos"]): r for r in rows}
    m = by[("mlirl", 5)]
    assert m["num_seeds"] == 2 and m["seeds"] == [0, 1]
    assert m["final_mean"] == pytest.approx(700) and m["final_std"] == pytest.approx(100)
    assert m["percent_mean"] == pytest.approx(70) and m["best_percent_mean"] == pytest.approx(92.5)
    assert m["last3_percent_mean"] == pytest.approx(60)
    assert by[("bc", 1)]["pearson_mean"] is None
    assert m["reward_from"] == []
    transfer = {**run("hopper", "transfer", 0, 900, 950), "dataset": "medium",
                "config": {"reward_path": "/runs/hopper-medium-expert-mlirl-d5-s0/checkpoint.pt"}}
    (row,) = aggregate([transfer])
    assert row["reward_from"] == ["hopper-medium-expert-mlirl-d5-s0"]
    assert "r_θ of `hopper-medium-expert-mlirl-d5-s0`" in results_markdown([row], "cmd")


def test_script_writes_table_and_charts(tmp_path):
    sys.path.insert(0, str(ROOT / "scripts"))
    import aggregate_results

    res = tmp_path / "results"
    res.mkdir()
    for i, r in enumerate([run("hopper", "mlirl", 0, 800, 900), run("walker2d", "bc", 0, 300, 400)]):
        (res / f"r{i}.json").write_text(json.dumps(r))
    (res / "quickstart.json").write_text(json.dumps({"task": "InvertedPendulum-v5"}))  # not a run summary
    (res / "r0.eval.json").write_text(json.dumps({"task": "hopper", "return_mean": 650.0, "num_episodes": 20}))
    assert len(load_summaries(res)) == 2
    assert aggregate_results.main(["--results", str(res), "--out", str(tmp_path / "RESULTS.md")]) == 0
    md = (tmp_path / "RESULTS.md").read_text()
    assert "| hopper | medium-expert | mlirl | 5 | 1 (0) | 100,000 | 800.0 ± 0.0 | 80.0 ± 0.0 | 70.0 | 90.0 | 65.0 (20 ep.) |" in md
    assert "| walker2d | medium-expert | bc | 5 | 1 (0) | 3,000 | 300.0 ± 0.0 | 30.0 ± 0.0 | 20.0 | 40.0 | – |" in md
    assert (tmp_path / "bars_hopper.png").exists() and (tmp_path / "bars_walker2d.png").exists()
