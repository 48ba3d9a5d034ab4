"""`sg-bench` verbs of the agents layer: ``train``."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from sg_bench.argtypes import non_negative_int, positive_int
from sg_bench.errors import ConfigError
from sg_bench.tiers import TIER_NAMES


def cmd_train(args) -> int:
    """``sg-bench train``: the preset of ``--method`` at ``--tier``, with the seed / steps / PTP encoder given."""
    # torch: only this verb needs it
    from sg_bench.agents.config import override_config
    from sg_bench.agents.dataset import with_budget
    from sg_bench.agents.presets import make_config, with_dinov2, with_task
    from sg_bench.agents.train import train
    from sg_bench.data.store import EpisodeStore

    overrides = {"seed": args.train_seed}
    if args.steps:
        overrides["steps"] = args.steps  # make_config fits the warm-up and the evaluation period to it
    cfg = make_config(args.method, args.tier, **overrides)
    if (Path(args.data) / "zarr.json").exists():  # the tier's rules for the store's task (no store: refused below)
        cfg = with_task(cfg, EpisodeStore(args.data).meta["env_id"])
    if not args.steps:  # the tier's budget, resolved for this store (an epoch budget counts its windows)
        cfg = with_budget(cfg, args.data, args.max_episodes)
    cfg = override_config(cfg, args.set)
    if args.dinov2:
        if not Path(args.dinov2).is_dir():
            raise ConfigError(f"--dinov2 {args.dinov2}: not a folder; give a local transformers DINOv2 checkpoint "
                              "(e.g. a save_pretrained copy of facebook/dinov2-small)")
        try:
            cfg = with_dinov2(cfg, str(Path(args.dinov2).resolve()))
        except ValueError as exc:
            raise ConfigError(str(exc)) from exc
    if args.frozen_from:
        cfg = replace(cfg, encoder=replace(cfg.encoder, frozen_from=args.frozen_from))
    elif cfg.encoder.frozen_from == "" and cfg.diffusion.n_past_actions and args.tier != "paper":
        raise ConfigError(f"{args.method} at tier {args.tier} freezes a short-context encoder: train the rgb method "
                          "first and pass its checkpoint with --frozen-from RUN/last.pt")
    summary = train(cfg, args.data, args.out, threads=args.threads, eval_workers=args.eval_workers,
                    evaluations=not args.no_evaluations, max_episodes=args.max_episodes, progress=not args.quiet)
    print(f"{args.out}: {cfg.method}/{cfg.tier} at step {summary['step']} of {cfg.train.steps}, "
          f"{summary['minutes']:.1f} training minutes, {summary['steps_per_s']:.2f} steps/s in this call; "
          f"dataset {summary['path']} ({summary['train_episodes']} train / {summary['val_episodes']} held-out "
          f"episodes, fingerprint {summary['fingerprint']})")
    return 0


def add_parsers(sub) -> None:
    p = sub.add_parser("train", help="train an agent (a method preset at a tier) from an episode store (resumable)")
    p.add_argument("--method", required=True, help="rgb, visible_objects, scene_graph, sg_no_3d, sg_no_location, "
                   "ptp or oracle_state")
    p.add_argument("--data", required=True, help="the episode store (from `sg-bench collect`)")
    p.add_argument("--tier", default="quick", choices=TIER_NAMES)
    p.add_argument("--out", required=True, help="run directory; a rerun continues from OUT/last.pt")
    p.add_argument("--train-seed", type=non_negative_int, default=0, dest="train_seed",
                   help="the training seed (initialisation, batches, diffusion noise); the demos' seeds are the "
                        "store's")
    p.add_argument("--steps", type=positive_int, default=None, help="total training steps (default: the tier's)")
    p.add_argument("--threads", type=positive_int, default=1, help="torch threads (1: two jobs share two cores)")
    p.add_argument("--eval-workers", type=positive_int, default=None, metavar="N",
                   help="run the in-training evaluations on N processes (default: --threads); they give the "
                        "in-process records, so --threads 1 --eval-workers 2 keeps one-thread weights on two cores")
    p.add_argument("--no-evaluations", action="store_true",
                   help="skip the in-training evaluations (the same weights): for a run trained again for its "
                        "weights only")
    p.add_argument("--max-episodes", type=positive_int, default=None, help="use only the first N demos")
    p.add_argument("--frozen-from", default=None,
                   help="ptp: the short-context (rgb) checkpoint whose encoder it freezes")
    p.add_argument("--dinov2", default=None, metavar="CHECKPOINT",
                   help="graph methods: frozen DINOv2 node features from this local transformers checkpoint folder "
                        "(the paper tier's appearance), computed once per dataset and cached")
    p.add_argument("--set", action="append", default=[], metavar="SECTION.FIELD=VALUE",
                   help="override a config field of the preset, e.g. --set diffusion.prediction_type=sample "
                        "(recorded in the checkpoint's config)")
    p.add_argument("--quiet", action="store_true")
    p.set_defaults(func=cmd_train)



__all__ = ["add_parsers"]
