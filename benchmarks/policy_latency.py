"""Policy latency and training speed of every method at each tier, on one CPU thread.

    python benchmarks/policy_latency.py [--data DATASET] [--methods all] [--tiers smoke,quick] [--steps 20]

Per method and tier: training steps/s (the tier's batch, real windows from the dataset), ms per predicted chunk
(batch 1, DDIM at the tier's steps; PTP samples all its candidates), ms per executed step (`select_action`
amortised over the chunk's executed actions, in a real episode of the eval env stack), and the same episode's
perception (scene-graph wrapper) ms per step. Each is given in wall time and in CPU time of this process
(``cpu_*``, process time on one thread): on a shared machine the CPU figures are what one free core would take.
Weights are as initialised: latency does not depend on training. Without ``--data`` a 3-demo store is collected
into a temporary folder at 64x64.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from dataclasses import replace

os.environ.setdefault("MUJOCO_GL", "egl")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import torch  # noqa: E402

from sg_bench.agents import METHODS, make_config  # noqa: E402  (torch and an optimiser before any render)
from sg_bench.agents.dataset import TrainingData, make_eval_env  # noqa: E402
from sg_bench.agents.train import build_agent  # noqa: E402
from sg_bench.bench.results import ResultsLog  # noqa: E402
from sg_bench.data.collect import collect  # noqa: E402
from sg_bench.envs.rollout import EVAL_SEED, run_episode  # noqa: E402

_WARM = torch.optim.AdamW([torch.zeros(1, requires_grad=True)])


class CpuTimed:
    """A policy wrapper that adds up the CPU time (process time) `select_action` takes."""

    def __init__(self, agent):
        self.agent, self.cpu_s, self.calls = agent, 0.0, 0

    def reset(self):
        self.agent.reset()

    def select_action(self, obs):
        c0 = time.process_time()
        action = self.agent.select_action(obs)
        self.cpu_s += time.process_time() - c0
        self.calls += 1
        return action


def measure(method: str, tier: str, data_path, steps: int, chunks: int) -> dict:
    cfg = make_config(method, tier, val_episodes=1)
    if cfg.diffusion.n_past_actions:  # PTP: latency is the same with a freshly initialised frozen encoder
        cfg = replace(cfg, encoder=replace(cfg.encoder, frozen_from="init"))
    data = TrainingData(data_path, cfg)
    torch.manual_seed(0)
    agent = build_agent(cfg, data)
    params = [p for p in agent.parameters() if p.requires_grad]
    opt = torch.optim.AdamW(params, lr=cfg.train.lr)
    index = data.window_index()
    rng = np.random.default_rng(0)
    agent.train()
    times, cpu = [], []
    for i in range(steps + 2):
        batch = data.batch(index[rng.integers(len(index), size=cfg.train.batch_size)])
        t0, c0 = time.perf_counter(), time.process_time()
        loss, _ = agent(batch)
        opt.zero_grad()
        loss.backward()
        opt.step()
        if i >= 2:
            times.append(time.perf_counter() - t0)
            cpu.append(time.process_time() - c0)
    agent.eval()
    obs = data.batch(index[:1])
    chunk_ms, chunk_cpu = [], []
    for i in range(chunks + 1):
        t0, c0 = time.perf_counter(), time.process_time()
        agent.sample_window(obs, cfg.diffusion.n_candidates)
        if i:
            chunk_ms.append(1e3 * (time.perf_counter() - t0))
            chunk_cpu.append(1e3 * (time.process_time() - c0))
    env = make_eval_env(cfg, data.env_id, data.env_kwargs, data.image_size)
    timed = CpuTimed(agent)
    rec = run_episode(env, timed, EVAL_SEED, max_steps=4 * cfg.diffusion.n_action_steps,
                      on_reset=lambda o, i: agent.reset(seed=0))
    env.close()
    ms = rec.ms_per_step()
    cpu_ms_per_step = 1e3 * timed.cpu_s / max(timed.calls, 1)
    n_params = sum(p.numel() for p in agent.parameters())
    return {"method": method, "tier": tier, "params_M": round(n_params / 1e6, 2), "batch": cfg.train.batch_size,
            "train_steps_per_s": round(1.0 / float(np.median(times)), 2),
            "train_steps_per_cpu_s": round(1.0 / float(np.median(cpu)), 2),
            "ms_per_chunk": round(float(np.median(chunk_ms)), 1),
            "cpu_ms_per_chunk": round(float(np.median(chunk_cpu)), 1),
            "ms_per_step": round(ms["policy_ms"], 2), "cpu_ms_per_step": round(cpu_ms_per_step, 2),
            "hz_amortised": round(1e3 / max(ms["policy_ms"] + ms["perception_ms"], 1e-6), 1),
            "cpu_hz_amortised": round(1e3 / max(cpu_ms_per_step + ms["perception_ms"], 1e-6), 1),
            "env_ms": round(ms["env_ms"], 2), "perception_ms": round(ms["perception_ms"], 2),
            "ddim_steps": cfg.diffusion.num_inference_steps, "executed_per_chunk": cfg.diffusion.n_action_steps}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", default=None, help="an episode store with cameras (default: 3 demos collected here)")
    p.add_argument("--methods", default="all")
    p.add_argument("--tiers", default="smoke,quick")
    p.add_argument("--steps", type=int, default=20, help="timed training steps")
    p.add_argument("--chunks", type=int, default=10, help="timed chunk predictions")
    p.add_argument("--out", default=None, help="also append the rows as JSON lines here")
    args = p.parse_args()
    torch.set_num_threads(1)
    methods = sorted(METHODS) if args.methods == "all" else args.methods.split(",")
    with tempfile.TemporaryDirectory() as tmp:
        data = args.data
        if data is None:
            data = os.path.join(tmp, "store")
            collect("sg_bench/PineappleBowl-v0", 3, data, workers=1, image_size=64, progress=False)
        rows = [measure(m, t, data, args.steps, args.chunks) for t in args.tiers.split(",") for m in methods]
    cols = ["method", "tier", "params_M", "batch", "train_steps_per_s", "train_steps_per_cpu_s", "ms_per_chunk",
            "cpu_ms_per_chunk", "ms_per_step", "cpu_ms_per_step", "hz_amortised", "cpu_hz_amortised", "perception_ms"]
    print("| " + " | ".join(cols) + " |\n|" + "---|" * len(cols))
    for r in rows:
        print("| " + " | ".join(str(r[c]) for c in cols) + " |")
    if args.out:
        log = ResultsLog(args.out)  # one locked line per row, as every benchmark record
        for r in rows:
            log.append(r)


if __name__ == "__main__":
    main()
