"""Where a training step's time goes, per method and recipe variant, and how much the cheaper recipes save.

    python benchmarks/train_step.py [--data STORE] [--variants scene_graph,scene_graph:frozen,...] [--rounds 8]
        [--out leaderboard/diagnostics/train_step.jsonl]

Each variant is a method preset at the quick tier (its recipe as the sweep trains it), with changes after a colon,
joined by ``+``. A change is a ``--set`` override (``diffusion.down_dims=[16,32,64]``) or a named one: ``learned``
and ``frozen`` for ``encoder.appearance`` (the graph's crop CNN trained end to end, or pretrained on the demos'
crops, frozen and its features cached), ``bf16`` and ``fp32`` for ``train.bf16`` (bf16 autocast over the training
forward, or float32), ``channels_last`` and ``default_layout`` for ``encoder.channels_last`` (the camera ResNet's
weights and images in channels-last layout, or not), ``small_head`` for ``diffusion.down_dims=[16,32,64]`` (the
action head's U-Net at half the tier's widths), and ``compile`` for the action head under ``torch.compile`` (not a
config of the agent). So ``scene_graph:learned`` and ``rgb:fp32+default_layout`` are the recipes the quick tier
trained before it adopted the cheaper steps. Every variant trains on the same batches of real windows from the
store, one torch thread, and the variants take turns step by step (round robin), so that a busy machine slows them
alike: the ratios are measured side by side. Printed per variant: CPU milliseconds per step (median; process time,
what one free core would take), steps per CPU-second, the ratio to the first variant of the same method, and the
five ops that took most of the step's CPU time (torch.profiler). A frozen variant's one-off cost (pretraining its
appearance CNN and encoding every crop) is printed beside it, from the same run.
Without ``--data`` a 3-demo PineappleBowl store is collected into a temporary folder at 64x64.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import subprocess
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import torch  # noqa: E402
from torch.profiler import ProfilerActivity, profile  # noqa: E402

from sg_bench.agents import make_config  # noqa: E402  (torch and an optimiser before any render)
from sg_bench.agents.config import ConfigError, override_config  # noqa: E402
from sg_bench.agents.dataset import TrainingData  # noqa: E402
from sg_bench.agents.encoders.appearance import prepare_frozen_appearance  # noqa: E402
from sg_bench.agents.train import build_agent  # noqa: E402
from sg_bench.bench.results import ResultsLog  # noqa: E402
from sg_bench.data.collect import collect  # noqa: E402

_WARM = torch.optim.AdamW([torch.zeros(1, requires_grad=True)])
NAMED = {
    "learned": ("encoder.appearance=learned",), "frozen": ("encoder.appearance=frozen",),
    "bf16": ("train.bf16=true",), "fp32": ("train.bf16=false",),
    "channels_last": ("encoder.channels_last=true",), "default_layout": ("encoder.channels_last=false",),
    "small_head": ("diffusion.down_dims=[16,32,64]",),
}
"""Named changes of a variant, each a set of ``--set`` overrides of the method's quick-tier config."""
COMPILE = "compile"
"""The change that puts the action head under ``torch.compile`` (its compile time in the one-off column)."""
DEFAULT = ("scene_graph:learned,scene_graph,visible_objects:learned,visible_objects,rgb:fp32+default_layout,rgb,"
           "oracle_state")


def variant_config(name: str):
    """``(method, config, compiled)`` of the variant called `name` (``method[:change+change...]``); a change that is
    neither named nor an override, or an override the config refuses, exits with what to write instead."""
    method, _, recipe = name.partition(":")
    changes = [c for c in recipe.split("+") if c]
    unknown = [c for c in changes if c != COMPILE and c not in NAMED and "=" not in c]
    if unknown:
        raise SystemExit(f"variant {name!r}: {unknown} is neither a --set override (section.field=value) nor a "
                         f"named change ({sorted([*NAMED, COMPILE])}); join changes with '+' "
                         "(scene_graph:learned+small_head)")
    overrides = [o for c in changes if c != COMPILE for o in NAMED.get(c, (c,))]
    try:
        cfg = override_config(make_config(method, "quick", val_episodes=1), overrides)
    except (ConfigError, KeyError, ValueError) as exc:
        raise SystemExit(f"variant {name!r}: {exc}") from None
    return method, cfg, COMPILE in changes


class Variant:
    """One method and recipe: its data, agent and optimiser, stepping on the batches it is given."""

    def __init__(self, name: str, store: str, tmp: str):
        method, cfg, self.compile = variant_config(name)
        self.name, self.method, self.cfg = name, method, cfg
        self.data = TrainingData(store, cfg)
        torch.manual_seed(0)
        self.agent = build_agent(cfg, self.data)
        self.setup_cpu_s = 0.0
        if self.compile:
            self.agent.denoiser = torch.compile(self.agent.denoiser)
        if cfg.encoder.appearance == "frozen":
            eps = [*self.data.train_eps, *self.data.val_eps]
            path = Path(tmp) / f"{method}_appearance.pt"
            shared = path.exists()  # an earlier variant of the method pretrained it: the same CNN for both
            self.setup_cpu_s = prepare_frozen_appearance(self.agent.encoder, cfg, eps, path)
            if shared:  # its pretraining is this variant's one-off cost too, not only the encoding
                self.setup_cpu_s += json.loads(path.with_suffix(".json").read_text())["cpu_s"]
        params = [p for p in self.agent.parameters() if p.requires_grad]
        self.opt = torch.optim.AdamW(params, lr=cfg.train.lr)
        self.index = self.data.window_index()
        self.cpu: list[float] = []
        self.agent.train()

    def step(self, rows_seed: int, timed: bool) -> None:
        rng = np.random.default_rng(rows_seed)
        batch = self.data.batch(self.index[rng.integers(len(self.index), size=self.cfg.train.batch_size)])
        c0 = time.process_time()
        loss, _ = self.agent(batch)
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        self.opt.step()
        if timed:
            self.cpu.append(time.process_time() - c0)
        elif self.compile:  # the untimed first steps compile the graph: its one-off cost
            self.setup_cpu_s += time.process_time() - c0

    def top_ops(self, n: int = 5) -> list[tuple[str, float]]:
        with profile(activities=[ProfilerActivity.CPU]) as prof:
            for i in range(3):
                self.step(10_000 + i, timed=False)
        events = sorted(prof.key_averages(), key=lambda e: e.self_cpu_time_total, reverse=True)
        total = sum(e.self_cpu_time_total for e in events) or 1.0
        return [(e.key, round(100 * e.self_cpu_time_total / total, 1)) for e in events[:n]]


def split_variants(text: str) -> list[str]:
    """The comma-separated variants of ``--variants``; a comma inside brackets belongs to its override's value."""
    return [v for v in re.split(r",(?![^\[]*\])", text) if v]


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", default=None, help="an episode store with cameras (default: 3 demos collected here)")
    p.add_argument("--variants", default=DEFAULT)
    p.add_argument("--rounds", type=int, default=8, help="timed steps per variant (after 2 untimed)")
    p.add_argument("--out", default=None, help="also append the rows as JSON lines here")
    args = p.parse_args()
    torch.set_num_threads(1)
    with tempfile.TemporaryDirectory() as tmp:
        data = args.data
        if data is None:
            data = os.path.join(tmp, "store")
            collect("sg_bench/PineappleBowl-v0", 3, data, workers=1, image_size=64, progress=False)
        variants = [Variant(v, data, tmp) for v in split_variants(args.variants)]
        for r in range(args.rounds + 2):
            for v in variants:
                v.step(r, timed=r >= 2)
        ops = {v.name: v.top_ops() for v in variants}
    commit = subprocess.run(["git", "rev-parse", "--short=10", "HEAD"], capture_output=True, text=True).stdout.strip()
    base: dict[str, float] = {}
    rows = []
    for v in variants:
        ms = 1e3 * float(np.median(v.cpu))
        base.setdefault(v.method, ms)
        rows.append({"variant": v.name, "cpu_ms_per_step": round(ms, 1), "steps_per_cpu_s": round(1e3 / ms, 2),
                     "speedup_vs_" + v.method: round(base[v.method] / ms, 2), "setup_cpu_s": round(v.setup_cpu_s, 1),
                     "batch": v.cfg.train.batch_size, "top_ops_pct": ops[v.name], "data": str(args.data),
                     "rounds": args.rounds, "commit": commit, "machine": platform.node(),
                     "torch": torch.__version__})
    print("| variant | CPU ms/step | steps per CPU-s | vs the method's first | one-off CPU s | top ops (% of CPU) |")
    print("|---|---:|---:|---:|---:|---|")
    for r in rows:
        speed = next(val for key, val in r.items() if key.startswith("speedup_vs_"))
        top = ", ".join(f"{k} {pct}" for k, pct in r["top_ops_pct"][:3])
        print(f"| {r['variant']} | {r['cpu_ms_per_step']} | {r['steps_per_cpu_s']} | {speed}x | {r['setup_cpu_s']} | "
              f"{top} |")
    if args.out:
        log = ResultsLog(args.out)  # one locked line per row, as every benchmark record
        for r in rows:
            log.append(r)


if __name__ == "__main__":
    main()
