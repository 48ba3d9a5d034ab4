"""A committed leaderboard cell against a rerun of its sweep command in a diagnostic log, episode by episode.

    python leaderboard/diagnostics/compare_rerun.py TASK METHOD LEADERBOARD_RESULTS.jsonl RERUN_RESULTS.jsonl \
        [--tier quick] [--scenario default] [--train-seed 0]

A cell is (task, scenario, method, tier, training seed): the options pick one where a log holds several (the
script refuses a selection that spans more than one, rather than pair episodes of different cells).

Prints, for each log: episodes, commits, store fingerprints, success with its Wilson 95 % interval, how many
episodes reached each subtask, physics instabilities; then how many evaluation seeds have the same steps and
subtasks in both (the rerun's cell is the same when the store, the training and the evaluation are).
"""

import argparse
import json
import sys

from sg_bench.bench.results import wilson


def _cell(path: str, task: str, method: str, tier: str, scenario: str | None,
          train_seed: int | None) -> dict[int, dict]:
    rows = [r for r in map(json.loads, open(path)) if r.get("task") == task and r["method"] == method
            and r.get("tier") == tier and scenario in (None, r.get("scenario"))
            and train_seed in (None, r.get("train_seed"))]
    cells = sorted({(r.get("scenario"), r.get("train_seed")) for r in rows}, key=str)
    if len(cells) > 1:
        sys.exit(f"{path} holds {len(cells)} {tier} {task} {method} cells (scenario, training seed): {cells}; "
                 f"pick one with --scenario and --train-seed")
    return {r["seed"]: r for r in rows}


def main(task: str, method: str, results: str, rerun: str, tier: str = "quick", scenario: str | None = None,
         train_seed: int | None = None) -> None:
    old, new = (_cell(p, task, method, tier, scenario, train_seed) for p in (results, rerun))
    if not old or not new:
        sys.exit(f"no {tier} {task} {method} rows in {results if not old else rerun}")
    for name, rows in (("leaderboard cell", list(old.values())), ("rerun", list(new.values()))):
        k = sum(r["success"] for r in rows)
        lo, hi = wilson(k, len(rows))
        reached = ", ".join(f"{s} {sum(r['subtasks_completed'] > i for r in rows)}"
                            for i, s in enumerate(rows[0]["subtask_names"]))
        print(f"{name}: {len(rows)} episodes, commit {sorted({r['git_commit'][:7] for r in rows})}, store "
              f"{sorted({r['config']['policy'].get('dataset_fingerprint') for r in rows})}, "
              f"success {k}/{len(rows)} [{100 * lo:.0f}, {100 * hi:.0f}] %, reached: {reached}; "
              f"sim_unstable {sum(bool(r.get('sim_unstable')) for r in rows)} "
              f"(recorded in {sum('sim_unstable' in r for r in rows)} rows), "
              f"mean steps {sum(r['steps'] for r in rows) / len(rows):.0f}")
    both = sorted(set(old) & set(new))
    same = sum(old[s]["steps"] == new[s]["steps"] and old[s]["subtasks_completed"] == new[s]["subtasks_completed"]
               for s in both)
    print(f"episodes with the same steps and subtasks in both: {same}/{len(both)}")


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    for name in ("task", "method", "results", "rerun"):
        p.add_argument(name)
    p.add_argument("--tier", default="quick")
    p.add_argument("--scenario", default=None, help="e.g. default, num_toys2")
    p.add_argument("--train-seed", type=int, default=None)
    a = p.parse_args()
    main(a.task, a.method, a.results, a.rerun, a.tier, a.scenario, a.train_seed)
