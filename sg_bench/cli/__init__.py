"""The ``sg-bench`` command line: a thin layer of parsers, one module per package layer, each verb calling a
library function.

Commands (``sg-bench`` alone runs ``demo``, the main job):
    demo                      a small end-to-end benchmark on one task: collect, train two methods, evaluate them
                              and the experts, plot (the main job)
    list                      the registered task ids with their subtasks and episode limits
    rollout [--env ID] ...    run the scripted expert and write a video of what the wrist camera sees
    view [ENV]                an expert rollout through SceneGraphObservation: boxes, node colours and a top-down
                              map of remembered centroids, as a video or a PNG strip (any MuJoCo env with
                              --instruction: seeded random actions)
    expert-eval [--env ID]    expert success over many seeds, written incrementally to a JSON-lines file
    memory-demand [--env ID]  expert success at three knowledge levels and how long the decisive objects stay
                              out of view (JSON lines)
    collect --env ID --episodes N --out DIR
                              expert demos into a crash-safe, resumable zarr episode store
    inspect DATASET           episodes, steps, success, size, fingerprint and integrity of a stored dataset
    export-lerobot DATASET OUT  the successful demos as a LeRobotDataset (v3.0, what lerobot >= 0.4 reads)
    train --method M --data DATASET --tier quick --out DIR
                              train an agent from an episode store (resumable; loss CSV/PNG, EMA snapshots)
    evaluate --checkpoint C | --expert K --env ID --episodes N
                              one result row per episode (evaluation seeds 100000 + k)
    sweep --tier T --tasks all --methods all --train-seeds N
                              the benchmark grid, resumable (in-process, or on Ray with --ray-address / --ray local)
    leaderboard               rebuild leaderboard/ (tables, stacked bars, README) from the results alone

Env ids may leave out the ``sg_bench/`` prefix (``PineappleBowl-v0``). Errors sg_bench raises on purpose
(`sg_bench.errors.SgBenchError`: a bad argument or kwarg, a missing or damaged file or store) end the command
with a one-line message and exit 2 (3 for an episode store that cannot be used as asked); a missing optional
dependency names the extra that brings it; anything else is a bug and keeps its traceback.
"""

from __future__ import annotations

import argparse
import sys

from sg_bench.cli import agents, bench, data, envs
from sg_bench.errors import SgBenchError
from sg_bench.provenance import provenance

# The optional extra (pyproject.toml) that brings each third-party module a verb may import.
EXTRAS = {"torch": "agents", "torchvision": "agents", "diffusers": "agents", "matplotlib": "bench",
          "pandas": "bench", "pyarrow": "bench", "scipy": "bench", "rliable": "bench", "ray": "ray",
          "stable_baselines3": "locomotion", "transformers": "perception", "dm_control": "dmc", "shimmy": "dmc"}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="sg-bench", description=__doc__.split("\n\n")[1],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    bench.add_parsers(sub)
    envs.add_parsers(sub)
    data.add_parsers(sub)
    agents.add_parsers(sub)
    return parser


def missing_extra_message(exc: ModuleNotFoundError) -> str | None:
    """What to install when a verb meets a module of an optional extra that is not installed (None: not one)."""
    top = (exc.name or "").split(".")[0]
    extra = EXTRAS.get(top)
    if extra is None:
        return None
    return (f"this command needs {top}, which is not installed: pip install -e \".[{extra}]\" (or \".[test]\" for "
            "every extra)")


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    provenance()  # read once, now: rows written later record the code this process loaded
    if args.command is None:  # the main job on its embedded default
        args = parser.parse_args(["demo", *([] if argv is None else argv)])
    try:
        return args.func(args)
    except SgBenchError as exc:  # raised on purpose: the message says what to fix; anything else is a bug
        print(f"sg-bench: error: {exc}", file=sys.stderr)
        return 3 if isinstance(exc, RuntimeError) else 2  # 3: StoreError (a store that cannot be used as asked)
    except ModuleNotFoundError as exc:
        message = missing_extra_message(exc)
        if message is None:
            raise
        print(f"sg-bench: error: {message}", file=sys.stderr)
        return 2


__all__ = ["build_parser", "main"]
