"""`sg-bench` verbs of the bench layer: ``demo`` (the main job), ``evaluate``, ``sweep`` and ``leaderboard``.

Each verb calls into `sg_bench.bench`. Heavy modules (pandas, matplotlib,
torch through the agents, Ray) are imported by the verb that needs them, so ``sg-bench list`` stays fast and a
missing optional extra only matters to the verb that uses it. Every result row records the command line that
produced it, rebuilt here from the parsed arguments in one canonical form.
"""

from __future__ import annotations

import sys
from pathlib import Path

from sg_bench.argtypes import non_negative_int, parse_kwargs, positive_int
from sg_bench.cli.common import command_line
from sg_bench.envs import resolve_env_id
from sg_bench.envs.experts import KNOWLEDGE
from sg_bench.envs.rollout import EVAL_SEED
from sg_bench.errors import ConfigError
from sg_bench.tiers import TIER_NAMES
from sg_bench.wrappers.perception.noise import NOISE_KINDS, NOISE_LEVELS, noise_level

NOISE_NAMES = tuple(NOISE_LEVELS)

LEADERBOARD_RESULTS = "leaderboard/results.jsonl"  # the committed log: written only when named on purpose
RESULTS = "outputs/results.jsonl"


# ------------------------------------------------------------------ evaluate
def _check_evaluate_args(args) -> None:
    """Refuse, before any episode runs, a combination of `sg-bench evaluate` flags that does not go together."""
    if sum(getattr(args, k) is not None for k in ("checkpoint", "expert", "policy")) != 1:
        raise ConfigError("give exactly one of --checkpoint PATH (a trained agent), --expert "
                          f"{'|'.join(KNOWLEDGE)} (a reference row) or --policy MODULE:FACTORY (your policy)")
    if (args.name is not None or args.policy_kwarg) and args.policy is None:
        raise ConfigError("--name and --policy-kwarg apply to --policy only")
    if args.set and args.checkpoint is None:
        raise ConfigError("--set changes a trained agent's sampling; it needs --checkpoint")
    if args.noise_seed is not None and args.perception_noise is None:
        raise ConfigError("--noise-seed seeds the perception noise: it needs --perception-noise LEVEL")
    if args.perception_noise is not None:
        noise_level(args.perception_noise)  # a ConfigError naming the levels and kinds
    if Path(args.results).resolve() == Path(LEADERBOARD_RESULTS).resolve():
        off_recipe = {"--set": (args.set, "evaluates a checkpoint other than its cell's recipe", "diagnostics/NAME"),
                      "--perception-noise": (args.perception_noise, "evaluates a cell under noise it was not "
                                             "benchmarked with", "leaderboard/robustness/results"),
                      "--detector": (args.detector, "builds the graph with another detector than the cell was "
                                     "benchmarked with", "leaderboard/robustness/results")}
        for flag, (given, what, where) in off_recipe.items():
            if given:
                raise ConfigError(f"{flag} {what}; its rows would stand for the cell in {LEADERBOARD_RESULTS}. "
                                  f"Write them elsewhere: --results {where}.jsonl")
    if args.seed < EVAL_SEED:
        raise ConfigError(f"--seed {args.seed}: evaluation seeds start at {EVAL_SEED} (below it are the demos' "
                          f"and the in-training validation's); give --seed {EVAL_SEED} or more")


def run_evaluate(args) -> int:
    from dataclasses import replace

    from sg_bench.bench.evaluate import (
        EvalConfig,
        eval_seeds,
        evaluate,
        expert_factory,
        expert_method,
        expert_policy,
        with_detector,
        with_perception_noise,
    )
    from sg_bench.bench.results import summarize, to_frame

    kwargs = parse_kwargs(args.kwarg)
    args.env = resolve_env_id(args.env) if args.env is not None else None
    own = {"expert": ["tier", "obs_mode"], "policy": ["policy_kwarg", "name", "tier", "obs_mode", "size", "on_error"]}
    kind = next((k for k in ("checkpoint", "expert", "policy") if getattr(args, k) is not None), None)
    command = command_line("evaluate", args, ["checkpoint", "expert", "policy", "env", "episodes", "seed", "kwarg",
                                              *own.get(kind, []), "set", "perception_noise", "noise_seed",
                                              "detector", "results"])  # a checkpoint carries its own
    _check_evaluate_args(args)
    if args.checkpoint is not None:
        from sg_bench.bench.learned import checkpoint_eval, checkpoint_factory  # torch, the agents: only here

        agent, cfg = checkpoint_eval(args.checkpoint, args.env, kwargs if args.kwarg else None,
                                     inference=args.set)
        factory = checkpoint_factory(args.checkpoint, agent, args.workers, tuple(args.set))
    elif args.policy is not None:
        from sg_bench.bench.policies import SubmittedFactory
        from sg_bench.envs.policy import ObservationSpec

        if args.env is None:
            raise ConfigError("--policy needs --env ID (the task to evaluate it on)")
        if not args.name:
            raise ConfigError("--policy needs --name NAME: the method name its rows stand under on the leaderboard")
        factory = SubmittedFactory(args.policy, parse_kwargs(args.policy_kwarg), kwargs)
        declared = factory.observation
        observation = ObservationSpec(obs_mode=args.obs_mode or declared.obs_mode,
                                      image_size=args.size or declared.image_size,
                                      scene_graph=declared.scene_graph if (args.obs_mode or declared.obs_mode) == "rgbd"
                                      else None)
        factory.observation = observation
        cfg = EvalConfig(args.env, kwargs, method=args.name, tier=args.tier, obs_mode=observation.obs_mode,
                         image_size=observation.image_size,
                         graph_kwargs=dict(observation.scene_graph) if observation.scene_graph is not None else None,
                         policy=factory.record())
    else:
        if args.env is None:
            raise ConfigError("--expert needs --env ID")
        cfg = EvalConfig(args.env, kwargs, method=expert_method(args.expert), tier=args.tier,
                         obs_mode=args.obs_mode or "state", policy=expert_policy(args.env, args.expert))
        factory = expert_factory(args.expert)
    if args.perception_noise is not None:
        cfg = with_perception_noise(cfg, args.perception_noise, args.noise_seed or 0)
    if args.detector is not None:
        cfg = with_detector(cfg, args.detector)
    if (args.perception_noise is not None or args.detector is not None) and args.policy is not None:
        factory.observation = replace(factory.observation, scene_graph=cfg.graph_kwargs)
    rows = evaluate(factory, cfg.env_id, args.episodes, eval_seeds(args.episodes, args.seed - EVAL_SEED), config=cfg,
                    log=args.results, videos=args.videos, video_dir=args.video_dir, command=command,
                    progress=not args.quiet, workers=args.workers, on_error=args.on_error)
    s = summarize(to_frame(rows)).iloc[0]
    reached = ", ".join(f"{n} {100 * r:.0f} %" for n, r in zip(s["subtask_names"], s["reached"], strict=True))
    print(f"{s['task']} ({s['scenario']}) {s['method']} [{s['tier']}]: success {100 * s['success_rate']:.0f} % "
          f"[{100 * s['ci_low']:.0f}, {100 * s['ci_high']:.0f}] of {s['episodes']} (seeds {s['seed_range'][0]}-"
          f"{s['seed_range'][1]}); reached {reached}; {s['mean_steps']:.0f} steps; ms/step env {s['env_ms']:.2f}, "
          f"perception {s['perception_ms']:.2f}, policy {s['policy_ms']:.2f}; rows in {args.results}")
    return 0


def add_evaluate(sub, func) -> None:
    p = sub.add_parser("evaluate", help="evaluate a checkpoint or an expert reference (resumable result rows)")
    who = p.add_mutually_exclusive_group(required=True)
    who.add_argument("--checkpoint", default=None, help="a trained agent's checkpoint (.pt)")
    who.add_argument("--expert", choices=KNOWLEDGE, default=None, help="a scripted expert at this knowledge level")
    who.add_argument("--policy", default=None, metavar="MODULE:FACTORY",
                     help="your policy: a factory in a module (my_pkg.policies:make_policy) or a file "
                          "(path/to/file.py:make_policy) that takes the env's PolicySpec and returns a Policy")
    p.add_argument("--policy-kwarg", action="append", default=[], metavar="KEY=VALUE",
                   help="a keyword argument of the --policy factory")
    p.add_argument("--name", default=None, help="--policy: the method name of its rows on the leaderboard")
    p.add_argument("--on-error", choices=("stop", "record"), default="stop",
                   help="a policy that fails in an episode (raises, NaN or wrong-shape actions): stop the "
                        "evaluation with the message (default), or record the episode as failed and go on")
    p.add_argument("--size", type=positive_int, default=None,
                   help="--policy: camera image size (default: what its factory declares, else 128)")
    p.add_argument("--env", default=None, help="task id (default for a checkpoint: its training env)")
    p.add_argument("--episodes", type=positive_int, default=50)
    p.add_argument("--seed", type=non_negative_int, default=EVAL_SEED,
                   help=f"the first evaluation seed (default {EVAL_SEED}, the leaderboard's); episode k uses seed + k")
    p.add_argument("--kwarg", action="append", default=[], metavar="KEY=VALUE", help="env kwarg, e.g. num_toys=2")
    p.add_argument("--tier", default="quick", choices=TIER_NAMES,
                   help="tier label of expert and --policy rows (a checkpoint carries its own)")
    p.add_argument("--obs-mode", choices=("state", "rgbd"), default=None,
                   help="env observations of --expert (default state) or --policy (default: what its factory "
                        "declares)")
    p.add_argument("--set", action="append", default=[], metavar="diffusion.FIELD=VALUE",
                   help="a checkpoint's inference-time field, e.g. --set diffusion.n_action_steps=15 (rows go to a "
                        "--results file other than the leaderboard's)")
    p.add_argument("--perception-noise", default=None, metavar="LEVEL",
                   help=f"evaluate a graph policy with perception noise between its detector and its graph, one of "
                        f"{'/'.join(NOISE_NAMES)}, or LEVEL:KIND for one kind of its errors "
                        f"({'/'.join(NOISE_KINDS)}, joined by '+') (rows go to a --results file other than the "
                        "leaderboard's)")
    p.add_argument("--noise-seed", type=non_negative_int, default=None,
                   help="--perception-noise: a seed of the noise beside each episode's (default 0)")
    p.add_argument("--detector", default=None, metavar="SPEC",
                   help="evaluate a graph policy with another detector building its graph: 'learned:PATH' (a "
                        "segmenter trained on RGB alone, `benchmarks/learned_detector.py`) or 'ground_truth' (rows "
                        "go to a --results file other than the leaderboard's)")
    p.add_argument("--results", default=RESULTS,
                   help=f"results log to append to (default {RESULTS}; the leaderboard's is {LEADERBOARD_RESULTS}, "
                        "written only when named)")
    p.add_argument("--videos", type=non_negative_int, default=0, help="write videos of the first N episodes")
    p.add_argument("--video-dir", default="outputs/videos")
    p.add_argument("--workers", type=positive_int, default=1,
                   help="episodes on N processes, one torch thread each (the rows are the same but for timings)")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=func)


# --------------------------------------------------------------------- sweep
def grid_stages(cells):
    """``cell -> stages`` for a grid: the expert stages, and the learned ones (torch and the agents, imported only
    when the grid has a learned cell)."""
    from sg_bench.bench.sweep import EXPERT_STAGES, stages_for

    learned = None
    if any(not c.is_expert for c in cells):
        from sg_bench.bench.learned import LEARNED_STAGES

        learned = LEARNED_STAGES
    return lambda cell: stages_for(cell, EXPERT_STAGES, learned)


def report_failures(outcomes) -> list:
    """Print each cell that did not finish, with its error, to stderr; returns those outcomes."""
    failed = [o for o in outcomes if o.status != "done"]
    for o in failed:
        print(f"FAILED {o.cell.name}: {o.error}", file=sys.stderr)
    return failed


def run_sweep(args) -> int:
    from sg_bench.bench.grid import grid, resolve_methods, resolve_scenarios, resolve_tasks
    from sg_bench.bench.sweep import SweepContext, cell_table, run_in_process

    methods = resolve_methods(args.methods)
    tasks = resolve_tasks(args.tasks)
    cells = grid(tasks, methods, args.tier, args.train_seeds, resolve_scenarios(args.scenarios, tasks))
    keys = ["tier", "tasks"] + (["scenarios"] if args.scenarios != "all" else []) + \
        ["methods", "train_seeds", "episodes", "root", "results"]
    command = command_line("sweep", args, keys)
    ctx = SweepContext(root=args.root, results=args.results, episodes=args.episodes, videos=args.videos,
                       command=command, cpus_per_cell=args.cpus_per_cell)
    stages = grid_stages(cells)
    if args.status:
        print(cell_table(cells, ctx, stages))
        return 0
    if args.ray_address or args.ray:
        from sg_bench.bench.ray_runner import connect, run_on_ray

        connect(args.ray_address or "local", num_cpus=args.ray_cpus)
        outcomes = run_on_ray(cells, ctx, stages, max_retries=args.max_retries, progress=not args.quiet)
    else:
        outcomes = run_in_process(cells, ctx, stages, progress=not args.quiet)
    print(cell_table(cells, ctx, stages))
    failed = report_failures(outcomes)
    print(f"{len(outcomes) - len(failed)}/{len(outcomes)} cells done; rerun the same command to resume; "
          f"`sg-bench leaderboard --results {args.results}` rebuilds the page")
    return 1 if failed else 0


def add_sweep(sub, func) -> None:
    p = sub.add_parser("sweep", help="run the benchmark grid, resumable (in-process or on Ray)")
    p.add_argument("--tier", default="quick", choices=TIER_NAMES)
    p.add_argument("--tasks", default="all", help="all, tabletop, spot or comma-separated names")
    p.add_argument("--scenarios", default="all",
                   help="all or comma-separated scenario labels of those tasks (num_toys=2 or num_toys2, default)")
    p.add_argument("--methods", default="all", help="all, experts, learned or comma-separated method names")
    p.add_argument("--train-seeds", type=positive_int, default=1, dest="train_seeds",
                   help="how many training seeds per learned cell (seeds 0 .. N-1)")
    p.add_argument("--episodes", type=positive_int, default=None, help="evaluation episodes per cell (default: tier's)")
    p.add_argument("--root", default="runs/sweep", help="cell working folders")
    p.add_argument("--results", default=RESULTS,
                   help=f"results log (default {RESULTS}; the leaderboard's is {LEADERBOARD_RESULTS}, written only "
                        "when named)")
    p.add_argument("--videos", type=non_negative_int, default=0)
    p.add_argument("--status", action="store_true", help="print the cell table and exit")
    p.add_argument("--ray-address", default=None, help="join this Ray cluster (auto, host:port, ray://...)")
    p.add_argument("--ray", choices=("local",), default=None, help="start a local Ray cluster")
    p.add_argument("--ray-cpus", type=positive_int, default=None, help="CPUs of a local Ray cluster")
    p.add_argument("--cpus-per-cell", type=float, default=1.0,
                   help="CPUs per cell: Ray reserves them; a cell collects demos and builds graph features on "
                        "this many processes and trains and evaluates on this many torch threads")
    p.add_argument("--max-retries", type=non_negative_int, default=2, help="Ray retries of a cell whose worker died")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=func)


# ---------------------------------------------------------------------- demo
DEMO_METHODS = "expert_privileged,expert_observed,expert_memoryless,oracle_state,scene_graph"


def run_demo(args) -> int:
    """The main job: a small end-to-end benchmark (collect -> graph features -> train -> evaluate for two learned
    methods, plus the expert references) on one task, ending with the stacked-bar PNG and the table."""
    import importlib.util
    from pathlib import Path

    from sg_bench.bench.grid import grid, resolve_methods, resolve_tasks
    from sg_bench.bench.sweep import SweepContext, run_in_process

    methods = resolve_methods(args.methods)
    if not args.quiet:
        print(f"sg-bench demo: {args.task} at tier {args.tier} with {methods}: collect expert demos, train the "
              f"learned methods, evaluate every method on {args.episodes} episodes, then plot; everything goes to "
              f"{args.out} (rerun to resume)", flush=True)
    needs = ("pandas", "scipy", "matplotlib", "pyarrow")
    if any(not m.startswith("expert_") for m in methods):
        needs = ("torch", "diffusers", *needs)
    missing = [m for m in needs if importlib.util.find_spec(m) is None]
    if missing:
        raise ConfigError(f"the main job trains agents and plots, which need {missing}: install them with "
                          "pip install -e \".[agents,bench]\" (or run `sg-bench rollout` for an expert video with "
                          "neither)")
    out = Path(args.out)
    results = out / "results.jsonl"
    cells = grid(resolve_tasks(args.task), methods, args.tier, 1)
    command = command_line("demo", args, ["task", "methods", "tier", "episodes", "out"])
    ctx = SweepContext(root=str(out / "sweep"), results=str(results), episodes=args.episodes, command=command)
    failed = report_failures(run_in_process(cells, ctx, grid_stages(cells), progress=not args.quiet))
    from sg_bench.bench.leaderboard import build, task_tables

    written = build([results], out / "leaderboard")
    print("\n".join(task_tables(results)))
    png = [p for p in written["plots"] if not p.stem.endswith("_memory")]
    print(f"\nstacked bars: {', '.join(map(str, png))}; page: {out / 'leaderboard' / 'README.md'}; rerun to resume. "
          f"Tier {args.tier}: "
          + ("tiny nets trained for seconds, a check of the pipeline, not a result; the measured quick-tier numbers "
             "are in leaderboard/README.md" if args.tier == "smoke" else "see leaderboard/README.md for the grid"))
    return 1 if failed else 0


def add_demo(sub, func) -> None:
    p = sub.add_parser("demo", help="the main job: a small end-to-end benchmark on one task (collect, train two "
                                    "methods, evaluate them and the experts, plot)")
    p.add_argument("--task", default="PineappleBowl", help="the task to benchmark (default PineappleBowl)")
    p.add_argument("--methods", default=DEMO_METHODS, help="comma-separated methods (experts and learned)")
    p.add_argument("--tier", default="smoke", choices=TIER_NAMES,
                   help="smoke (default): tiny nets in seconds, a check of the pipeline; quick: the leaderboard's")
    p.add_argument("--episodes", type=positive_int, default=10, help="evaluation episodes per method")
    p.add_argument("--out", default="outputs/demo", help="folder for its store, runs, rows and leaderboard page")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.set_defaults(func=func)


# --------------------------------------------------------------- leaderboard
def run_leaderboard(args) -> int:
    from sg_bench.bench.leaderboard import build

    written = build(args.results, args.out)
    print(f"rebuilt {args.out}: {len(written['plots'])} plots, {', '.join(p.name for p in written['tables'])}, "
          f"README.md from {', '.join(args.results)}")
    return 0


def add_leaderboard(sub, func) -> None:
    p = sub.add_parser("leaderboard", help="rebuild the plots, tables and README of the leaderboard from results")
    p.add_argument("--results", nargs="+", default=[LEADERBOARD_RESULTS], help="results logs (JSON lines)")
    p.add_argument("--out", default="leaderboard")
    p.set_defaults(func=func)


def add_parsers(sub) -> None:
    add_demo(sub, run_demo)
    add_evaluate(sub, run_evaluate)
    add_sweep(sub, run_sweep)
    add_leaderboard(sub, run_leaderboard)


__all__ = ["add_parsers"]
