"""LeRobot's own ACT and Diffusion Policy on an sg_bench task, end to end: collect expert demos, export them as a
LeRobotDataset, train each policy with ``lerobot-train`` on the CPU for a given step budget, and evaluate it on
the leaderboard's seeds through the policy contract (``sg-bench evaluate --policy
sg_bench.bench.lerobot_policy:lerobot``), into a results file beside our own methods' rows.

    python benchmarks/lerobot_policies.py --work runs/lerobot_pb --results outputs/lerobot_policies.jsonl \\
        --act-steps 20000 --diffusion-steps 20000

Stages, each skipped when its output exists (rerun the same command to resume; a training run that did not
finish is started again from scratch, an evaluation goes on from the seeds already in the results file):

    store     WORK/store (or --store): --demos successful demos at --size px (sg_bench.data.collect)
    export    WORK/export: the LeRobotDataset v3.0 (sg_bench.data.lerobot), redone when the store has more demos
    train     WORK/train_<policy>: lerobot-train under --lerobot-python, --<policy>-steps steps on --train-threads
              torch threads; its wall and CPU minutes go to WORK/train_<policy>/sg_bench_run.json with the
              model's SHA-256 and lerobot's version
    evaluate  --episodes episodes on seeds 100000 + k, as method lerobot_<policy>, into --results

Prints one line per stage with its time, then per policy: success with its Wilson 95 % interval, the subtasks
reached, mean steps, training wall and CPU minutes. ``--tiny`` swaps the recipes for small heads on the same
ResNet-18 backbone (a check that the pipeline runs, not a result). Training and evaluation run under --lerobot-python (a
Python with lerobot and sg_bench: docs/lerobot.md); this script itself needs only sg_bench.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import resource
import shutil
import subprocess
import sys
import time
from pathlib import Path

ENV = "sg_bench/PineappleBowl-v0"
FACTORY = "sg_bench.bench.lerobot_policy:lerobot"
DEFAULT_LEROBOT_PYTHON = "/work/venv-lerobot/bin/python"
COMMON_FLAGS = ["--policy.device=cpu", "--policy.push_to_hub=false", "--policy.pretrained_backbone_weights=null",
                "--dataset.video_backend=pyav", "--trackio.enable=false"]
"""Every training run: on the CPU, nothing pushed or logged online, the ResNet-18 backbone from scratch (its
ImageNet weights are a download), videos decoded by PyAV (torchcodec needs the system's FFmpeg libraries)."""
RECIPES = {
    "act": ["--policy.chunk_size=20", "--policy.n_action_steps=20"],
    "diffusion": ["--policy.horizon=16", "--policy.n_action_steps=8", "--policy.n_obs_steps=2"],
}
"""lerobot's defaults but for the action horizon: ACT's 100-step chunks and Diffusion's 64-step horizon are for
30-50 Hz robots; sg_bench's tabletop runs at 15 Hz, so chunks of 20 (ACT) and a horizon of 16 with 8 executed
(Diffusion Policy's paper setting at 10 Hz)."""
TINY = {
    "act": ["--policy.dim_model=32", "--policy.n_heads=2", "--policy.dim_feedforward=64", "--policy.chunk_size=5",
            "--policy.n_action_steps=5", "--policy.n_encoder_layers=1", "--policy.n_vae_encoder_layers=1"],
    "diffusion": ["--policy.down_dims=[16,32]", "--policy.diffusion_step_embed_dim=16",
                  "--policy.spatial_softmax_num_keypoints=8", "--policy.horizon=8", "--policy.n_action_steps=4",
                  "--policy.drop_n_last_frames=3", "--policy.num_inference_steps=3"],
}
"""--tiny: small heads on the same backbone, to check the pipeline in minutes."""


def _log(stage: str, message: str, seconds: float | None = None) -> None:
    took = f" ({seconds / 60:.1f} min)" if seconds is not None else ""
    print(f"[{stage}] {message}{took}", flush=True)


def _run(cmd: list[str], log: Path, env: dict | None = None) -> tuple[float, float]:
    """Run `cmd` with its output into `log`; returns (wall seconds, CPU seconds of it and its children)."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    with open(log, "w") as out:
        run = subprocess.run(cmd, stdout=out, stderr=subprocess.STDOUT, env={**os.environ, **(env or {})},
                             check=False)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if run.returncode:
        tail = log.read_text()[-4000:]
        raise SystemExit(f"{' '.join(cmd[:4])} ... exited {run.returncode}; its log: {log}\n{tail}")
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def stage_store(args) -> Path:
    from sg_bench.data.store import EpisodeStore

    path = args.store or args.work / "store"
    store = EpisodeStore(path) if (path / "zarr.json").exists() else None
    if store is not None and (store.meta["env_id"], store.meta["image_size"]) != (ENV, args.size):
        raise SystemExit(f"{path} holds {store.meta['env_id']} at {store.meta['image_size']} px, this run is {ENV} at "
                         f"--size {args.size}: give --size {store.meta['image_size']} or another store")
    have = len(store.episodes()) if store is not None else 0
    if have >= args.demos:
        _log("store", f"{path}: {have} demos, kept")
        return path
    if args.store is not None:
        raise SystemExit(f"--store {path} holds {have} successful demos, --demos asks for {args.demos}: collect more "
                         f"with `sg-bench collect` or lower --demos")
    from sg_bench.data.collect import collect

    t0 = time.perf_counter()
    collect(ENV, args.demos, path, image_size=args.size, workers=args.workers, progress=False)
    _log("store", f"{path}: {args.demos} demos at {args.size} px collected", time.perf_counter() - t0)
    return path


def stage_export(args, store: Path) -> Path:
    from sg_bench.data.lerobot import export_lerobot
    from sg_bench.data.store import EpisodeStore

    out = args.work / "export"
    info = out / "meta" / "info.json"
    demos = len(EpisodeStore(store).episodes())
    if info.exists() and json.loads(info.read_text())["total_episodes"] == demos:
        _log("export", f"{out}: {demos} episodes, kept")
        return out
    t0 = time.perf_counter()
    export_lerobot(store, out, overwrite=True)
    _log("export", f"{out}: {demos} episodes exported", time.perf_counter() - t0)
    return out


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()[:16]


def stage_train(args, export: Path, kind: str) -> tuple[Path, dict]:
    out = args.work / f"train_{kind}"
    model = out / "checkpoints" / "last" / "pretrained_model"
    record_path = out / "sg_bench_run.json"
    steps = getattr(args, f"{kind}_steps")
    flags = [*COMMON_FLAGS, *(TINY if args.tiny else RECIPES)[kind], *args.train_flag.get(kind, [])]
    recipe = {"policy": kind, "steps": steps, "tiny": args.tiny, "batch_size": args.batch_size,
              "train_seed": args.train_seed, "train_threads": args.train_threads, "flags": flags}
    if record_path.exists() and (model / "config.json").exists():
        record = json.loads(record_path.read_text())
        if {k: record[k] for k in recipe} == recipe:
            _log("train", f"{kind}: {model.resolve()}, kept ({steps} steps)")
            return model.resolve(), record
        changed = sorted(k for k in recipe if record[k] != recipe[k])
        raise SystemExit(f"{out} was trained with other {changed} ({ {k: record[k] for k in changed} }); give "
                         f"another --work or remove {out} to train again")
    if out.exists():  # an unfinished run: lerobot-train refuses an existing output_dir
        shutil.rmtree(out)
    cmd = [args.lerobot_python, "-m", "lerobot.scripts.lerobot_train", f"--dataset.repo_id=local/{export.name}",
           f"--dataset.root={export}", f"--policy.type={kind}", f"--steps={steps}", f"--batch_size={args.batch_size}",
           f"--num_workers={args.num_workers}", f"--seed={args.train_seed}", f"--save_freq={steps}",
           f"--log_freq={max(1, min(200, steps // 10))}", f"--output_dir={out}", *flags]
    log = args.work / f"train_{kind}.log"
    wall, cpu = _run(cmd, log, env={"HF_HUB_OFFLINE": "1", "OMP_NUM_THREADS": str(args.train_threads)})
    model = model.resolve()  # checkpoints/<step>/pretrained_model: the rows name this run's model, not `last`
    version = subprocess.run([args.lerobot_python, "-c", "import lerobot; print(lerobot.__version__)"],
                             capture_output=True, text=True, check=True).stdout.strip()
    record = {**recipe, "wall_min": wall / 60, "cpu_min": cpu / 60,
              "model_sha256": _sha256(model / "model.safetensors"), "lerobot": version, "log": str(log),
              "command": " ".join(cmd)}
    record_path.write_text(json.dumps(record, indent=2))
    _log("train", f"{kind}: {steps} steps, {cpu / 60:.1f} CPU min -> {model}", wall)
    return model, record


def _rows(results: Path, method: str) -> list[dict]:
    from sg_bench.bench.results import ResultsLog

    return [r for r in ResultsLog(results).rows() if r["method"] == method] if results.exists() else []


def stage_evaluate(args, kind: str, model: Path) -> float | None:
    method = f"lerobot_{kind}"
    done = {r["seed"] for r in _rows(args.results, method) if r["config"]["policy"]["kwargs"]["path"] == str(model)}
    if len(done) >= args.episodes:
        _log("evaluate", f"{method}: {len(done)} episodes in {args.results}, kept")
        return None
    args.results.parent.mkdir(parents=True, exist_ok=True)
    cmd = [args.lerobot_python, "-m", "sg_bench.cli", "evaluate", "--policy", FACTORY, "--policy-kwarg",
           f"path={model}", "--name", method, "--env", ENV.split("/")[1], "--episodes", str(args.episodes),
           "--size", str(args.size), "--results", str(args.results), "--workers", str(args.eval_workers), "--quiet"]
    wall, _ = _run(cmd, args.work / f"evaluate_{kind}.log", env={"HF_HUB_OFFLINE": "1", "MUJOCO_GL": "egl"})
    _log("evaluate", f"{method}: {args.episodes} episodes -> {args.results}", wall)
    return wall


def report(args, trained: dict[str, tuple[Path, dict]], eval_s: dict[str, float | None]) -> list[dict]:
    from sg_bench.bench.results import wilson

    lines = []
    print(f"\n{ENV}, {args.episodes} episodes on seeds 100000+k, camera {args.size} px"
          f"{' (--tiny: a pipeline check, not a result)' if args.tiny else ''}")
    print(f"{'method':<20} {'success (95 % Wilson)':<26} {'reached pick, place':<20} {'steps':>6} "
          f"{'train steps':>11} {'train wall min':>14} {'train CPU min':>13}")
    for kind, (model, record) in trained.items():
        rows = [r for r in _rows(args.results, f"lerobot_{kind}")
                if r["config"]["policy"]["kwargs"]["path"] == str(model)][:args.episodes]
        n, k = len(rows), sum(bool(r["success"]) for r in rows)
        lo, hi = wilson(k, n)
        reached = [sum(r["subtasks_completed"] >= j for r in rows) / n for j in (1, 2)]
        steps = sum(r["steps"] for r in rows) / n
        line = {"method": f"lerobot_{kind}", "episodes": n, "successes": k, "success_rate": k / n, "ci_low": lo,
                "ci_high": hi, "reached": reached, "mean_steps": steps, "train_steps": record["steps"],
                "train_wall_min": record["wall_min"], "train_cpu_min": record["cpu_min"],
                "eval_wall_min": None if eval_s.get(kind) is None else eval_s[kind] / 60,
                "model_sha256": record["model_sha256"], "lerobot": record["lerobot"], "tiny": record["tiny"]}
        lines.append(line)
        print(f"{line['method']:<20} {f'{100 * k / n:.0f} % [{100 * lo:.0f}, {100 * hi:.0f}] of {n}':<26} "
              f"{f'{100 * reached[0]:.0f} %, {100 * reached[1]:.0f} %':<20} {steps:>6.0f} {record['steps']:>11} "
              f"{record['wall_min']:>14.1f} {record['cpu_min']:>13.1f}")
    return lines


def _train_flags(values: list[str]) -> dict[str, list[str]]:
    out: dict[str, list[str]] = {}
    for v in values:
        kind, sep, flag = v.partition(":")
        if not sep or kind not in RECIPES or not flag.startswith("--"):
            raise SystemExit(f"--train-flag {v!r}: give POLICY:--FLAG=VALUE with POLICY one of {sorted(RECIPES)}, "
                             "e.g. act:--policy.dim_model=256")
        out.setdefault(kind, []).append(flag)
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--work", type=Path, required=True, help="working folder (store, export, training runs, logs)")
    p.add_argument("--results", type=Path, required=True, help="results log the evaluation rows go to")
    p.add_argument("--act-steps", type=int, required=True, help="ACT's training steps (0: no ACT)")
    p.add_argument("--diffusion-steps", type=int, required=True, help="Diffusion Policy's training steps (0: none)")
    p.add_argument("--store", type=Path, help="an existing PineappleBowl store to use (default: WORK/store)")
    p.add_argument("--demos", type=int, default=200, help="successful demos to train on")
    p.add_argument("--size", type=int, default=64, help="camera size of the demos and the evaluation")
    p.add_argument("--episodes", type=int, default=50, help="evaluation episodes (seeds 100000 + k)")
    p.add_argument("--batch-size", type=int, default=8, help="lerobot-train's batch size (its default: 8)")
    p.add_argument("--num-workers", type=int, default=0, help="lerobot-train's data-loading processes")
    p.add_argument("--train-seed", type=int, default=1000, help="lerobot-train's seed (its default: 1000)")
    p.add_argument("--train-threads", type=int, default=1,
                   help="torch threads of lerobot-train (OMP_NUM_THREADS; 1 as sg_bench's own training: on shared "
                        "cores more threads wait on each other)")
    p.add_argument("--workers", type=int, default=1, help="collection processes")
    p.add_argument("--eval-workers", type=int, default=1,
                   help="evaluation processes, one torch thread each (the rows are the same but for timings)")
    p.add_argument("--train-flag", action="append", default=[], metavar="POLICY:--FLAG=VALUE",
                   help="one more lerobot-train flag for one policy, e.g. act:--policy.dim_model=256")
    p.add_argument("--tiny", action="store_true", help="tiny nets: check the pipeline, not a result")
    p.add_argument("--lerobot-python", default=os.environ.get("LEROBOT_PYTHON", DEFAULT_LEROBOT_PYTHON),
                   help="a Python with lerobot and sg_bench (default: $LEROBOT_PYTHON, else "
                        f"{DEFAULT_LEROBOT_PYTHON})")
    p.add_argument("--json", type=Path, help="also write the summary lines here (JSON lines)")
    args = p.parse_args(argv)
    args.train_flag = _train_flags(args.train_flag)
    for name in ("demos", "size", "episodes", "batch_size", "workers", "eval_workers", "train_threads"):
        if getattr(args, name) < 1:
            raise SystemExit(f"--{name.replace('_', '-')} {getattr(args, name)}: give 1 or more")
    if not Path(args.lerobot_python).exists():
        raise SystemExit(f"--lerobot-python {args.lerobot_python}: no such Python; make the venv where lerobot and "
                         "sg_bench meet (docs/lerobot.md) or point --lerobot-python / LEROBOT_PYTHON at one")
    kinds = [k for k in RECIPES if getattr(args, f"{k}_steps") > 0]
    if not kinds:
        raise SystemExit("--act-steps and --diffusion-steps are both 0: give one a step budget")
    args.work.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    export = stage_export(args, stage_store(args))
    trained = {kind: stage_train(args, export, kind) for kind in kinds}
    eval_s = {kind: stage_evaluate(args, kind, trained[kind][0]) for kind in kinds}
    lines = report(args, trained, eval_s)
    print(f"\ntotal {(time.perf_counter() - t0) / 60:.1f} min; rows in {args.results}; rerun to resume")
    if args.json:
        args.json.write_text("".join(json.dumps(line) + "\n" for line in lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
