"""A committed leaderboard cell against a rerun of its sweep command in a diagnostic log, episode by episode.

    python leaderboard/diagnostics/compare_rerun.py TASK METHOD LEADERBOARD_RESULTS.jsonl RERUN_RESULTS.jsonl

Prints, for each log: episodes, commits, store fingerprints, success with its Wilson 95 % interval, how many
episodes reached each subtask, physics instabilities; then how many evaluation seeds have the same steps and
subtasks in both (the rerun's cell is the same when the store, the training and the evaluation are).
"""

import json
import sys

from sg_bench.bench.results import wilson


def _cell(path: str, task: str, method: str) -> dict[int, dict]:
    return {r["seed"]: r for r in map(json.loads, open(path)) if r.get("task") == task and r["method"] == method}


def main(task: str, method: str, results: str, rerun: str) -> None:
    old, new = _cell(results, task, method), _cell(rerun, task, method)
    if not old or not new:
        sys.exit(f"no {task} {method} rows in {results if not old else rerun}")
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
    if len(sys.argv) != 5:
        sys.exit(__doc__)
    main(*sys.argv[1:])
