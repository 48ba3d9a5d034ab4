"""benchmarks/robustness.py report: success per perception level and per kind of error, with Wilson intervals."""

import argparse
import json

import imageio.v2 as imageio
import pandas as pd
import pytest

from tests.bench import benchmark_script


def _rows(noise: str, successes: int, n: int = 10, picked: int | None = None) -> list[dict]:
    """`n` episodes: the first `successes` succeed, the first `picked` (default: those) complete the pick."""
    cfg = {"policy": {"checkpoint_step": 12000, "agent_config": {
        "encoder": {"appearance": "frozen"}, "obs": {"graph_kwargs": [["drop", []], ["memory", True]]}}}}
    picked = successes if picked is None else picked
    return [{"task": "PineappleBowl", "scenario": "default", "method": "scene_graph", "train_seed": 0,
             "seed": 100000 + i, "success": i < successes, "perception_noise": noise,
             "subtask_names": ["pick", "place"], "subtasks_completed": 2 if i < successes else int(i < picked),
             "perception_detector": "ground_truth", "config": cfg, "git_commit": "0" * 40, "machine": "test"}
            for i in range(n)]


def test_the_report_gives_each_level_and_each_kind_its_interval(tmp_path, capsys):
    rb = benchmark_script("robustness")
    log = tmp_path / "results.jsonl"
    rows = _rows("oracle", 8, picked=10) + _rows("mild", 3) + _rows("mild:miss", 7) + _rows("mild:swap", 2, picked=4)
    log.write_text("".join(json.dumps(r) + "\n" for r in rows))
    out = tmp_path / "out"
    assert rb.report(argparse.Namespace(results=str(log), out=str(out))) == 0
    table = pd.read_csv(out / "robustness.csv")
    assert list(table["noise"]) == ["oracle", "mild", "mild:miss", "mild:swap"]  # the ladder first, then the kinds
    got = table.set_index("noise")
    assert got.loc["mild:miss", "successes"] == 7 and got.loc["mild:miss", "episodes"] == 10
    # Wilson 95 % of 7/10 by hand: centre (0.7 + 1.96**2/20) / (1 + 1.96**2/10), half-width 1.96 sqrt(0.021 +
    # 1.96**2/400) / (1 + 1.96**2/10)
    assert (got.loc["mild:miss", "ci_low"], got.loc["mild:miss", "ci_high"]) == pytest.approx((0.3968, 0.8922),
                                                                                            abs=1e-3)
    readme = (out / "README.md").read_text()
    assert "![success with one kind of a level's errors at a time](robustness_kinds.png)" in readme
    assert "| PineappleBowl (default) | `scene_graph` | frozen | oracle | mild:swap | 10 | 20 % [" in readme
    assert got.loc["mild:swap", "reached_first"] == 0.4 and got.loc["mild:swap", "success_given_first"] == 0.5
    assert got.loc["oracle", "reached_first"] == 1.0 and got.loc["oracle", "success_given_first"] == 0.8
    assert "| pick: 40 % | 50 % | 12000 |" in readme
    png = imageio.imread(out / "robustness_kinds.png")
    assert png.std() > 0
    # without kind rows there is no kinds figure and the page does not point to one
    log.write_text("".join(json.dumps(r) + "\n" for r in _rows("oracle", 8) + _rows("mild", 3)))
    out2 = tmp_path / "out2"
    assert rb.report(argparse.Namespace(results=str(log), out=str(out2))) == 0
    assert not (out2 / "robustness_kinds.png").exists() and "robustness_kinds" not in (out2 / "README.md").read_text()
