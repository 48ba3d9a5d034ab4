"""`sg-bench` verbs of the agents layer: ``train``."""

from __future__ import annotations

from sg_bench.argtypes import non_negative_int, positive_int
from sg_bench.tiers import TIER_NAMES


def cmd_train(args) -> int:
    from sg_bench.agents.train import train_command  # torch: only this verb needs it

    return train_command(args)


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
