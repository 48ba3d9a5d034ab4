"""Export an SB3 PPO checkpoint + its VecNormalize stats to the small numpy ``.npz`` policy file.

    python -m sg_bench.locomotion.export --run-dir runs/locomotion            # latest checkpoint
    python -m sg_bench.locomotion.export --checkpoint runs/locomotion/checkpoints/ppo_000001000000.zip

writes `sg_bench.envs.robots.spot.LEARNED_POLICY` (the file the learned base controller loads) unless
``--out`` says otherwise. The file also carries the checkpoint's name and the run's ``stages.jsonl`` (each
training start's settings), so a shipped policy says how it was trained (`LocomotionPolicy.training_stages`).
Needs the ``locomotion`` extra (stable-baselines3).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from sg_bench.envs.robots.spot import LEARNED_POLICY
from sg_bench.locomotion.env import ACTION_CLIP, ACTION_SCALE, OBS_DIM, POLICY_DT


def policy_arrays(model, obs_rms_mean, obs_rms_var, clip_obs: float, epsilon: float) -> dict[str, np.ndarray]:
    """The npz content of an SB3 PPO MlpPolicy (actor MLP + action_net) and observation stats."""
    from torch import nn

    policy = model.policy
    layers = [m for m in policy.mlp_extractor.policy_net if isinstance(m, nn.Linear)] + [policy.action_net]
    acts = {type(m) for m in policy.mlp_extractor.policy_net if not isinstance(m, nn.Linear)}
    names = {nn.ELU: "elu", nn.Tanh: "tanh", nn.ReLU: "relu"}
    if len(acts) != 1 or next(iter(acts)) not in names:
        raise ValueError(f"unsupported actor activations {acts}")
    out = {
        "obs_mean": np.asarray(obs_rms_mean, dtype=np.float32),
        "obs_var": np.asarray(obs_rms_var, dtype=np.float32),
        "clip_obs": np.float32(clip_obs),
        "epsilon": np.float32(epsilon),
        "n_layers": np.int64(len(layers)),
        "activation": np.array(names[next(iter(acts))]),
        "action_clip": np.float32(ACTION_CLIP),
        "action_scale": np.float32(ACTION_SCALE),
        "policy_dt": np.float32(POLICY_DT),
        "obs_dim": np.int64(OBS_DIM),
        "num_timesteps": np.int64(model.num_timesteps),
    }
    for i, layer in enumerate(layers):
        out[f"w{i}"] = layer.weight.detach().cpu().numpy().astype(np.float32)
        out[f"b{i}"] = layer.bias.detach().cpu().numpy().astype(np.float32)
    return out


def export(checkpoint: str | Path, vecnormalize: str | Path, out: str | Path = LEARNED_POLICY) -> Path:
    import pickle

    from stable_baselines3 import PPO

    model = PPO.load(str(checkpoint), device="cpu")
    with open(vecnormalize, "rb") as f:
        vn = pickle.load(f)
    arrays = policy_arrays(model, vn.obs_rms.mean, vn.obs_rms.var, vn.clip_obs, vn.epsilon)
    stages = Path(checkpoint).parent.parent / "stages.jsonl"  # the run's training history (train.log_stage)
    if stages.exists():
        arrays["training_stages"] = np.array(stages.read_text())
    arrays["checkpoint"] = np.array(Path(checkpoint).name)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(out, **arrays)
    return out


def main(argv=None) -> None:
    from sg_bench.locomotion.train import latest_checkpoint, vecnormalize_path

    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--run-dir", default="runs/locomotion")
    p.add_argument("--checkpoint", default=None, help="a ppo_*.zip (default: the run's latest)")
    p.add_argument("--out", default=str(LEARNED_POLICY))
    args = p.parse_args(argv)
    ckpt = Path(args.checkpoint) if args.checkpoint else latest_checkpoint(Path(args.run_dir))
    if ckpt is None:
        raise SystemExit(f"no checkpoint in {args.run_dir}/checkpoints")
    out = export(ckpt, vecnormalize_path(ckpt), args.out)
    print(f"exported {ckpt} -> {out} ({out.stat().st_size / 1024:.1f} KiB)")


if __name__ == "__main__":
    main()
