"""How a camera frame is read from an env: our tasks' observations, or any MuJoCo env rendered directly.

An adapter gives the scene-graph wrapper one `CameraFrame` per step, plus what the perception stack needs to
know about the env (its instruction, object vocabulary and instance names). Construct-time checks say what is
missing instead of failing later.

- `SgBenchAdapter`: sg_bench envs (``{cam}_rgb/_depth/_segmentation/_intrinsics/_extrinsics`` in the obs).
- `MujocoAdapter`: any env with ``unwrapped.model``/``unwrapped.data`` (gymnasium's MuJoCo envs) or a dm_control
  ``unwrapped.physics`` (dm_control suite, shimmy): renders RGB-D + segmentation from a named model camera.
  Instances are bodies; their names come from the model.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field

import gymnasium as gym
import mujoco
import numpy as np

from sg_bench.envs.rendering import CameraRenderer, camera_intrinsics


@dataclass
class CameraFrame:
    """One camera's view. Shapes: rgb (H, W, 3) uint8, depth (H, W) float32 m, segmentation (H, W) int32."""

    rgb: np.ndarray
    depth: np.ndarray
    intrinsics: np.ndarray
    extrinsics: np.ndarray
    max_depth: float
    segmentation: np.ndarray | None = None
    """Instance ids (0 = background), when the source has them (simulators)."""
    instance_names: dict[int, str] = field(default_factory=dict)


class SgBenchAdapter:
    """Reads camera `camera` of an sg_bench env from its observations."""

    def __init__(self, env: gym.Env, camera: str | None = None):
        base = env.unwrapped
        cams = getattr(base, "camera_names", ())
        camera = camera or (cams[0] if cams else "")
        keys = [f"{camera}_{k}" for k in ("rgb", "depth", "segmentation", "intrinsics", "extrinsics")]
        space = env.observation_space
        missing = [k for k in keys if not isinstance(space, gym.spaces.Dict) or k not in space.spaces]
        if missing:
            hint = " (obs_mode='state' renders no camera; use obs_mode='rgbd')" if getattr(base, "obs_mode", "") == "state" else ""
            raise ValueError(f"the env's observations lack {missing} for camera {camera!r}{hint}; "
                             f"cameras: {list(cams)}")
        self.camera = camera
        self.instruction = base.instruction
        self.vocabulary = dict(base.vocabulary)
        self.instance_names = dict(base.object_names)
        self.max_depth = float(space[f"{camera}_depth"].high.max())
        self.image_shape = space[f"{camera}_rgb"].shape

    def read(self, env: gym.Env, obs: dict) -> CameraFrame:
        c = self.camera
        return CameraFrame(obs[f"{c}_rgb"], obs[f"{c}_depth"], obs[f"{c}_intrinsics"], obs[f"{c}_extrinsics"],
                           self.max_depth, obs[f"{c}_segmentation"], self.instance_names)


def _model_and_data(env: gym.Env) -> tuple[mujoco.MjModel, mujoco.MjData]:
    base = env.unwrapped
    if isinstance(getattr(base, "model", None), mujoco.MjModel) and isinstance(getattr(base, "data", None), mujoco.MjData):
        return base.model, base.data
    physics = getattr(base, "physics", None) or getattr(getattr(base, "_env", None), "physics", None)
    if physics is not None:  # dm_control (directly or through shimmy)
        return physics.model.ptr, physics.data.ptr
    raise ValueError(
        f"{type(base).__name__} exposes no MuJoCo model: the scene-graph wrapper needs `unwrapped.model` and "
        "`unwrapped.data` (gymnasium MuJoCo envs) or a dm_control `unwrapped.physics`"
    )


def name_words(name: str) -> tuple[str, ...]:
    """Words of a model name: ``"target_ball2"`` -> ``("target ball", "target", "ball")``."""
    words = [w for w in re.split(r"[^a-zA-Z]+", re.sub(r"([a-z])([A-Z])", r"\1 \2", name).lower()) if w]
    return tuple(dict.fromkeys([" ".join(words), *words]))


class MujocoAdapter:
    """Renders a camera of any MuJoCo-backed env; instances are the model's named bodies.

    Args:
        camera: a camera name in the model, or ``"free"`` for MuJoCo's default free camera (many gymnasium
            envs define no camera), optionally ``"free:azimuth,elevation,distance"`` to aim it.
        instruction: the task description (third-party envs carry none).
        image_size: rendered (height, width) or an int.
    """

    def __init__(self, env: gym.Env, camera: str, instruction: str, image_size: int | tuple[int, int] = 128):
        model, _ = _model_and_data(env)
        cams = [model.camera(i).name for i in range(model.ncam)]
        if not instruction:
            raise ValueError("a third-party env has no instruction: pass instruction='...' to the wrapper")
        self.camera, self.instruction = camera, instruction
        if camera.startswith("free"):
            self.cam_id = mujoco.MjvCamera()
            mujoco.mjv_defaultFreeCamera(model, self.cam_id)
            if ":" in camera:
                try:
                    az, el, dist = (float(v) for v in camera.split(":", 1)[1].split(","))
                except ValueError:
                    raise ValueError(f"camera={camera!r}: write 'free:azimuth,elevation,distance'") from None
                self.cam_id.azimuth, self.cam_id.elevation, self.cam_id.distance = az, el, dist
            self._fovy = float(model.vis.global_.fovy)
        elif camera in cams:
            self.cam_id = cams.index(camera)
            self._fovy = float(model.cam_fovy[self.cam_id])
        else:
            raise ValueError(f"camera {camera!r} is not in {type(env.unwrapped).__name__}'s model; cameras: {cams} "
                             "or 'free'")
        h, w = (image_size, image_size) if np.isscalar(image_size) else image_size
        self.image_shape = (h, w, 3)
        body_of_geom = model.geom_bodyid.astype(np.int32)
        self.instance_names = {b: model.body(b).name for b in range(1, model.nbody) if model.body(b).name}
        self.vocabulary = {name: name_words(name) for name in self.instance_names.values()}
        self._geom_instance = np.where(np.isin(body_of_geom, list(self.instance_names)), body_of_geom, 0)
        self._renderer: CameraRenderer | None = None
        self._size = (h, w)
        self.max_depth = float(model.vis.map.zfar * model.stat.extent)

    def read(self, env: gym.Env, obs) -> CameraFrame:
        model, data = _model_and_data(env)
        h, w = self._size
        if self._renderer is None:
            if model.vis.global_.offwidth < w or model.vis.global_.offheight < h:
                model.vis.global_.offwidth, model.vis.global_.offheight = max(w, 640), max(h, 480)
            self._renderer = CameraRenderer(model, w, h, self._geom_instance)
        frame = self._renderer.render(data, self.cam_id)
        k = camera_intrinsics(self._fovy, w, h)
        return CameraFrame(frame["rgb"], frame["depth"], k, self._renderer.scene_camera_extrinsics(), self.max_depth,
                           frame["segmentation"], self.instance_names)

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


def make_adapter(env: gym.Env, camera: str | None, instruction: str | None, image_size=128):
    """`SgBenchAdapter` for envs with sg_bench's contract (our tasks, or any env exposing ``camera_names``,
    ``instruction``, ``vocabulary``, ``object_names`` and the camera observation keys), `MujocoAdapter` for any
    other MuJoCo env."""
    base = env.unwrapped
    if all(hasattr(base, a) for a in ("camera_names", "instruction", "vocabulary", "object_names")):
        adapter = SgBenchAdapter(env, camera)
        if instruction:
            adapter.instruction = instruction
        return adapter
    if camera is None:
        raise ValueError(f"{type(env.unwrapped).__name__} is not an sg_bench env: name the camera to read "
                         "(camera='...')")
    return MujocoAdapter(env, camera, instruction or "", image_size)
