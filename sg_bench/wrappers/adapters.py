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

import gymnasium as gym
import mujoco
import numpy as np

from sg_bench.envs.rendering import CameraRenderer, camera_intrinsics
from sg_bench.errors import ConfigError
from sg_bench.wrappers.perception.frame import CameraFrame

__all__ = ["CameraFrame", "MujocoAdapter", "SgBenchAdapter", "make_adapter", "name_words"]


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
            state = getattr(base, "obs_mode", "") == "state"
            hint = " (obs_mode='state' renders no camera; use obs_mode='rgbd')" if state else ""
            raise ConfigError(f"the env's observations lack {missing} for camera {camera!r}{hint}; "
                              f"cameras: {list(cams)}")
        self.camera = camera
        self.instruction = base.instruction
        self.vocabulary = dict(base.vocabulary)
        self.instance_names = dict(base.object_names)
        self.max_depth = float(space[f"{camera}_depth"].high.max())
        self.image_shape = space[f"{camera}_rgb"].shape

    def new_episode(self) -> None:
        """Nothing to prepare: the env renders its own camera."""

    def read(self, env: gym.Env, obs: dict) -> CameraFrame:
        c = self.camera
        return CameraFrame(obs[f"{c}_rgb"], obs[f"{c}_depth"], obs[f"{c}_intrinsics"], obs[f"{c}_extrinsics"],
                           self.max_depth, obs[f"{c}_segmentation"], self.instance_names)


def _model_and_data(env: gym.Env) -> tuple[mujoco.MjModel, mujoco.MjData]:
    base = env.unwrapped
    if isinstance(getattr(base, "model", None), mujoco.MjModel) and \
            isinstance(getattr(base, "data", None), mujoco.MjData):
        return base.model, base.data
    physics = getattr(base, "physics", None) or getattr(getattr(base, "_env", None), "physics", None)
    if physics is not None:  # dm_control (directly or through shimmy)
        return physics.model.ptr, physics.data.ptr
    raise ConfigError(
        f"{type(base).__name__} exposes no MuJoCo model: the scene-graph wrapper needs `unwrapped.model` and "
        "`unwrapped.data` (gymnasium MuJoCo envs) or a dm_control `unwrapped.physics`"
    )


def name_words(name: str) -> tuple[str, ...]:
    """Synonyms of a model name: the whole name, then its words (numbers stay in the whole name only):
    ``"target_ball2"`` -> ``("target ball 2", "target", "ball")``, ``"aux_1"`` -> ``("aux 1", "aux")``."""
    spaced = re.sub(r"([a-z])([A-Z])|([a-zA-Z])([0-9])|([0-9])([a-zA-Z])", r"\1\3\5 \2\4\6", name).lower()
    tokens = [w for w in re.split(r"[^a-z0-9]+", spaced) if w]
    words = [w for w in tokens if not w.isdigit()]
    return tuple(dict.fromkeys([" ".join(tokens), *words]))


class MujocoAdapter:
    """Renders a camera of any MuJoCo-backed env; instances are the model's named bodies.

    Args:
        camera: a camera name in the model; ``"free"``: MuJoCo's free camera (many gymnasium envs define no
            camera) at the model's default azimuth and elevation, aimed at the scene and moved back until the
            sphere holding every body tree's reach about its root (the world body's floor and walls excluded)
            fills the view, fitted at each episode's first frame; ``"free:azimuth,elevation,distance"`` (degrees,
            degrees, metres) aims it at the model's centre (``model.stat.center``);
            ``"free:azimuth,elevation,distance,x,y,z"`` at the point x, y, z.
        instruction: the task description (third-party envs carry none).
        image_size: rendered (height, width) or an int.
    """

    FIT_MARGIN = 1.1
    """The fitted free camera leaves this much room around the scene's bounding sphere."""

    def __init__(self, env: gym.Env, camera: str, instruction: str, image_size: int | tuple[int, int] = 128):
        model, _ = _model_and_data(env)
        cams = [model.camera(i).name for i in range(model.ncam)]
        if not instruction:
            raise ConfigError("a third-party env has no instruction: pass instruction='...' to the wrapper")
        self.camera, self.instruction = camera, instruction
        self._fit = False
        if camera == "free" or camera.startswith("free:"):
            self.cam_id = mujoco.MjvCamera()
            mujoco.mjv_defaultFreeCamera(model, self.cam_id)
            if camera == "free":
                self._fit = True
            else:
                try:
                    values = [float(v) for v in camera.split(":", 1)[1].split(",")]
                    if len(values) not in (3, 6):
                        raise ValueError
                except ValueError:
                    raise ConfigError(f"camera={camera!r}: write 'free', 'free:azimuth,elevation,distance' or "
                                      "'free:azimuth,elevation,distance,x,y,z' (degrees, metres)") from None
                self.cam_id.azimuth, self.cam_id.elevation, self.cam_id.distance = values[:3]
                if len(values) == 6:
                    self.cam_id.lookat[:] = values[3:]
            self._fovy = float(model.vis.global_.fovy)
        elif camera in cams:
            self.cam_id = cams.index(camera)
            self._fovy = float(model.cam_fovy[self.cam_id])
        else:
            raise ConfigError(f"camera {camera!r} is not in {type(env.unwrapped).__name__}'s model; cameras: {cams} "
                              "or 'free' (or 'free:azimuth,elevation,distance')")
        h, w = (image_size, image_size) if np.isscalar(image_size) else image_size
        self.image_shape = (h, w, 3)
        body_of_geom = model.geom_bodyid.astype(np.int32)
        self.instance_names = {b: model.body(b).name for b in range(1, model.nbody) if model.body(b).name}
        self.vocabulary = {name: name_words(name) for name in self.instance_names.values()}
        self._geom_instance = np.where(np.isin(body_of_geom, list(self.instance_names)), body_of_geom, 0)
        shown = np.array(mujoco.MjvOption().geomgroup, bool)
        self._fit_geoms = np.flatnonzero((body_of_geom > 0) & (model.geom_type != mujoco.mjtGeom.mjGEOM_PLANE)
                                         & (model.geom_rgba[:, 3] > 0)
                                         & shown[np.clip(model.geom_group, 0, len(shown) - 1)])
        self._renderer: CameraRenderer | None = None
        self._size = (h, w)
        self.max_depth = float(model.vis.map.zfar * model.stat.extent)
        self._refit = self._fit

    def new_episode(self) -> None:
        """A fitted free camera is aimed again at the next frame (the scene of the new episode)."""
        self._refit = self._fit

    def _fit_free_camera(self, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        """Aim at the sphere holding every kinematic tree's reach: for each root body (a child of the world),
        the sphere about it that holds its subtree's geoms, so an arm swinging about its base stays in view."""
        geoms = self._fit_geoms
        if not len(geoms):
            return  # nothing but the world: MuJoCo's default view
        roots = model.body_rootid[model.geom_bodyid[geoms]]
        reach = np.linalg.norm(data.geom_xpos[geoms] - data.xpos[roots], axis=1) + model.geom_rbound[geoms]
        ids = np.unique(roots)
        centres = data.xpos[ids]
        radii = np.array([reach[roots == r].max() for r in ids])
        lo, hi = (centres - radii[:, None]).min(axis=0), (centres + radii[:, None]).max(axis=0)
        centre = (lo + hi) / 2
        radius = float(np.max(np.linalg.norm(centres - centre, axis=1) + radii))
        half_fov = np.deg2rad(self._fovy) / 2 * min(1.0, self._size[1] / self._size[0])
        self.cam_id.lookat[:] = centre
        self.cam_id.distance = self.FIT_MARGIN * max(radius, 1e-3) / np.sin(half_fov)
        self._refit = False

    def read(self, env: gym.Env, obs) -> CameraFrame:
        model, data = _model_and_data(env)
        h, w = self._size
        if self._renderer is None:
            if model.vis.global_.offwidth < w or model.vis.global_.offheight < h:
                model.vis.global_.offwidth, model.vis.global_.offheight = max(w, 640), max(h, 480)
            self._renderer = CameraRenderer(model, w, h, self._geom_instance)
        if self._refit:
            self._fit_free_camera(model, data)
        frame = self._renderer.render(data, self.cam_id)
        k = camera_intrinsics(self._fovy, w, h)
        return CameraFrame(frame["rgb"], frame["depth"], k, self._renderer.scene_camera_extrinsics(), self.max_depth,
                           frame["segmentation"], self.instance_names)

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


DEFAULT_IMAGE_SIZE = 128
"""What `MujocoAdapter` renders when no image size is given."""


def _hw(image_size: int | tuple[int, int]) -> tuple[int, int]:
    return (int(image_size), int(image_size)) if np.isscalar(image_size) else tuple(int(v) for v in image_size)


def is_sg_bench_env(env: gym.Env) -> bool:
    """Whether `env` follows sg_bench's camera contract (our tasks, or any env exposing ``camera_names``,
    ``instruction``, ``vocabulary``, ``object_names`` and the camera observation keys)."""
    return all(hasattr(env.unwrapped, a) for a in ("camera_names", "instruction", "vocabulary", "object_names"))


def make_adapter(env: gym.Env, camera: str | None, instruction: str | None,
                 image_size: int | tuple[int, int] | None = None):
    """`SgBenchAdapter` for envs with sg_bench's contract, `MujocoAdapter` for any other MuJoCo env.

    `image_size` is what a third-party env is rendered at (default `DEFAULT_IMAGE_SIZE`); an sg_bench env
    renders its own images, so there it must be left out or match them."""
    if is_sg_bench_env(env):
        adapter = SgBenchAdapter(env, camera)
        if image_size is not None and _hw(image_size) != tuple(adapter.image_shape[:2]):
            raise ConfigError(
                f"image_size={image_size!r}, but {env.spec.id if env.spec else type(env.unwrapped).__name__} renders "
                f"camera {adapter.camera!r} at {adapter.image_shape[0]}x{adapter.image_shape[1]}: an sg_bench env "
                "renders its own images; pass image_size to gym.make(...) instead and leave it out of the wrapper"
            )
        if instruction:
            adapter.instruction = instruction
        return adapter
    if camera is None:
        raise ConfigError(f"{type(env.unwrapped).__name__} is not an sg_bench env: name the camera to read "
                          "(camera='...', e.g. camera='free')")
    return MujocoAdapter(env, camera, instruction or "", _hw(image_size or DEFAULT_IMAGE_SIZE))
