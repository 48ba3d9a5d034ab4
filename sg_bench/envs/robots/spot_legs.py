"""What Spot's learned legs need at run time: the policy's inputs and outputs (`SpotLegIO`) and its numpy
inference (`LocomotionPolicy`, from the exported ``.npz``). Shared by the task envs' ``"learned"`` base
controller and the locomotion training env (`sg_bench.locomotion`, which imports this module, never the reverse).

**Observation** (`OBS_DIM` = 54, `SpotLegIO.observation`): base linear velocity (body frame, 3), base angular
velocity (body frame, 3), gravity in the body frame (3), command (vx, vy, wz, 3), leg joint positions minus the
stance (12), leg joint velocities (12), the last action (12), arm joint positions (6).

**Action** (12): leg joint targets ``LEG_STANCE + ACTION_SCALE * clip(a, -ACTION_CLIP, ACTION_CLIP)``, every
`POLICY_DT` (50 Hz).

**Policy file** (written by `sg_bench.locomotion.export`): ``obs_mean``, ``obs_var``, ``epsilon``, ``clip_obs``
(VecNormalize statistics), ``w{i}``/``b{i}`` for ``n_layers`` linear layers with ``activation`` between them,
``action_clip``; metadata checked against this module: ``obs_dim``, ``policy_dt``, ``action_scale``; also
``num_timesteps`` and, where known, the ``checkpoint`` name and ``training_stages`` (the run's
``stages.jsonl``: the settings of each training start).
"""

from __future__ import annotations

import json
import zipfile
import zlib
from pathlib import Path

import mujoco
import numpy as np

from sg_bench.envs.robots.spot import ARM_JOINTS, LEG_JOINTS, LEG_STANCE
from sg_bench.errors import CorruptFileError, MissingFileError

POLICY_DT = 0.02
ACTION_SCALE = 0.3
ACTION_CLIP = 2.0
OBS_DIM = 54
ACTION_DIM = 12
SHIPPED_POLICY = Path(__file__).resolve().parent / "assets" / "spot_locomotion.npz"
"""The policy the ``"learned"`` base loads unless the env gets ``locomotion_policy=PATH``."""

ACTIVATIONS = {
    "elu": lambda x: np.where(x > 0, x, np.expm1(np.minimum(x, 0.0))),
    "tanh": np.tanh,
    "relu": lambda x: np.maximum(x, 0.0),
}
_REQUIRED = ("obs_mean", "obs_var", "epsilon", "clip_obs", "action_clip", "activation", "n_layers")
_HOW_TO_MAKE = ("train one with `python -m sg_bench.locomotion.train --total-steps 30000000 --run-dir "
                "runs/locomotion` and export it with `python -m sg_bench.locomotion.export --run-dir runs/locomotion "
                "--out runs/locomotion/policy.npz` (see the README)")


class SpotLegIO:
    """Observation and leg targets of the locomotion policy on a model holding Spot (any prefix)."""

    def __init__(self, model: mujoco.MjModel, prefix: str = "spot/"):
        free = model.joint(prefix + "freejoint").id
        self.root_qpos = model.jnt_qposadr[free]
        self.root_dof = model.jnt_dofadr[free]
        leg_ids = [model.joint(prefix + j).id for j in LEG_JOINTS]
        self.leg_qpos = model.jnt_qposadr[leg_ids]
        self.leg_dof = model.jnt_dofadr[leg_ids]
        self.leg_act = np.array([model.actuator(prefix + j).id for j in LEG_JOINTS])
        arm_ids = [model.joint(prefix + j).id for j in ARM_JOINTS]
        self.arm_qpos = model.jnt_qposadr[arm_ids]
        self.arm_act = np.array([model.actuator(prefix + j).id for j in ARM_JOINTS])
        self.decimation = max(1, round(POLICY_DT / model.opt.timestep))

    def rotation(self, data: mujoco.MjData) -> np.ndarray:
        """World-from-body rotation of the base."""
        mat = np.empty(9)
        mujoco.mju_quat2Mat(mat, data.qpos[self.root_qpos + 3: self.root_qpos + 7])
        return mat.reshape(3, 3)

    def base_velocity(self, data: mujoco.MjData, rot: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Body-frame linear and angular velocity (the free joint's angular velocity is already local)."""
        rot = self.rotation(data) if rot is None else rot
        lin = rot.T @ data.qvel[self.root_dof: self.root_dof + 3]
        return lin, data.qvel[self.root_dof + 3: self.root_dof + 6].copy()

    def observation(self, data: mujoco.MjData, command: np.ndarray, last_action: np.ndarray,
                    rot: np.ndarray | None = None) -> np.ndarray:
        rot = self.rotation(data) if rot is None else rot
        lin, ang = self.base_velocity(data, rot)
        gravity = -rot[2]  # rot.T @ (0, 0, -1)
        return np.concatenate([lin, ang, gravity, command, data.qpos[self.leg_qpos] - LEG_STANCE,
                               data.qvel[self.leg_dof], last_action, data.qpos[self.arm_qpos]]).astype(np.float32)

    @staticmethod
    def targets(action: np.ndarray) -> np.ndarray:
        return LEG_STANCE + ACTION_SCALE * np.clip(action, -ACTION_CLIP, ACTION_CLIP)


class LocomotionPolicy:
    """obs (54,) -> deterministic action (12,), from an exported ``.npz``.

    Raises `MissingFileError` when `path` does not exist and `CorruptFileError` when it is not a readable policy
    file or does not fit `SpotLegIO` (observation size, action size, policy rate, action scale).
    """

    def __init__(self, path: str | Path):
        path = Path(path)
        if not path.is_file():
            raise MissingFileError(f"no Spot locomotion policy at {path}: {_HOW_TO_MAKE}; or use "
                                   "base_controller='holonomic'")
        try:
            with np.load(path, allow_pickle=False) as f:
                arrays = {k: f[k] for k in f.files}
        except (OSError, ValueError, EOFError, zipfile.BadZipFile, zlib.error) as exc:
            raise CorruptFileError(f"{path} is not a readable .npz locomotion policy ({exc}); {_HOW_TO_MAKE}") from exc
        self.path = path
        self._check(arrays)
        self.obs_mean = arrays["obs_mean"].astype(np.float64)
        self.obs_std = np.sqrt(arrays["obs_var"].astype(np.float64) + float(arrays["epsilon"]))
        self.clip_obs = float(arrays["clip_obs"])
        self.action_clip = float(arrays["action_clip"])
        self.activation = str(arrays["activation"])
        n = int(arrays["n_layers"])
        self.weights = [arrays[f"w{i}"].astype(np.float64) for i in range(n)]
        self.biases = [arrays[f"b{i}"].astype(np.float64) for i in range(n)]
        self.meta = {k: arrays[k].item() for k in ("obs_dim", "policy_dt", "action_scale", "num_timesteps",
                                                   "checkpoint") if k in arrays}
        stages = str(arrays["training_stages"]) if "training_stages" in arrays else ""
        self._act = ACTIVATIONS[self.activation]
        self.training_stages = [json.loads(line) for line in stages.splitlines() if line.strip()]

    def _check(self, a: dict[str, np.ndarray]) -> None:
        problems = [f"no {k!r}" for k in _REQUIRED if k not in a]
        if not problems:
            n = int(a["n_layers"])
            problems += [f"no {k!r}" for i in range(n) for k in (f"w{i}", f"b{i}") if k not in a]
            if str(a["activation"]) not in ACTIVATIONS:
                problems.append(f"activation {str(a['activation'])!r} is not one of {sorted(ACTIVATIONS)}")
        if not problems:
            if a["obs_mean"].shape != (OBS_DIM,) or a["obs_var"].shape != (OBS_DIM,):
                problems.append(f"observation statistics of shape {a['obs_mean'].shape}, expected ({OBS_DIM},)")
            width = OBS_DIM
            for i in range(n):
                w, b = a[f"w{i}"], a[f"b{i}"]
                if w.ndim != 2 or w.shape[1] != width or b.shape != (w.shape[0],):
                    problems.append(f"layer {i} has weights {w.shape} and bias {b.shape}, expected (*, {width})")
                    break
                width = w.shape[0]
            else:
                if width != ACTION_DIM:
                    problems.append(f"the last layer gives {width} actions, expected {ACTION_DIM}")
            for key, want in (("obs_dim", OBS_DIM), ("policy_dt", POLICY_DT), ("action_scale", ACTION_SCALE)):
                if key in a and not np.isclose(float(a[key]), want):
                    problems.append(f"{key} {float(a[key]):g}, this code uses {want:g}")
        if problems:
            raise CorruptFileError(f"{self.path} is not a locomotion policy this code can run: "
                                   f"{'; '.join(problems)}; {_HOW_TO_MAKE}")

    def normalize(self, obs: np.ndarray) -> np.ndarray:
        return np.clip((np.asarray(obs, dtype=np.float64) - self.obs_mean) / self.obs_std, -self.clip_obs,
                       self.clip_obs)

    def act_normalized(self, obs_norm: np.ndarray) -> np.ndarray:
        h = np.asarray(obs_norm, dtype=np.float64)
        last = len(self.weights) - 1
        for i, (w, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            h = h @ w.T + b
            if i < last:
                h = self._act(h)
        return np.clip(h, -self.action_clip, self.action_clip)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return self.act_normalized(self.normalize(obs))
