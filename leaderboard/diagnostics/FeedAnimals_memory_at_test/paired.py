"""Paired comparison, seed by seed, of the FeedAnimals scene_graph cell (training seed 1; the leaderboard's rows,
memory on) and the same checkpoint with memory off at test (memory_off.jsonl); exact McNemar on the discordant
episodes.   python paired.py LEADERBOARD_RESULTS.jsonl MEMORY_OFF.jsonl
"""

import json
import sys

from scipy.stats import binomtest


def main(results: str, off_path: str) -> None:
    on = {r["seed"]: r for r in map(json.loads, open(results)) if r.get("task") == "FeedAnimals"
          and r["method"] == "scene_graph" and r.get("train_seed") == 1 and r["tier"] == "quick"}
    off = {r["seed"]: r for r in map(json.loads, open(off_path))}
    seeds = sorted(off)
    assert set(seeds) == set(on), "the same evaluation seeds"
    n = len(seeds)
    print(f"FeedAnimals scene_graph, quick, training seed 1, final snapshot; {n} evaluation seeds "
          f"{seeds[0]}-{seeds[-1]}")
    print("memory on: the leaderboard's rows; memory off at test: memory_off.jsonl")
    for k, name in ((1, "pick_correct_fruit"), (2, "deliver (success)")):
        a = sum(on[s]["subtasks_completed"] >= k for s in seeds)
        b = sum(off[s]["subtasks_completed"] >= k for s in seeds)
        only_on = sum(on[s]["subtasks_completed"] >= k > off[s]["subtasks_completed"] for s in seeds)
        only_off = sum(off[s]["subtasks_completed"] >= k > on[s]["subtasks_completed"] for s in seeds)
        p = binomtest(only_on, only_on + only_off).pvalue if only_on + only_off else 1.0
        print(f"reached {name}: memory on {a}/{n}, off {b}/{n}; discordant: only on {only_on}, only off {only_off}; "
              f"exact McNemar p = {p:.3f}")
    mean_on, mean_off = (sum(rows[s]["steps"] for s in seeds) / n for rows in (on, off))
    print(f"mean steps: on {mean_on:.0f}, off {mean_off:.0f}")


if __name__ == "__main__":
    main(*sys.argv[1:3])
