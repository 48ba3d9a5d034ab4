"""benchmarks/learning_curves.py keeps the curves of runs that are no longer on disk (runs/ is not committed)."""

import csv
import json
from pathlib import Path

from sg_bench.agents.config import config_to_dict, override_config
from sg_bench.agents.presets import make_config
from tests.bench import benchmark_script


def _run(root: Path, method: str, run: str, points: list[tuple[int, float]]) -> None:
    d = root / "quick" / "PineappleBowl" / "default" / method / "seed0" / run
    d.mkdir(parents=True)
    (d / "config.json").write_text(json.dumps({"config": config_to_dict(make_config(method, "quick", seed=0))}))
    with (d / "evals.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, ["step", "cpu_minutes", "episodes", "success_rate", "mean_subtasks"])
        w.writeheader()
        for step, rate in points:
            w.writerow({"step": step, "cpu_minutes": step / 300, "episodes": 20, "success_rate": rate,
                        "mean_subtasks": 2 * rate})


def _read(path: Path) -> list[dict]:
    with path.open() as f:
        return list(csv.DictReader(f))


def test_curves_survive_deleted_runs_and_a_rerun_replaces_its_rows(tmp_path):
    lc = benchmark_script("learning_curves")
    out = tmp_path / "curves.csv"
    first = tmp_path / "first"
    _run(first, "oracle_state", "train-aaaa", [(2000, 0.5), (4000, 0.9)])
    rows, other = lc.merged(list(lc.runs(first, "quick")), out, "quick")
    assert [r["success_rate"] for r in rows] == [0.5, 0.9] and all(r["current"] for r in rows) and other == []
    with out.open("w", newline="") as f:
        w = csv.DictWriter(f, lc.FIELDS)
        w.writeheader()
        w.writerows(rows + [{**rows[0], "tier": "paper"}])

    # A later session: the oracle run is gone, a scene_graph run is on disk; the oracle curve is kept from the csv.
    second = tmp_path / "second"
    _run(second, "scene_graph", "train-bbbb", [(2000, 0.3)])
    rows, other = lc.merged(list(lc.runs(second, "quick")), out, "quick")
    assert sorted((r["method"], r["step"], float(r["success_rate"])) for r in rows) == [
        ("oracle_state", 2000, 0.5), ("oracle_state", 4000, 0.9), ("scene_graph", 2000, 0.3)]
    assert all(r["current"] for r in rows)
    assert [r["tier"] for r in other] == ["paper"]  # other tiers pass through untouched

    # The same oracle run back on disk with more evaluations replaces its committed rows (no duplicates).
    _run(second, "oracle_state", "train-aaaa", [(2000, 0.5), (4000, 0.9), (6000, 1.0)])
    rows, _ = lc.merged(list(lc.runs(second, "quick")), out, "quick")
    assert [r["step"] for r in rows if r["method"] == "oracle_state"] == [2000, 4000, 6000]
    # ... and the same run trained again on another machine, one evaluation so far: the later point is kept
    third = tmp_path / "third"
    _run(third, "oracle_state", "train-aaaa", [(2000, 0.5)])
    rows, _ = lc.merged(list(lc.runs(third, "quick")), out, "quick")
    assert [(r["step"], float(r["success_rate"])) for r in rows if r["method"] == "oracle_state"] == [
        (2000, 0.5), (4000, 0.9)]


def test_a_changed_preset_marks_old_rows_not_current(tmp_path, monkeypatch):
    lc = benchmark_script("learning_curves")
    root = tmp_path / "runs"
    _run(root, "oracle_state", "train-aaaa", [(2000, 0.5)])
    rows, _ = lc.merged(list(lc.runs(root, "quick")), tmp_path / "none.csv", "quick")
    assert rows[0]["current"]
    changed = override_config(make_config("oracle_state", "quick", seed=0), ["train.steps=9000"])
    monkeypatch.setattr(lc, "make_config", lambda *a, **k: changed)
    rows, _ = lc.merged(list(lc.runs(root, "quick")), tmp_path / "none.csv", "quick")
    assert not rows[0]["current"]
