"""The committed ThrowTrash oracle_state cell against its rerun under the arm's speed limit, from the two logs.
    python compare.py LEADERBOARD_RESULTS.jsonl RERUN_RESULTS.jsonl
"""

import json
import sys

from sg_bench.bench.results import wilson


def main(results: str, rerun: str) -> None:
    old = {r["seed"]: r for r in map(json.loads, open(results))
           if r.get("task") == "ThrowTrash" and r["method"] == "oracle_state"}
    new = {r["seed"]: r for r in map(json.loads, open(rerun))}
    for name, rows in (("leaderboard cell (before the arm limit)", list(old.values())),
                       ("rerun under the arm limit", list(new.values()))):
        k = sum(r["success"] for r in rows)
        lo, hi = wilson(k, len(rows))
        print(f"{name}: {len(rows)} episodes, commit {sorted({r['git_commit'][:7] for r in rows})}, store "
              f"{sorted({r['config']['policy'].get('dataset_fingerprint') for r in rows})}, "
              f"success {k}/{len(rows)} [{100 * lo:.0f}, {100 * hi:.0f}] %, "
              f"pick {sum(r['subtasks_completed'] >= 1 for r in rows)}, "
              f"sim_unstable {sum(bool(r.get('sim_unstable')) for r in rows)} "
              f"(recorded in {sum('sim_unstable' in r for r in rows)} rows), "
              f"mean steps {sum(r['steps'] for r in rows) / len(rows):.0f}")
    same = sum(old[s]["steps"] == new[s]["steps"] and old[s]["subtasks_completed"] == new[s]["subtasks_completed"]
               for s in new)
    print(f"episodes with the same steps and subtasks in both: {same}/{len(new)}")


if __name__ == "__main__":
    main(*sys.argv[1:3])
