"""Export an SB3 PPO checkpoint + its VecNormalize stats to the small numpy ``.npz`` policy file.

    python -m sg_bench.locomotion.export --run-dir runs/locomotion --out runs/locomotion/policy.npz
    python -m sg_bench.locomotion.export --checkpoint runs/locomotion/checkpoints/ppo_000001000000.zip --out p.npz

Writes where ``--out`` says; an existing file is kept unless ``--overwrite`` is given, and the policy that ships
with sg_bench (`SHIPPED_POLICY`) is replaced only that way. Run a task with an exported file through the env
kwarg ``locomotion_policy=PATH`` (``sg-bench rollout --env ThrowTrash-v0 --kwarg base_controller=learned
--kwarg locomotion_policy=runs/locomotion/policy.npz``). The file also carries the checkpoint's name and the
run's ``stages.jsonl`` (each training start's settings), so a policy says how it was trained
(`LocomotionPolicy.training_stages`). Needs the ``locomotion`` extra (stable-baselines3).
"""

from __future__ import annotations

import argparse
import pickle
from pathlib import Path

import numpy as np

from sg_bench.envs.robots.spot_legs import ACTION_CLIP, ACTION_SCALE, OBS_DIM, POLICY_DT, SHIPPED_POLICY
from sg_bench.errors import MissingFileError, SgBenchError
from sg_bench.locomotion.checkpoints import latest_checkpoint, vecnormalize_path


class OutputExistsError(SgBenchError, FileExistsError):
    """The export target exists and ``overwrite`` was not given."""


def check_output(out: str | Path, overwrite: bool = False) -> Path:
    """`out` as a Path, if writing there is allowed: a new file, or an existing one with `overwrite`."""
    out = Path(out)
    if out.exists() and not overwrite:
        what = ("is the locomotion policy that ships with sg_bench (what base_controller='learned' loads by "
                "default)" if out.resolve() == SHIPPED_POLICY else "exists")
        raise OutputExistsError(f"{out} {what}; pass --overwrite (overwrite=True) to replace it, or choose "
                                "another --out")
    return out


def policy_arrays(model, obs_rms_mean, obs_rms_var, clip_obs: float, epsilon: float) -> dict[str, np.ndarray]:
    """The npz content of an SB3 PPO MlpPolicy (actor MLP + action_net) and observation stats."""
    from torch import nn  # the locomotion extra: torch only when exporting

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


def export(checkpoint: str | Path, vecnormalize: str | Path, out: str | Path, *, overwrite: bool = False) -> Path:
    """Write the numpy policy of `checkpoint` (with its `vecnormalize` stats) to `out` (see `check_output`)."""
    from stable_baselines3 import PPO  # the locomotion extra

    out = check_output(out, overwrite)
    model = PPO.load(str(checkpoint), device="cpu")
    with open(vecnormalize, "rb") as f:
        vn = pickle.load(f)
    arrays = policy_arrays(model, vn.obs_rms.mean, vn.obs_rms.var, vn.clip_obs, vn.epsilon)
    stages = Path(checkpoint).parent.parent / "stages.jsonl"  # the run's training history (train.log_stage)
    if stages.exists():
        arrays["training_stages"] = np.array(stages.read_text())
    arrays["checkpoint"] = np.array(Path(checkpoint).name)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".tmp.npz")  # a killed export leaves the old file whole
    np.savez_compressed(tmp, **arrays)
    tmp.replace(out)
    return out


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--run-dir", default="runs/locomotion")
    p.add_argument("--checkpoint", default=None, help="a ppo_*.zip (default: the run's latest)")
    p.add_argument("--out", required=True, help="the .npz to write (e.g. runs/locomotion/policy.npz)")
    p.add_argument("--overwrite", action="store_true", help="replace --out if it exists (the shipped policy too)")
    args = p.parse_args(argv)
    try:
        check_output(args.out, args.overwrite)  # before loading anything
        ckpt = Path(args.checkpoint) if args.checkpoint else latest_checkpoint(Path(args.run_dir))
        if ckpt is None or not ckpt.exists():
            raise MissingFileError(f"no checkpoint {'in ' + args.run_dir + '/checkpoints' if ckpt is None else ckpt}: "
                                   "train one with `python -m sg_bench.locomotion.train`, or name it with --checkpoint")
        out = export(ckpt, vecnormalize_path(ckpt), args.out, overwrite=args.overwrite)
    except SgBenchError as exc:
        raise SystemExit(f"sg_bench.locomotion.export: error: {exc}") from None
    print(f"exported {ckpt} -> {out} ({out.stat().st_size / 1024:.1f} KiB)")


if __name__ == "__main__":
    main()
