"""Where HeatUpTea's cup pick goes wrong: the base's stop or the arm's reach.

    python leaderboard/diagnostics/HeatUpTea_pick_geometry/pick_geometry.py \
        --demos runs/learnability/HeatUpTeaGrip/data \
        --checkpoint runs/learnability/HeatUpTea/oracle_state_steps45000_seed0/last.pt --episodes 12 \
        --out leaderboard/diagnostics/HeatUpTea_pick_geometry/pick_geometry.csv

For every gripper close (the gripper action turning from open to closed in manipulation mode, after the door is
open) it writes one row: who closed (the expert in a demo, or the policy in an evaluation episode on the
leaderboard's seeds 100000 on), the cup's position in the robot's base frame at that step (where the base
stopped, seen from the base), the grip point's position in the same frame, their distance at the close, the
closest the grip came to the cup in the 10 steps after it, and whether the cup was held then. The demos are a
store collected with ``grip_in_proprio=True`` (the grip point is in their proprio); the policy's episodes read it
from the env. The same expert collected both stores from the same seeds. ``--summary-only`` prints the summary of
the closes at the cup again from the CSV.
"""

from __future__ import annotations

import argparse
import csv
import os

os.environ.setdefault("MUJOCO_GL", "egl")

import numpy as np  # noqa: E402

from sg_bench.bench.learned import checkpoint_eval  # noqa: E402
from sg_bench.data.store import EpisodeStore  # noqa: E402
from sg_bench.envs import proprio_parts  # noqa: E402

AFTER = 10  # steps after a close in which the grip's closest approach and the hold are read
NEAR = 0.3  # m: a close with the grip this near the cup is an attempt at it


def to_body(p: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """World point `p` in the base frame of planar pose (x, y, yaw)."""
    c, s = np.cos(pose[2]), np.sin(pose[2])
    dx, dy = p[0] - pose[0], p[1] - pose[1]
    return np.array([c * dx + s * dy, -s * dx + c * dy, p[2]])


def closes(actions: np.ndarray, door_open: np.ndarray) -> list[int]:
    """Steps at which the gripper action turns closed in manipulation mode with the door already open."""
    grip, manip = actions[:, 9] > 0, actions[:, 10] > 0.5
    return [t for t in range(1, len(actions)) if grip[t] and not grip[t - 1] and manip[t] and door_open[t]]


def row(who: str, seed: int, t: int, pose, cup, grip, cup_after, grip_after, held_before, held_after) -> dict:
    dist = np.linalg.norm(grip_after - cup_after, axis=1)
    cb, gb = to_body(cup, pose), to_body(grip, pose)
    return {"who": who, "seed": seed, "step": t,
            **{f"cup_body_{a}": round(float(v), 4) for a, v in zip("xyz", cb, strict=True)},
            **{f"grip_body_{a}": round(float(v), 4) for a, v in zip("xyz", gb, strict=True)},
            "grip_to_cup_at_close": round(float(np.linalg.norm(grip - cup)), 4),
            "closest_after": round(float(dist.min()), 4), "held_before": bool(held_before),
            "held_after": bool(held_after)}


def demo_rows(path: str) -> list[dict]:
    store = EpisodeStore(path)
    env_id, kwargs = store.meta["env_id"], store.meta["env_kwargs"]
    parts = proprio_parts(env_id, kwargs)
    offsets = np.cumsum([0] + [size for _, size in parts])
    sl = {n: slice(offsets[i], offsets[i + 1]) for i, (n, _) in enumerate(parts)}
    out = []
    for name in store.episodes():
        attrs = store.episode_attrs(name)
        ids = attrs["object_names"]  # {instance id: name}, in the order of object_pos's second axis
        cup_k = [ids[k] for k in sorted(ids, key=int)].index("cup")
        a, pro = store.read_array(name, "action"), store.read_array(name, "proprio")
        pos, sub = store.read_array(name, "object_pos"), store.read_array(name, "subtask_success")
        for t in closes(a, sub[:, 0] > 0):
            end = min(t + AFTER, len(a) - 1)
            out.append(row("expert", int(attrs["seed"]), t, pro[t, sl["base_pose"]], pos[t, cup_k],
                           pro[t, sl["grip"]], pos[t:end + 1, cup_k], pro[t:end + 1, sl["grip"]],
                           sub[t, 1] > 0, sub[end, 1] > 0))
    return out


def policy_rows(checkpoint: str, episodes: int) -> list[dict]:
    agent, cfg = checkpoint_eval(checkpoint)
    import gymnasium as gym

    out = []
    for k in range(episodes):
        seed = 100000 + k
        env = gym.make(cfg.env_id, obs_mode="state", **cfg.env_kwargs)
        base = env.unwrapped
        obs, info = env.reset(seed=seed)
        agent.reset(seed)
        trace = []  # per step: action, base pose, cup, grip, door open, cup held
        done = False
        while not done:
            action = agent.act(obs, info)
            pose = base.base.pose(base.data).copy()
            trace.append((np.asarray(action, float), pose, base.data.body("cup").xpos.copy(), base.grip_position(),
                          bool(info["subtask_success"][0]),
                          base.holding("cup")))
            obs, _, term, trunc, info = env.step(action)
            done = term or trunc
        env.close()
        acts = np.array([s[0] for s in trace])
        door = np.array([s[4] for s in trace])
        for t in closes(acts, door):
            end = min(t + AFTER, len(trace) - 1)
            out.append(row("policy", seed, t, trace[t][1], trace[t][2], trace[t][3],
                           np.array([s[2] for s in trace[t:end + 1]]), np.array([s[3] for s in trace[t:end + 1]]),
                           trace[t][5], any(s[5] for s in trace[t:end + 1])))
    return out


def summarize(rows: list[dict]) -> None:
    """Per closer, the closes at the cup not yet held (the grip within `NEAR` of it), held after or missed: where
    the cup was in the base frame (mean and sd, m), where the grip was, and how far apart they were."""
    for who in ("expert", "policy"):
        mine = [x for x in rows if x["who"] == who and str(x["held_before"]) == "False"]
        at_cup = [x for x in mine if float(x["grip_to_cup_at_close"]) < NEAR]
        print(f"{who}: {len(at_cup)} closes at the cup not held ({len(mine) - len(at_cup)} further than {NEAR} m "
              "from it)")
        for held in (True, False):
            r = [x for x in at_cup if str(x["held_after"]) == str(held)]
            if not r:
                continue
            cup = np.array([[float(x[f"cup_body_{a}"]) for a in "xyz"] for x in r])
            grip = np.array([[float(x[f"grip_body_{a}"]) for a in "xyz"] for x in r])
            gap = np.array([float(x["grip_to_cup_at_close"]) for x in r])
            print(f"  {'held' if held else 'missed'} {len(r)}: cup in the base frame mean {np.round(cup.mean(0), 3)} "
                  f"sd {np.round(cup.std(0), 3)}; grip mean {np.round(grip.mean(0), 3)} sd {np.round(grip.std(0), 3)}; "
                  f"grip to cup median {np.median(gap):.3f} m")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--demos")
    ap.add_argument("--checkpoint")
    ap.add_argument("--episodes", type=int, default=12)
    ap.add_argument("--out", required=True)
    ap.add_argument("--summary-only", action="store_true", help="print the summary of an --out written before")
    args = ap.parse_args()
    if args.summary_only:
        with open(args.out) as f:
            summarize(list(csv.DictReader(f)))
        return
    if not (args.demos and args.checkpoint):
        ap.error("give --demos and --checkpoint (or --summary-only)")
    rows = demo_rows(args.demos) + policy_rows(args.checkpoint, args.episodes)
    with open(args.out, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    summarize(rows)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
