"""`sg-bench` verbs of the envs layer: ``list``, ``rollout``, ``view``, ``expert-eval``, ``memory-demand``."""

from __future__ import annotations

from pathlib import Path

from sg_bench.argtypes import non_negative_int, parse_kwargs, positive_int
from sg_bench.cli.common import DEFAULT_ENV, VIDEO_SUFFIXES, env_id, env_id_or_all, output_file
from sg_bench.errors import ConfigError


def cmd_list(args) -> int:
    import gymnasium as gym

    from sg_bench.envs import ALL_IDS

    for task in ALL_IDS:
        spec = gym.spec(task)
        env = gym.make(task, obs_mode="state")
        names = env.unwrapped.subtask_names
        print(f"{task:32s} max_steps={spec.max_episode_steps:<5d} subtasks={', '.join(names)}")
        env.close()
    return 0


def cmd_rollout(args) -> int:
    """The main job: expert episodes written as one video of the first camera, with a progress bar."""
    import gymnasium as gym
    import imageio.v2 as imageio
    import numpy as np
    from tqdm import tqdm

    from sg_bench.envs.experts import make_expert
    from sg_bench.envs.rollout import run_episode

    kwargs = parse_kwargs(args.kwarg)
    out = Path(args.out)
    bar = tqdm(total=args.episodes, unit="episode", desc=args.env, disable=args.quiet, dynamic_ncols=True)
    try:
        bar.set_postfix_str("building the env")
        env = gym.make(args.env, image_size=args.size, render_mode="rgb_array", **kwargs)
        expert = make_expert(env)
        out.parent.mkdir(parents=True, exist_ok=True)
        cam = env.unwrapped.camera_names[0]
        frames = 0
        with imageio.get_writer(out, fps=int(env.unwrapped.control_hz), macro_block_size=1) as video:
            for ep in range(args.episodes):
                seed = args.seed + ep

                def record(t, obs, info, seed=seed):
                    frame = obs[f"{cam}_rgb"]
                    if args.overview:
                        frame = np.concatenate([frame, env.render()], axis=1)
                    video.append_data(frame)
                    bar.set_postfix_str(f"seed {seed}, step {t + 1}", refresh=False)
                    bar.update(0)  # redraws at most every 0.1 s

                rec = run_episode(env, expert, seed, before_step=record)
                frames += rec.steps
                bar.update(1)
                tqdm.write(f"episode {ep}: seed={seed} steps={rec.steps} success={rec.success} "
                           f"subtasks={rec.subtasks_completed}/{len(rec.subtask_names)}")
        env.close()
    finally:
        bar.close()
    print(f"wrote {out} ({frames} frames of the {cam} camera)")
    return 0



def cmd_expert_eval(args) -> int:
    """Resumable: one JSON line per (env, kwargs, seed, expert revision); a rerun skips the rows already in the
    file, and a revised expert (`expert_revision`) is measured afresh."""
    from sg_bench.bench.measure import expert_success, expert_summary
    from sg_bench.envs import ALL_IDS

    env_ids = ALL_IDS if args.env == "all" else [args.env]
    rows = expert_success(env_ids, parse_kwargs(args.kwarg), range(args.seed, args.seed + args.episodes), args.out,
                          progress=not args.quiet)
    print(expert_summary(rows))
    return 0


def cmd_memory_demand(args) -> int:
    """Resumable: one JSON line per (env, scenario, knowledge, seed); a rerun skips the rows already in the file."""
    from tqdm import tqdm

    from sg_bench.bench.measure import memory_demand
    from sg_bench.envs import ALL_IDS
    from sg_bench.envs.experts import KNOWLEDGE

    env_ids = ALL_IDS if args.env == "all" else [args.env]
    levels = KNOWLEDGE if args.knowledge == "all" else (args.knowledge,)
    progress = None if args.quiet else (lambda todo, desc: tqdm(todo, desc=desc))
    print(memory_demand(env_ids, parse_kwargs(args.kwarg) if args.kwarg else None,
                        range(args.seed, args.seed + args.episodes), levels, args.out, progress))
    return 0


class RandomActions:
    """Uniform actions from the env's action space, seeded by the episode's seed at each reset: what `view`
    drives a third-party env with (it has no scripted expert)."""

    def __init__(self, space):
        self.space = space

    def reset(self, seed: int | None = None) -> None:
        self.space.seed(seed)

    def act(self, obs=None, info=None):
        return self.space.sample()


def cmd_view(args) -> int:
    """An episode through SceneGraphObservation: an sg_bench task with its expert, or any MuJoCo env (wrapped as
    the wrapper wraps it: `--instruction`, `--camera`, default the free camera) with seeded random actions."""
    import gymnasium as gym
    import imageio.v2 as imageio
    import numpy as np

    from sg_bench.envs.experts import make_expert
    from sg_bench.envs.rollout import run_episode
    from sg_bench.wrappers import SceneGraphObservation
    from sg_bench.wrappers.visualize import graph_frame

    kwargs = parse_kwargs(args.kwarg)
    ours = args.env.startswith("sg_bench/")
    if not ours and not args.instruction:
        raise ConfigError(f"{args.env} is not an sg_bench task, so it brings no instruction and no expert: pass "
                          "--instruction 'what the task is about' (its words pick the bodies to track) and "
                          "optionally --camera NAME (default: the free camera); random actions drive it")
    base = gym.make(args.env, image_size=args.size, **kwargs) if ours else gym.make(args.env, **kwargs)
    try:  # the wrapper checks its arguments (camera, instruction) at construction with ValueErrors that say why
        env = SceneGraphObservation(base, args.instruction, camera=args.camera, memory=not args.no_memory) if ours \
            else SceneGraphObservation(base, args.instruction, camera=args.camera or "free",
                                       memory=not args.no_memory, image_size=args.size)
    except ValueError as exc:
        raise ConfigError(f"SceneGraphObservation on {args.env}: {exc}") from exc
    if not env.graph.has_entities:
        raise ConfigError(env.graph.no_entity_message(env.adapter.vocabulary))
    if ours:
        policy, bounds = make_expert(env), {}
    else:
        policy = RandomActions(env.action_space)
        model = getattr(env.unwrapped, "model", None)
        bounds = {}
        if model is not None:  # the top-down map spans the model's extent around its centre
            c, r = model.stat.center, float(model.stat.extent)
            bounds = {"bounds": ((c[0] - r, c[0] + r), (c[1] - r, c[1] + r))}
    has_limit = bool(env.spec and env.spec.max_episode_steps)
    frames = []

    def picture(obs):
        frame = env.adapter.read(env.env, obs)  # the camera frame the graph was built from
        frames.append(graph_frame(frame.rgb, obs, frame.extrinsics[:3, 3], **bounds))

    rec = run_episode(env, policy, args.seed, on_reset=lambda obs, info: picture(obs),
                      on_step=lambda step: picture(step.next_obs),
                      max_steps=args.max_steps or (None if has_limit else 300))
    info, steps = rec.final_info, rec.steps
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    if out.suffix.lower() == ".png":
        picks = np.linspace(0, len(frames) - 1, min(args.strip, len(frames))).astype(int)
        imageio.imwrite(out, np.concatenate([frames[i] for i in picks], axis=0))
    else:
        fps = env.metadata.get("render_fps") or 15
        imageio.mimwrite(out, frames, fps=int(fps), macro_block_size=1)
    legend = ", ".join(f"node {i}: {env.adapter.instance_names.get(n.instance_id, env.entities[n.entity])}"
                       for i, n in enumerate(env.nodes))
    outcome = f"success={info['is_success']}" if "is_success" in info else "random actions"
    print(f"wrote {out}: {steps} steps, entities {env.entities}; {legend or 'no nodes'}; {outcome}")
    env.close()
    return 0


def add_parsers(sub) -> None:
    sub.add_parser("list", help="list the registered tasks").set_defaults(func=cmd_list)

    p = sub.add_parser("rollout", help="roll out the scripted expert and write a wrist-camera video")
    p.add_argument("--env", type=env_id, default=DEFAULT_ENV, help=f"task id (default {DEFAULT_ENV})")
    p.add_argument("--episodes", type=positive_int, default=2)
    p.add_argument("--seed", type=non_negative_int, default=0)
    p.add_argument("--size", type=positive_int, default=128, help="camera image size in pixels")
    p.add_argument("--out", type=output_file(*VIDEO_SUFFIXES), default="outputs/rollout.mp4",
                   help="video file (.mp4 or .gif)")
    p.add_argument("--overview", action="store_true", help="put the overview camera beside the wrist view")
    p.add_argument("--kwarg", action="append", default=[], metavar="KEY=VALUE", help="env kwarg, e.g. num_toys=2")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_rollout)


    p = sub.add_parser("view", help="see what the scene graph holds during an expert rollout")
    p.add_argument("env", nargs="?", type=env_id, default=DEFAULT_ENV,
                   help="an sg_bench task, or any MuJoCo env id with --instruction (e.g. Reacher-v5)")
    p.add_argument("--seed", type=non_negative_int, default=0)
    p.add_argument("--size", type=positive_int, default=128)
    p.add_argument("--out", type=output_file(*VIDEO_SUFFIXES, ".png"), default="outputs/scene_graph.mp4",
                   help=".mp4/.gif video, or .png for a strip")
    p.add_argument("--strip", type=positive_int, default=6, help="frames in a PNG strip")
    p.add_argument("--instruction", default=None, help="task description (required for a third-party env)")
    p.add_argument("--camera", default=None, help="camera to read (third-party: a model camera or 'free', "
                   "'free:azimuth,elevation,distance'; default free)")
    p.add_argument("--max-steps", type=positive_int, default=None, help="stop earlier than the env's own limit")
    p.add_argument("--no-memory", action="store_true", help="the Visible-Objects baseline")
    p.add_argument("--kwarg", action="append", default=[], metavar="KEY=VALUE")
    p.set_defaults(func=cmd_view)


    p = sub.add_parser("expert-eval", help="expert success over many seeds (resumable JSON lines)")
    p.add_argument("--env", type=env_id_or_all, default="all", help="task id or 'all'")
    p.add_argument("--episodes", type=positive_int, default=100)
    p.add_argument("--seed", type=non_negative_int, default=0)
    p.add_argument("--kwarg", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--out", default="outputs/expert_eval.jsonl")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=cmd_expert_eval)


    p = sub.add_parser("memory-demand", help="expert success at three knowledge levels, and how long the decisive "
                                             "objects stay out of view (resumable JSON lines)")
    p.add_argument("--env", type=env_id_or_all, default="all", help="task id or 'all' (CleanTable per toy count)")
    p.add_argument("--episodes", type=positive_int, default=50)
    p.add_argument("--seed", type=non_negative_int, default=0)
    p.add_argument("--knowledge", choices=("all", "privileged", "observed", "memoryless"), default="all")
    p.add_argument("--kwarg", action="append", default=[], metavar="KEY=VALUE",
                   help="one scenario's env kwargs (default: each task's scenarios)")
    p.add_argument("--out", default="leaderboard/memory_demand.jsonl")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=cmd_memory_demand)


__all__ = ["RandomActions", "add_parsers"]
