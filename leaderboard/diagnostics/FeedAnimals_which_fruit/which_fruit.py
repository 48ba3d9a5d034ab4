"""Tabulate which fruit FeedAnimals episodes went for, from results rows that carry GraspProbe fields.

Per episode: the animal, the fruit it eats, the grip point's closest approach to each fruit, the fruit it came
nearest (the one it went for), what it held, and the subtasks done.

    python which_fruit.py ROWS.jsonl ...                    every row of each file
    python which_fruit.py --cell METHOD[:TRAIN_SEED] RESULTS.jsonl   one quick FeedAnimals cell of a results log
"""

import json
import sys

from sg_bench.envs.tabletop.feed_animals import DIET

REACH = 0.05  # metres: the grip point this near a fruit's centre of mass counts as reaching it


def _cell(rows, spec):
    """The rows of the quick FeedAnimals cell `spec` ("METHOD" or "METHOD:TRAIN_SEED"), and its section title."""
    method, _, seed = spec.partition(":")
    rows = [r for r in rows if r.get("task") == "FeedAnimals" and r.get("tier") == "quick" and r["method"] == method
            and (not seed or r.get("train_seed") == int(seed))]
    return rows, f"the leaderboard cell quick FeedAnimals {method}" + (f", training seed {seed}" if seed else "")


def main(argv):
    spec = None
    if argv[:1] == ["--cell"]:
        spec, argv = argv[1], argv[2:]
    for path in argv:
        rows = [json.loads(line) for line in open(path) if line.strip()]
        title = path
        if spec:
            rows, title = _cell(rows, spec)
            title += f" (its {len(rows)} rows of {path})"
        rows = [r for r in rows if r.get("closest_m") is not None]
        print(f"## {title}: {len(rows)} episodes")
        print("seed    animal   eats       pineapple_m apple_m  nearest    held                 done")
        far = []
        nearest_right = reached_right = reached_wrong = held_right = held_wrong = 0
        by_animal = {a: {f: 0 for f in DIET.values()} for a in DIET}
        for r in sorted(rows, key=lambda r: r["seed"]):
            animal = r["episode_info"]["animal"]
            target = DIET[animal]
            other = next(f for f in DIET.values() if f != target)
            c = r["closest_m"]
            nearest = min(DIET.values(), key=lambda f: c[f])
            nearest_right += nearest == target
            by_animal[animal][nearest] += 1
            if min(c[f] for f in DIET.values()) >= REACH:
                far.append(min(c[f] for f in DIET.values()))
            reached_right += c[target] < REACH
            reached_wrong += c[other] < REACH
            held_right += target in r["grasped"]
            held_wrong += other in r["grasped"]
            print(f"{r['seed']}  {animal:8s} {target:10s} {c['pineapple']:11.3f} {c['apple']:7.3f}  {nearest:10s} "
                  f"{','.join(r['grasped']) or '-':20s} {r['subtasks_completed']}/{r['num_subtasks']}")
        n = max(len(rows), 1)
        print(f"nearest fruit is the right one: {nearest_right}/{len(rows)} ({100 * nearest_right / n:.0f} %)")
        for animal, counts in by_animal.items():
            print(f"{animal} episodes ({sum(counts.values())}), nearest fruit: "
                  + ", ".join(f"{f} {k}" for f, k in counts.items()))
        print(f"grip point within {100 * REACH:.0f} cm of the right fruit: {reached_right}/{len(rows)}; "
              f"of the wrong one: {reached_wrong}/{len(rows)}")
        if far:
            print(f"never within {100 * REACH:.0f} cm of either fruit: {len(far)}/{len(rows)} "
                  f"(closest {100 * min(far):.0f}-{100 * max(far):.0f} cm)")
        print(f"held the right fruit: {held_right}/{len(rows)}; held the wrong one: {held_wrong}/{len(rows)}")
        print(f"success: {sum(r['success'] for r in rows)}/{len(rows)}\n")


if __name__ == "__main__":
    main(sys.argv[1:])
