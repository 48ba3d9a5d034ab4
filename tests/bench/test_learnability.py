"""benchmarks/learnability.py report: whole from the copies of earlier runs, a working run replacing its copy."""

from __future__ import annotations

import csv
import json

from tests.bench import benchmark_script

learnability = benchmark_script("learnability")


def _run(folder, success: list[float], windows: int = 6400):
    folder.mkdir(parents=True)
    (folder / "config.json").write_text(json.dumps({"config": {"train": {"batch_size": 64}},
                                                    "dataset": {"train_windows": windows}}))
    with open(folder / "evals.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["step", "cpu_minutes", "episodes", "success_rate", "mean_subtasks"])
        for i, s in enumerate(success, start=1):
            w.writerow([1000 * i, 2.0 * i, 20, s, 2 * s])


def test_the_report_reads_the_copied_runs_and_a_working_run_replaces_its_copy(tmp_path, capsys):
    root, out = tmp_path / "runs", tmp_path / "out"
    _run(out / "runs" / "HeatUpTea" / "oracle_state_steps30000_seed0", [0.1, 0.3])  # copied by an earlier report
    _run(out / "runs" / "ThrowTrash" / "oracle_state_steps30000_seed0", [0.2, 0.4])
    _run(root / "ThrowTrash" / "oracle_state_steps30000_seed0", [0.5, 0.7])  # the same run, on this machine
    _run(root / "ThrowTrash" / "oracle_state_steps40000_seed0", [0.6, 0.9])
    args = type("Args", (), {"root": str(root), "out": str(out), "quick_curves": str(tmp_path / "none.csv")})
    assert learnability.report(args) == 0
    summary = {(r["scenario"], r["run"]): r for r in csv.DictReader(open(out / "summary.csv"))}
    assert set(summary) == {("HeatUpTea", "oracle_state_steps30000_seed0"),
                            ("ThrowTrash", "oracle_state_steps30000_seed0"),
                            ("ThrowTrash", "oracle_state_steps40000_seed0")}
    assert float(summary[("ThrowTrash", "oracle_state_steps30000_seed0")]["last_success"]) == 0.7, "the live run"
    assert float(summary[("HeatUpTea", "oracle_state_steps30000_seed0")]["best_success"]) == 0.3
    assert summary[("ThrowTrash", "oracle_state_steps40000_seed0")]["last_step"] == "2000"
    curves = list(csv.DictReader(open(out / "curves.csv")))
    assert [r["epochs"] for r in curves if r["run"] == "oracle_state_steps40000_seed0"] == ["10.0", "20.0"]
    # each run's logs are kept under its own name: the second run does not overwrite the first's
    copied = out / "runs" / "ThrowTrash"
    assert sorted(p.name for p in copied.iterdir()) == ["oracle_state_steps30000_seed0",
                                                         "oracle_state_steps40000_seed0"]
    rows = list(csv.DictReader(open(copied / "oracle_state_steps30000_seed0" / "evals.csv")))
    assert rows[-1]["success_rate"] == "0.7"


def test_the_quick_tiers_curve_joins_the_scenario_of_its_own_demos(tmp_path):
    """The quick tier's HeatUpTea cell is drawn beside HeatUpTea's runs, not beside HeatUpTeaStop's (the same env,
    demos of another expert option) nor HeatUpTeaGrip's (another env kwarg)."""
    root, out = tmp_path / "runs", tmp_path / "out"
    for scenario in ("HeatUpTea", "HeatUpTeaStop", "HeatUpTeaGrip"):
        _run(root / scenario / "oracle_state_steps30000_seed0", [0.1, 0.3])
    quick = tmp_path / "curves.csv"
    with open(quick, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["method", "tier", "current", "task", "scenario", "step", "cpu_minutes", "episodes",
                    "success_rate", "mean_subtasks"])
        w.writerow(["oracle_state", "quick", "True", "HeatUpTea", "default", 8000, 14.0, 20, 0.0, 0.45])
    args = type("Args", (), {"root": str(root), "out": str(out), "quick_curves": str(quick)})
    assert learnability.report(args) == 0
    tier_rows = [r["scenario"] for r in csv.DictReader(open(out / "curves.csv")) if r["run"] == "quick_tier_8000"]
    assert tier_rows == ["HeatUpTea"]


def test_a_report_with_no_run_says_what_to_run(tmp_path, capsys):
    args = type("Args", (), {"root": str(tmp_path / "runs"), "out": str(tmp_path / "out"),
                             "quick_curves": str(tmp_path / "none.csv")})
    assert learnability.report(args) == 1
    assert "run `learnability.py run` first" in capsys.readouterr().err


def test_a_run_on_another_demo_count_has_its_own_store_and_name(tmp_path, capsys):
    assert learnability.run_paths(tmp_path, "ThrowTrash", 30000, 0) == (
        tmp_path / "ThrowTrash" / "data", tmp_path / "ThrowTrash" / "oracle_state_steps30000_seed0")
    store, out = learnability.run_paths(tmp_path, "ThrowTrash", 30000, 0, demos=400)
    assert (store.name, out.name) == ("data_demos400", "oracle_state_steps30000_seed0_demos400")
    assert learnability.main(["run", "--scenario", "ThrowTrash", "--demos", "0", "--root", str(tmp_path)]) == 2
    assert "--demos 0: give at least 1 demo" in capsys.readouterr().err
    assert not any(tmp_path.iterdir()), "a refused run writes nothing"


def test_a_run_refuses_an_evaluation_count_outside_its_steps(tmp_path, capsys):
    for evals in ("0", "101"):
        assert learnability.main(["run", "--scenario", "ThrowTrash", "--steps", "100", "--evals", evals,
                                  "--root", str(tmp_path)]) == 2
        assert f"--evals {evals}: give 1 to --steps (100)" in capsys.readouterr().err
    assert not any(tmp_path.iterdir()), "a refused run writes nothing"
