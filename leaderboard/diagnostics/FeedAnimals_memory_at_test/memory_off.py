"""Does the FeedAnimals `scene_graph` checkpoint (training seed 1) use its memory? Evaluate it with the graph's
memory switched off at test time (a node counts only while in view, as Visible-Objects' graph), nothing else
changed, on the first N evaluation seeds; the memory-on rows of the same checkpoint are the leaderboard's.

    python memory_off.py CHECKPOINT RESULTS.jsonl [EPISODES]
"""

import sys
from dataclasses import replace

from sg_bench.bench.evaluate import eval_seeds, evaluate
from sg_bench.bench.learned import checkpoint_eval
from sg_bench.bench.results import summarize, to_frame


def main(checkpoint: str, results: str, episodes: int = 20) -> None:
    agent, cfg = checkpoint_eval(checkpoint)
    assert cfg.graph_kwargs.get("memory") is True, f"{checkpoint} is not a memory graph policy: {cfg.graph_kwargs}"
    cfg = replace(cfg, method=f"{cfg.method}+memory_off_at_test", graph_kwargs={**cfg.graph_kwargs, "memory": False},
                  policy={**cfg.policy, "test_time_change": "graph memory off"})
    rows = evaluate(lambda env: agent, cfg.env_id, episodes, eval_seeds(episodes), config=cfg, log=results,
                    command="python " + " ".join(sys.argv))
    s = summarize(to_frame(rows)).iloc[0]
    print(f"{cfg.method}: success {s['successes']}/{s['episodes']}, reached {s['reached']}")


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2], *(int(a) for a in sys.argv[3:]))
