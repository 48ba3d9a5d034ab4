"""Train the Spot locomotion policy with stable-baselines3 PPO (needs the ``locomotion`` extra).

    python -m sg_bench.locomotion.train --total-steps 15000000 --run-dir runs/locomotion

Resumable: a rerun with the same ``--run-dir`` loads the latest ``checkpoints/ppo_<steps>.zip`` with its
``vecnormalize_<steps>.pkl`` (observation / reward running stats) and goes on counting steps from there up to
``--total-steps`` (a total, not an increment); each start appends its settings (config, reward scales, command
and arm draws, git commit) to ``stages.jsonl``, since a resumed run trains the env as the code defines it then.
A checkpoint is written every ``--checkpoint-every`` steps and at the end; ``progress.jsonl`` gets one line per
rollout (steps, steps/s, episode reward and length, velocity tracking errors, falls, learning rate, KL).
``--export PATH`` writes the numpy ``.npz`` policy when done (an existing file only with ``--overwrite``).

One process: the envs run in a DummyVecEnv and torch uses one thread (``--threads``).
"""

from __future__ import annotations

import argparse
import json
import platform
import time
from pathlib import Path

import numpy as np

from sg_bench.argtypes import non_negative_int, positive_float, positive_int
from sg_bench.locomotion import env as loco
from sg_bench.locomotion.checkpoints import checkpoint_path, checkpoint_steps, latest_checkpoint, vecnormalize_path
from sg_bench.locomotion.env import SpotLocomotionEnv
from sg_bench.locomotion.export import check_output, export
from sg_bench.provenance import git_commit

DEFAULTS = {"n_envs": 32, "n_steps": 128, "batch_size": 2048, "n_epochs": 5, "learning_rate": 5e-4, "gamma": 0.99,
                "gae_lambda": 0.95, "clip_range": 0.2, "ent_coef": 0.005, "vf_coef": 0.5, "max_grad_norm": 1.0,
                "log_std_init": -0.5, "net": (256, 128), "desired_kl": 0.015,
                "task_physics_prob": 0.25, "command_period": 2.5}


class AdaptiveLR:
    """legged_gym's KL-adaptive learning rate, as a picklable SB3 schedule (its state saves with the model)."""

    def __init__(self, lr: float, desired_kl: float, lo: float = 1e-5, hi: float = 2e-3):
        self.lr, self.desired_kl, self.lo, self.hi = lr, desired_kl, lo, hi

    def __call__(self, _progress_remaining: float) -> float:
        return self.lr

    def update(self, kl: float | None) -> None:
        if kl is None or not np.isfinite(kl):
            return
        if kl > 2.0 * self.desired_kl:
            self.lr = max(self.lo, self.lr / 1.5)
        elif kl < 0.5 * self.desired_kl:
            self.lr = min(self.hi, self.lr * 1.5)


def make_callback(total: int, log_path: Path):
    from stable_baselines3.common.callbacks import BaseCallback
    from tqdm import tqdm

    class ProgressLog(BaseCallback):
        """tqdm progress bar, the adaptive learning rate, and one JSONL line per rollout."""

        def _on_training_start(self) -> None:
            self.bar = tqdm(total=total, initial=self.model.num_timesteps, unit="step", dynamic_ncols=True,
                            mininterval=10.0)
            self._reset_stats()

        def _reset_stats(self):
            self.t0, self.n0 = time.time(), self.model.num_timesteps
            self.lin, self.ang, self.rews, self.lens, self.falls = [], [], [], [], 0

        def _on_step(self) -> bool:
            self.bar.update(self.training_env.num_envs)
            for info in self.locals["infos"]:
                self.lin.append(info.get("lin_vel_error", np.nan))
                self.ang.append(info.get("ang_vel_error", np.nan))
                self.falls += bool(info.get("fallen", False))
                if "episode" in info:
                    self.rews.append(info["episode"]["r"])
                    self.lens.append(info["episode"]["l"])
            return True

        def _on_rollout_start(self) -> None:
            values = self.model.logger.name_to_value
            kl = values.get("train/approx_kl")
            if isinstance(self.model.lr_schedule, AdaptiveLR) and "train/approx_kl" in values:
                self.model.lr_schedule.update(kl)

        def _on_rollout_end(self) -> None:
            dt = max(time.time() - self.t0, 1e-9)
            values = self.model.logger.name_to_value
            row = {
                "timesteps": int(self.model.num_timesteps),
                "time": time.time(),
                "steps_per_s": (self.model.num_timesteps - self.n0) / dt,
                "ep_rew_mean": float(np.mean(self.rews)) if self.rews else None,
                "ep_len_mean": float(np.mean(self.lens)) if self.lens else None,
                "episodes": len(self.lens),
                "falls": self.falls,
                "lin_vel_error": float(np.nanmean(self.lin)) if self.lin else None,
                "ang_vel_error": float(np.nanmean(self.ang)) if self.ang else None,
                "learning_rate": float(self.model.lr_schedule(1.0)),
                "approx_kl": float(values["train/approx_kl"]) if "train/approx_kl" in values else None,
                "std": float(np.exp(self.model.policy.log_std.detach().mean().item())),
            }
            with open(log_path, "a") as f:
                f.write(json.dumps(row) + "\n")
            self.bar.set_postfix(lin=f"{row['lin_vel_error']:.3f}", ang=f"{row['ang_vel_error']:.3f}",
                                 falls=self.falls, rew=row["ep_rew_mean"] and round(row["ep_rew_mean"], 2))
            self._reset_stats()

        def _on_training_end(self) -> None:
            self.bar.close()

    return ProgressLog()


def make_venv(n_envs: int, seed: int, episode_seconds: float, task_physics_prob: float = 0.0,
              command_period: float = 5.0):
    from stable_baselines3.common.vec_env import DummyVecEnv, VecMonitor

    def factory(i):
        def make():
            env = SpotLocomotionEnv(episode_seconds=episode_seconds, task_physics_prob=task_physics_prob,
                                    command_period=command_period)
            env.reset(seed=seed + i)
            return env
        return make

    venv = DummyVecEnv([factory(i) for i in range(n_envs)])
    venv.seed(seed)
    return VecMonitor(venv)


def train(total_steps: int, run_dir: str | Path, *, checkpoint_every: int = 500_000, seed: int = 0,
          threads: int = 1, episode_seconds: float = 10.0, export_to: str | Path | None = None,
          overwrite_export: bool = False, **overrides) -> object:
    """Train (or resume) up to `total_steps`; `export_to` writes the numpy policy at the end (an existing file
    only with `overwrite_export`, checked before training starts)."""
    if export_to is not None:
        check_output(export_to, overwrite_export)
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.vec_env import VecNormalize
    from torch import nn

    torch.set_num_threads(threads)
    cfg = {**DEFAULTS, **{k: v for k, v in overrides.items() if v is not None}}
    run_dir = Path(run_dir)
    (run_dir / "checkpoints").mkdir(parents=True, exist_ok=True)
    ckpt = latest_checkpoint(run_dir)
    venv = make_venv(cfg["n_envs"], seed + (0 if ckpt is None else 1000 + checkpoint_steps(ckpt)),
                     episode_seconds, cfg["task_physics_prob"], cfg["command_period"])
    if ckpt is not None:
        venv = VecNormalize.load(str(vecnormalize_path(ckpt)), venv)
        venv.training = True
        model = PPO.load(str(ckpt), env=venv, device="cpu")
        print(f"resumed from {ckpt} at {model.num_timesteps} steps", flush=True)
    else:
        venv = VecNormalize(venv, norm_obs=True, norm_reward=True, clip_obs=10.0, gamma=cfg["gamma"])
        model = PPO(
            "MlpPolicy", venv, n_steps=cfg["n_steps"], batch_size=cfg["batch_size"], n_epochs=cfg["n_epochs"],
            learning_rate=AdaptiveLR(cfg["learning_rate"], cfg["desired_kl"]), gamma=cfg["gamma"],
            gae_lambda=cfg["gae_lambda"], clip_range=cfg["clip_range"], ent_coef=cfg["ent_coef"],
            vf_coef=cfg["vf_coef"], max_grad_norm=cfg["max_grad_norm"], seed=seed, device="cpu", verbose=0,
            policy_kwargs={"net_arch": {"pi": list(cfg["net"]), "vf": list(cfg["net"])}, "activation_fn": nn.ELU,
                               "log_std_init": cfg["log_std_init"]},
        )
        with open(run_dir / "config.json", "w") as f:
            json.dump({**cfg, "seed": seed, "episode_seconds": episode_seconds}, f, indent=1)
    if not isinstance(model.lr_schedule, AdaptiveLR):  # SB3 may wrap the schedule: re-install ours
        lr = model.learning_rate
        model.lr_schedule = lr if isinstance(lr, AdaptiveLR) else AdaptiveLR(float(cfg["learning_rate"]),
                                                                             cfg["desired_kl"])
    model.lr_schedule.desired_kl = cfg["desired_kl"]
    if ckpt is not None and overrides.get("learning_rate") is not None:  # restart the adaptive lr from here
        model.lr_schedule.lr = float(overrides["learning_rate"])
    log_stage(run_dir, model, cfg, seed, episode_seconds, resumed_from=ckpt)
    callback = make_callback(total_steps, run_dir / "progress.jsonl")
    while model.num_timesteps < total_steps:
        chunk = min(checkpoint_every, total_steps - model.num_timesteps)
        model.learn(total_timesteps=chunk, reset_num_timesteps=False, callback=callback)
        save_checkpoint(model, venv, run_dir)
    if export_to is not None:
        ckpt = latest_checkpoint(run_dir)
        print(f"exported {export(ckpt, vecnormalize_path(ckpt), export_to, overwrite=overwrite_export)}", flush=True)
    return model


def log_stage(run_dir: Path, model, cfg: dict, seed: int, episode_seconds: float, resumed_from) -> None:
    """Append this start's settings to ``stages.jsonl``: a resumed run trains on the env as the code defines it
    now, so each stage records the MDP it trained (reward scales, command and arm draws, physics mix)."""
    row = {"timesteps": int(model.num_timesteps), "time": time.time(), "git_commit": git_commit(),
           "machine": platform.node(), "resumed_from": None if resumed_from is None else str(resumed_from),
           "config": {**cfg, "seed": seed, "episode_seconds": episode_seconds},
           "env": {"reward_scales": loco.REWARD_SCALES, "termination_penalty": loco.TERMINATION_PENALTY,
                   "tracking_sigma": loco.TRACKING_SIGMA, "train_axis_probs": list(loco.TRAIN_AXIS_PROBS),
                   "train_carry_prob": loco.TRAIN_CARRY_PROB, "max_speed": loco.MAX_SPEED,
                   "command_limits": loco.BASE_LIMITS.tolist()}}
    with open(run_dir / "stages.jsonl", "a") as f:
        f.write(json.dumps(row) + "\n")


def save_checkpoint(model, venv, run_dir: Path) -> Path:
    path = checkpoint_path(run_dir, model.num_timesteps)
    model.save(str(path))
    venv.save(str(vecnormalize_path(path)))
    print(f"checkpoint {path}", flush=True)
    return path


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--total-steps", type=positive_int, required=True, help="total env steps (resumed runs count on)")
    p.add_argument("--run-dir", default="runs/locomotion")
    p.add_argument("--checkpoint-every", type=positive_int, default=500_000)
    p.add_argument("--seed", type=non_negative_int, default=0)
    p.add_argument("--threads", type=positive_int, default=1)
    p.add_argument("--episode-seconds", type=positive_float, default=10.0)
    p.add_argument("--n-envs", type=positive_int, default=None)
    p.add_argument("--n-steps", type=positive_int, default=None)
    p.add_argument("--batch-size", type=positive_int, default=None)
    p.add_argument("--learning-rate", type=positive_float, default=None)
    p.add_argument("--task-physics-prob", type=float, default=None,
                   help="share of episodes on the task envs' physics (dt 0.002, elliptic, impratio 100)")
    p.add_argument("--command-period", type=positive_float, default=None,
                   help="s between command resamples (each may also move the arm to a new pose)")
    p.add_argument("--export", default=None, help="write the numpy .npz policy here when done")
    p.add_argument("--overwrite", action="store_true", help="let --export replace an existing file")
    args = p.parse_args(argv)
    train(args.total_steps, args.run_dir, checkpoint_every=args.checkpoint_every, seed=args.seed,
          threads=args.threads, episode_seconds=args.episode_seconds, export_to=args.export,
          overwrite_export=args.overwrite, n_envs=args.n_envs,
          n_steps=args.n_steps, batch_size=args.batch_size, learning_rate=args.learning_rate,
          task_physics_prob=args.task_physics_prob, command_period=args.command_period)


if __name__ == "__main__":
    main()
