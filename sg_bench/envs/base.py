"""The shared MuJoCo task env: scene assembly, cameras, observations and subtask bookkeeping.

A task subclasses `MujocoTaskEnv` (usually through a suite base such as `TabletopEnv`) and fills in hooks:

- ``_build(spec)``: add the task's bodies to the MjSpec and call ``self._add_object(body_name)`` for every
  task object (object ids are 1, 2, ... in that order and never change within an env);
- ``_initialize_episode()``: place everything, drawing all randomness from ``self.np_random``;
- ``_apply_action(action)``: write controls for one control period;
- ``_evaluate()``: the current (unlatched) value of each subtask predicate, in ``subtask_names`` order;
- ``_proprio()`` and optionally ``_state_extras()``.

Contract (DESIGN.md section 4, v0):

- observations: a flat ``Dict``; for each camera ``{cam}_rgb`` (uint8 HxWx3), ``{cam}_depth`` (float32 HxW,
  metres), ``{cam}_segmentation`` (int32 HxW, task object ids, 0 = background/robot), ``{cam}_intrinsics``
  (3x3), ``{cam}_extrinsics`` (4x4 world-from-camera, OpenCV axes); ``proprio`` (float32). With
  ``obs_mode="state"`` nothing is rendered: ``proprio`` and ``state`` (privileged: object poses + extras).
- info on every step: ``is_success``, ``subtask_names``, ``subtask_success`` (latched bool array),
  ``subtasks_completed`` (how many subtasks are done in order); ``sim_unstable`` (True) on the step the
  physics diverged, which truncates the episode at the state before it (`MujocoTaskEnv._unstable_step`).
- ``scene_state()``: ground truth for experts, tests and oracle graphs.
"""

from __future__ import annotations

import inspect
import warnings
from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium import spaces

from sg_bench.envs.rendering import CameraRenderer, camera_extrinsics, camera_intrinsics, project_points
from sg_bench.errors import ConfigError, UnknownKwargError

OBS_MODES = ("rgbd", "state")
STEP_STATE = mujoco.mjtState.mjSTATE_INTEGRATION
"""What `step` saves before simulating, to put back when the physics goes unstable (`_unstable_step`)."""
INSTABILITY = (mujoco.mjtWarning.mjWARN_BADQPOS, mujoco.mjtWarning.mjWARN_BADQVEL, mujoco.mjtWarning.mjWARN_BADQACC)
"""MuJoCo's warnings for a non-finite or huge qpos / qvel / qacc, each followed by its reset of the whole state."""


def check_bool(name: str, value) -> bool:
    """`value` if it is a bool; a `ConfigError` otherwise (``"no"``, ``0`` or ``None`` are not booleans)."""
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    raise ConfigError(f"{name}={value!r} must be True or False (in JSON, --kwarg {name}=true or false)")



@dataclass(frozen=True)
class ObjectState:
    """What is known of one object: world position, orientation and task-specific state (what a task's
    ``guess_object`` returns, and what the experts' belief layer holds per object)."""

    pos: np.ndarray
    """(3,) world position of the object's body frame (the simulator's ``xpos``)."""
    quat: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0, 0.0]))
    """(4,) world orientation, w x y z."""
    extras: dict = field(default_factory=dict)
    """Task state beyond the pose, e.g. ``{"angle": 0.7}`` for a hinged door."""

class MujocoTaskEnv(gym.Env):
    """Base class of every sg_bench task.

    Args:
        obs_mode: ``"rgbd"`` (per-camera rgb, depth, segmentation, intrinsics, extrinsics + proprio) or
            ``"state"`` (no rendering; proprio + privileged state).
        image_size: camera image size, an int (square) or ``(height, width)``; 16 to 1024 pixels.
        render_mode: ``None`` or ``"rgb_array"`` (``render()`` returns the ``render_camera`` view); nothing else
            (offscreen rendering only), anything else is a `ConfigError` that lists the modes.
        render_camera: camera that ``render()`` shows; defaults to the suite's overview camera.
        terminate_on_success: end the episode (``terminated=True``) as soon as the task is solved (a bool; any
            other value is refused).
    """

    render_modes: tuple[str, ...] = ("rgb_array",)
    """What ``render_mode`` may be besides None: offscreen only (no window; there is no "human" mode)."""
    subtask_names: tuple[str, ...] = ()
    camera_names: tuple[str, ...] = ()
    camera_model_names: dict[str, str] = {}
    """Observation camera name -> camera name in the model, where they differ (e.g. ``"panda/wrist"``)."""
    overview_camera: str = ""
    instruction: str = ""
    """The natural-language task description (what the paper prompts the LLM with)."""
    vocabulary: dict[str, tuple[str, ...]] = {}
    """Object name -> synonyms, for entity extraction from the instruction."""
    control_hz: float = 15.0
    physics_timestep: float = 1.0 / 450.0

    def __init__(
        self,
        *,
        obs_mode: str = "rgbd",
        image_size: int | tuple[int, int] = 128,
        render_mode: str | None = None,
        render_camera: str | None = None,
        terminate_on_success: bool = True,
        **unknown,
    ):
        if unknown:
            raise UnknownKwargError(
                f"unknown kwarg(s) {sorted(unknown)} for {type(self).__name__}; allowed: {self.allowed_kwargs()}"
            )
        if obs_mode not in OBS_MODES:
            raise ConfigError(f"obs_mode={obs_mode!r} is not supported; choose one of {OBS_MODES}")
        if render_mode is not None and render_mode not in self.render_modes:
            raise ConfigError(
                f"render_mode={render_mode!r} is not supported; choose None or one of {list(self.render_modes)} "
                "(sg_bench renders offscreen only: there is no window; write videos with `sg-bench rollout` or "
                "`sg-bench view`)"
            )
        height, width = (image_size, image_size) if np.isscalar(image_size) else tuple(image_size)
        if not all(isinstance(v, (int, np.integer)) and not isinstance(v, (bool, np.bool_)) and 16 <= v <= 1024
                   for v in (height, width)):
            raise ConfigError(f"image_size={image_size!r} must be an int or (height, width) with values in [16, 1024]")
        self.obs_mode, self.render_mode = obs_mode, render_mode
        self.height, self.width = int(height), int(width)
        self.terminate_on_success = check_bool("terminate_on_success", terminate_on_success)

        self._object_bodies: list[str] = []
        spec = mujoco.MjSpec()
        spec.option.timestep = self.physics_timestep
        spec.visual.global_.offwidth = max(self.width, 640)
        spec.visual.global_.offheight = max(self.height, 480)
        self._build(spec)
        self.model = spec.compile()
        self.data = mujoco.MjData(self.model)
        self.n_substeps = int(round(1.0 / (self.control_hz * self.model.opt.timestep)))
        self._pre_step_state = np.empty(mujoco.mj_stateSize(self.model, STEP_STATE))
        self._setup()

        self._object_body_ids = np.array([self.model.body(n).id for n in self._object_bodies], dtype=int)
        self._geom_object_id = self._geom_to_object_table()
        self._object_geoms = [np.flatnonzero(self._geom_object_id == k + 1) for k in range(len(self._object_bodies))]
        self._cam_ids = {}
        for cam in self.camera_names:
            cid = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_CAMERA, self.camera_model_names.get(cam, cam))
            if cid < 0:
                raise ConfigError(f"camera {cam!r} is not in the model; cameras: {self._model_cameras()}")
            self._cam_ids[cam] = cid
        render_camera = render_camera or self.overview_camera or self.camera_names[0]
        if mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_CAMERA, render_camera) < 0:
            raise ConfigError(f"render_camera={render_camera!r} is not in the model; cameras: {self._model_cameras()}")
        self.render_camera = render_camera
        self._intrinsics = {
            cam: camera_intrinsics(self.model.cam_fovy[cid], self.width, self.height)
            for cam, cid in self._cam_ids.items()
        }
        self._renderer: CameraRenderer | None = None
        self._subtask_success = np.zeros(len(self.subtask_names), dtype=bool)
        self._last_obs: dict[str, np.ndarray] | None = None

        self.action_space = self._make_action_space()
        self.observation_space = self._make_observation_space()

    @property
    def metadata(self) -> dict[str, Any]:
        """Gymnasium's render metadata (``render_fps`` is the control rate).

        A property on purpose: `gymnasium.make` then passes every ``render_mode`` to the constructor, whose check
        names the modes that exist, instead of wrapping a "human" request in pygame's HumanRendering (which fails
        with a missing-pygame error on a headless machine).
        """
        return {"render_modes": list(self.render_modes), "render_fps": self.control_hz}

    @classmethod
    def allowed_kwargs(cls) -> list[str]:
        """Every keyword the env's constructors accept, along the class hierarchy."""
        names = set()
        for klass in cls.__mro__:
            init = klass.__dict__.get("__init__")
            if init is None:
                continue
            for p in inspect.signature(init).parameters.values():
                if p.kind is p.KEYWORD_ONLY:
                    names.add(p.name)
        return sorted(names)

    # ------------------------------------------------------------------ hooks
    def _build(self, spec: mujoco.MjSpec) -> None:
        raise NotImplementedError

    def _setup(self) -> None:
        """Called once after the model is compiled (controllers, cached ids)."""

    def _initialize_episode(self) -> None:
        raise NotImplementedError

    def _apply_action(self, action: np.ndarray) -> None:
        raise NotImplementedError

    def _evaluate(self) -> np.ndarray:
        raise NotImplementedError

    def _proprio_parts(self) -> list[tuple[str, np.ndarray]]:
        """The robot's proprioception as named parts, in order (``proprio`` is their concatenation)."""
        raise NotImplementedError

    def _proprio(self) -> np.ndarray:
        return np.concatenate([np.atleast_1d(np.asarray(v, dtype=np.float64)) for _, v in self._proprio_parts()])

    def proprio_parts(self) -> tuple[tuple[str, int], ...]:
        """(name, size) of each part of ``obs["proprio"]`` in order, e.g. Spot's ``("base_velocity", 3)``: what
        an agent's ``obs.proprio_drop`` names."""
        mujoco.mj_forward(self.model, self.data)
        try:
            parts = self._proprio_parts()
        except NotImplementedError:  # a suite that builds `_proprio` whole: one part
            return (("proprio", len(self._proprio())),)
        return tuple((name, int(np.size(v))) for name, v in parts)

    def _simulate(self) -> None:
        """Advance the physics by one control period (suites may interpolate controls over the substeps)."""
        mujoco.mj_step(self.model, self.data, nstep=self.n_substeps)

    def _make_action_space(self) -> spaces.Box:
        raise NotImplementedError

    def _state_extras(self) -> np.ndarray:
        """Task-specific privileged state appended to object poses in ``obs_mode="state"`` (e.g. a joint)."""
        return np.zeros(0)

    def _episode_info(self) -> dict[str, Any]:
        """Extra per-episode facts for info (e.g. which animal was drawn)."""
        return {}

    def holding(self, name: str) -> bool:
        """Whether the task object `name` is in the robot's gripper."""
        raise NotImplementedError

    def grip_position(self) -> np.ndarray:
        """(3,) world position of the gripper's grip point (between the jaws)."""
        raise NotImplementedError

    # ------------------------------------------------------------ scene setup
    def _add_object(self, body_name: str) -> int:
        """Declare a task object; returns its id (used in segmentation and scene_state)."""
        self._object_bodies.append(body_name)
        return len(self._object_bodies)

    @property
    def object_names(self) -> dict[int, str]:
        """Object id -> name of every task object (ids are stable for the life of the env)."""
        return {k + 1: name for k, name in enumerate(self._object_bodies)}

    def object_id(self, name: str) -> int:
        try:
            return self._object_bodies.index(name) + 1
        except ValueError:
            raise KeyError(f"no object {name!r}; objects: {self._object_bodies}") from None

    def _model_cameras(self) -> list[str]:
        return [self.model.camera(i).name for i in range(self.model.ncam)]

    def _geom_to_object_table(self) -> np.ndarray:
        body_object = np.zeros(self.model.nbody, dtype=np.int32)
        for k, bid in enumerate(self._object_body_ids):
            body_object[bid] = k + 1
        # Child bodies inherit their parent's object unless they are objects themselves.
        for b in range(1, self.model.nbody):
            if body_object[b] == 0:
                body_object[b] = body_object[self.model.body_parentid[b]]
        return body_object[self.model.geom_bodyid].astype(np.int32)

    def _set_free_pose(self, body: str, pos, yaw: float = 0.0) -> None:
        jid = self.model.body(body).jntadr[0]
        adr = self.model.jnt_qposadr[jid]
        self.data.qpos[adr : adr + 3] = pos
        self.data.qpos[adr + 3 : adr + 7] = [np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]
        self.data.qvel[self.model.jnt_dofadr[jid] : self.model.jnt_dofadr[jid] + 6] = 0.0

    def body_pos(self, name: str) -> np.ndarray:
        return self.data.body(name).xpos.copy()

    # ------------------------------------------------------------ gym API
    def _make_observation_space(self) -> spaces.Dict:
        h, w, far = self.height, self.width, np.float32(self.model.vis.map.zfar * self.model.stat.extent)
        n_obj = len(self._object_bodies)
        proprio_dim = self._proprio_dim()
        obs: dict[str, spaces.Space] = {}
        if self.obs_mode == "rgbd":
            for cam in self.camera_names:
                obs[f"{cam}_rgb"] = spaces.Box(0, 255, (h, w, 3), np.uint8)
                obs[f"{cam}_depth"] = spaces.Box(0.0, far, (h, w), np.float32)
                obs[f"{cam}_segmentation"] = spaces.Box(0, n_obj, (h, w), np.int32)
                obs[f"{cam}_intrinsics"] = spaces.Box(-np.inf, np.inf, (3, 3), np.float32)
                obs[f"{cam}_extrinsics"] = spaces.Box(-np.inf, np.inf, (4, 4), np.float32)
        else:
            state_dim = 7 * n_obj + len(self._state_extras())
            obs["state"] = spaces.Box(-np.inf, np.inf, (state_dim,), np.float32)
        obs["proprio"] = spaces.Box(-np.inf, np.inf, (proprio_dim,), np.float32)
        return spaces.Dict(obs)

    def _proprio_dim(self) -> int:
        mujoco.mj_forward(self.model, self.data)
        return len(self._proprio())

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if seed is not None and (isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0):
            raise ConfigError(f"seed={seed!r}: give a non-negative int (or None for a random one)")
        super().reset(seed=seed)
        mujoco.mj_resetData(self.model, self.data)
        self._initialize_episode()
        mujoco.mj_forward(self.model, self.data)
        self._subtask_success[:] = False
        self._update_subtasks()
        obs = self._get_obs()
        return obs, self._info()

    def step(self, action):
        action = self._check_action(action)
        m, d = self.model, self.data
        mujoco.mj_getState(m, d, self._pre_step_state, STEP_STATE)
        for w in INSTABILITY:
            d.warning[w].number = 0
        self._apply_action(action)
        self._simulate()
        unstable = [w for w in INSTABILITY if d.warning[w].number]
        if unstable:
            return self._unstable_step(unstable[0], int(d.warning[unstable[0]].lastinfo))
        # mj_step leaves positions, camera poses and contacts from before its last integration; recompute them
        # so observations, ground truth and re-rendering from a stored state all see the same qpos.
        mujoco.mj_forward(m, d)
        if not np.all(np.isfinite(d.qpos)):
            raise RuntimeError("the simulation diverged (non-finite qpos); please report the seed and actions")
        before = self.subtasks_completed
        self._update_subtasks()
        reward = float(self.subtasks_completed - before)
        obs = self._get_obs()
        info = self._info()
        terminated = bool(info["is_success"] and self.terminate_on_success)
        return obs, reward, terminated, False, info

    def _unstable_step(self, warning: mujoco.mjtWarning, dof: int):
        """MuJoCo found a non-finite or huge position, velocity or acceleration and reset the whole state to the
        model's defaults (its auto-reset). Going on would run the episode from that teleported state, so the state
        of before the step is put back and the episode is truncated with ``info["sim_unstable"]`` (subtasks are
        not updated)."""
        m, d = self.model, self.data
        mujoco.mj_setState(m, d, self._pre_step_state, STEP_STATE)
        mujoco.mj_forward(m, d)
        joint = m.joint(int(m.dof_jntid[dof])).name if 0 <= dof < m.nv else "?"
        quantity = warning.name[len("mjWARN_BAD"):].lower()
        warnings.warn(f"{type(self).__name__}: the physics went unstable (bad {quantity} at DOF {dof}, joint "
                      f"{joint!r}) and MuJoCo reset it; the episode is truncated at the state before that step "
                      "(info['sim_unstable'])", RuntimeWarning, stacklevel=3)
        info = self._info()
        info["sim_unstable"] = True
        return self._get_obs(), 0.0, False, True, info

    def _check_action(self, action) -> np.ndarray:
        """The action as float64, clipped to ``action_space`` (values outside it are clipped, as the action's
        description says); non-numeric, boolean or complex actions, a wrong shape and NaN/inf are refused."""
        raw = np.asarray(action)
        if raw.dtype.kind not in "iuf":
            raise ConfigError(f"action has dtype {raw.dtype} ({np.ravel(raw)[:4].tolist()}...): give an array of "
                              f"{self.action_space.shape[0]} real numbers ({self._action_doc()})")
        a = raw.astype(np.float64)
        if a.shape != self.action_space.shape:
            raise ConfigError(
                f"action has shape {a.shape}, expected {self.action_space.shape} ({self._action_doc()})"
            )
        if not np.all(np.isfinite(a)):
            bad = np.flatnonzero(~np.isfinite(a)).tolist()
            raise ConfigError(f"action has non-finite values (NaN or inf) at indices {bad}: {a.tolist()}")
        return np.clip(a, self.action_space.low, self.action_space.high)

    def _action_doc(self) -> str:
        return "see the env's action_space"

    def _update_subtasks(self) -> None:
        self._subtask_success |= np.asarray(self._evaluate(), dtype=bool)

    @property
    def subtasks_completed(self) -> int:
        done = self._subtask_success
        return int(len(done) if done.all() else np.argmin(done))

    def _info(self) -> dict[str, Any]:
        info = {
            "is_success": bool(self._subtask_success.all()),
            "subtask_names": self.subtask_names,
            "subtask_success": self._subtask_success.copy(),
            "subtasks_completed": self.subtasks_completed,
        }
        info.update(self._episode_info())
        return info

    # ---------------------------------------------------------- observations
    def _ensure_renderer(self) -> CameraRenderer:
        if self._renderer is None:
            self._renderer = CameraRenderer(self.model, self.width, self.height, self._geom_object_id)
            self._configure_renderer(self._renderer)
        return self._renderer

    def _configure_renderer(self, renderer: CameraRenderer) -> None:
        """Suites choose geom groups here (e.g. collision meshes for Spot)."""

    def _get_obs(self) -> dict[str, np.ndarray]:
        obs: dict[str, np.ndarray] = {}
        if self.obs_mode == "rgbd":
            renderer = self._ensure_renderer()
            for cam, cid in self._cam_ids.items():
                frame = renderer.render(self.data, cid)
                obs[f"{cam}_rgb"] = frame["rgb"]
                obs[f"{cam}_depth"] = frame["depth"]
                obs[f"{cam}_segmentation"] = frame["segmentation"]
                obs[f"{cam}_intrinsics"] = self._intrinsics[cam].astype(np.float32)
                obs[f"{cam}_extrinsics"] = camera_extrinsics(self.data, cid).astype(np.float32)
        else:
            obs["state"] = self._state_vector()
        obs["proprio"] = self._proprio().astype(np.float32)
        self._last_obs = obs
        return obs

    def _state_vector(self) -> np.ndarray:
        ids = self._object_body_ids
        poses = np.concatenate([self.data.xpos[ids], self.data.xquat[ids]], axis=1).ravel()
        return np.concatenate([poses, self._state_extras()]).astype(np.float32)

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        renderer = self._ensure_renderer()
        cid = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_CAMERA, self.render_camera)
        return renderer.render(self.data, cid, depth=False, segmentation=False)["rgb"]

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # ---------------------------------------------------------- ground truth
    def in_view(self, cam: str, min_points: int = 1) -> np.ndarray:
        """(K,) bool: which task objects camera `cam` sees, by projection plus an occlusion ray test.

        Sample points are each object geom's centre; a point counts when it projects inside the image in
        front of the camera and the first geom a ray from the camera hits (ignoring the body carrying the
        camera) belongs to the same object.
        """
        cid = self._cam_ids[cam]
        ext = camera_extrinsics(self.data, cid)
        cam_pos = self.data.cam_xpos[cid]
        own_body = int(self.model.cam_bodyid[cid])  # a camera mounted in a body's shell must not see that shell
        geomid = np.zeros(1, dtype=np.int32)
        out = np.zeros(len(self._object_bodies), dtype=bool)
        for k, geoms in enumerate(self._object_geoms):
            pts = self.data.geom_xpos[geoms]
            uv, z = project_points(pts, self._intrinsics[cam], ext)
            inside = (z > 0.01) & (uv[:, 0] >= 0) & (uv[:, 0] < self.width) & (uv[:, 1] >= 0) & (uv[:, 1] < self.height)
            seen = 0
            for g, pt in zip(geoms[inside], pts[inside], strict=True):
                vec = pt - cam_pos
                dist = np.linalg.norm(vec)
                hit = mujoco.mj_ray(self.model, self.data, cam_pos, vec / dist, None, 1, own_body, geomid)
                if hit >= 0 and (geomid[0] == g or self._geom_object_id[geomid[0]] == k + 1 or hit >= dist - 1e-3):
                    seen += 1
                    if seen >= min_points:
                        out[k] = True
                        break
        return out

    def _object_corners(self, k: int) -> np.ndarray:
        """(8 G, 3) world-frame corners of the boxes of object k's drawn geometry (all of it where none is drawn)."""
        signs = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1])).reshape(3, -1).T
        geoms = self._object_geoms[k]
        drawn = geoms[self.model.geom_group[geoms] <= 2]
        corners = []
        for g in drawn if len(drawn) else geoms:
            center, half = self.model.geom_aabb[g, :3], self.model.geom_aabb[g, 3:]
            corners.append((center + signs * half) @ self.data.geom_xmat[g].reshape(3, 3).T + self.data.geom_xpos[g])
        return np.concatenate(corners)

    def object_boxes(self) -> np.ndarray:
        """(K, 2, 3) world-frame bounding box (low corner, high corner) of each object's drawn geometry."""
        out = np.zeros((len(self._object_bodies), 2, 3))
        for k in range(len(self._object_bodies)):
            pts = self._object_corners(k)
            out[k] = pts.min(axis=0), pts.max(axis=0)
        return out

    def object_sizes(self) -> dict[str, tuple[float, float, float]]:
        """Each object's size, as its model gives it: the extents (m) of its drawn geometry's box in its own
        body's frame (x, y, z of the body: length and width in plan, and height for an upright object), the
        same in every pose. For `SceneGraphConfig.sizes`."""
        out = {}
        for k, body in enumerate(self._object_body_ids):
            pts = (self._object_corners(k) - self.data.xpos[body]) @ self.data.xmat[body].reshape(3, 3)
            out[self.object_names[k + 1]] = tuple(float(v) for v in pts.max(axis=0) - pts.min(axis=0))
        return out

    def object_centers(self) -> np.ndarray:
        """(K, 3) world centre of each object's drawn geometry (the middle of its world-frame bounding box)."""
        return self.object_boxes().mean(axis=1)

    def scene_state(self) -> dict[str, Any]:
        """Ground truth: object names, world poses and centres and, per camera, which objects are in view."""
        ids = self._object_body_ids
        return {
            "object_names": self.object_names,
            "object_pos": self.data.xpos[ids].copy(),
            "object_quat": self.data.xquat[ids].copy(),
            "object_center": self.object_centers(),
            "in_view": {cam: self.in_view(cam) for cam in self.camera_names},
        }
