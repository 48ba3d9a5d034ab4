"""Fast headless camera rendering for the task envs.

One `CameraRenderer` per env owns one GL context (EGL by default, set through ``MUJOCO_GL``) and renders any
of the model's cameras. For each camera it does at most two passes:

1. a colour pass whose RGB and depth buffers are read back together (``mjr_readPixels`` with both outputs);
2. a segmentation pass (``mjRND_SEGMENT | mjRND_IDCOLOR``) whose colour buffer holds per-geom ids, mapped
   through a geom -> object-id table to the env's task object ids (0 = background, table and robot).

Shadows, reflections, skybox and offscreen multisampling are switched off: on Mesa llvmpipe they cost more
than the whole physics step. Camera conventions (shared by every env in sg_bench):

- intrinsics ``K`` are pinhole, pixel centres at ``(col + 0.5, row + 0.5)``;
- extrinsics are world-from-camera 4x4 matrices in the OpenCV convention (x right, y down, z forward);
- depth is the metric z-distance along the optical axis (not the ray length); pixels that see nothing
  hold ``far`` (the model's far clipping plane).
"""

from __future__ import annotations

import os

import mujoco
import numpy as np

# MuJoCo's camera looks along -z with y up; OpenCV looks along +z with y down.
_MJ_TO_CV = np.diag([1.0, -1.0, -1.0])


def _gl_context_class():
    """The offscreen GL backend: ``MUJOCO_GL`` if set to egl/osmesa, else EGL (even if MuJoCo picked GLFW)."""
    backend = os.environ.get("MUJOCO_GL", "egl").lower()
    if backend == "osmesa":
        from mujoco.osmesa import GLContext
    elif backend == "glfw":
        from mujoco.glfw import GLContext
    else:
        from mujoco.egl import GLContext
    return GLContext


def camera_intrinsics(fovy_deg: float, width: int, height: int) -> np.ndarray:
    """Pinhole intrinsics (3x3) of a MuJoCo camera with vertical field of view `fovy_deg`."""
    fy = 0.5 * height / np.tan(np.deg2rad(fovy_deg) / 2.0)
    return np.array([[fy, 0.0, width / 2.0], [0.0, fy, height / 2.0], [0.0, 0.0, 1.0]])


def camera_extrinsics(data: mujoco.MjData, cam_id: int) -> np.ndarray:
    """World-from-camera transform (4x4, OpenCV axes) of camera `cam_id` in the current `data`."""
    pose = np.eye(4)
    pose[:3, :3] = data.cam_xmat[cam_id].reshape(3, 3) @ _MJ_TO_CV
    pose[:3, 3] = data.cam_xpos[cam_id]
    return pose


def project_points(points: np.ndarray, intrinsics: np.ndarray, extrinsics: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Project world points (N, 3) into a camera: returns pixel coordinates (N, 2) as (u, v) and depths (N,)."""
    cam_from_world = np.linalg.inv(extrinsics)
    pc = points @ cam_from_world[:3, :3].T + cam_from_world[:3, 3]
    z = pc[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = (pc[:, :2] / z[:, None]) @ intrinsics[:2, :2].T + intrinsics[:2, 2]
    return uv, z


class CameraRenderer:
    """Renders RGB, depth and object segmentation from the named cameras of one model.

    Args:
        model: the compiled model; its offscreen buffer must be at least `width` x `height`.
        width, height: image size in pixels.
        geom_object_id: (ngeom,) int32 table mapping geom id -> task object id (0 for background).
    """

    def __init__(self, model: mujoco.MjModel, width: int, height: int, geom_object_id: np.ndarray):
        if width > model.vis.global_.offwidth or height > model.vis.global_.offheight:
            raise ValueError(
                f"image size {width}x{height} exceeds the model's offscreen buffer "
                f"{model.vis.global_.offwidth}x{model.vis.global_.offheight}; raise visual/global offwidth/offheight"
            )
        self._model = model
        self.width, self.height = width, height
        self._geom_object_id = np.asarray(geom_object_id, dtype=np.int32)
        self._gl = _gl_context_class()(width, height)
        self._gl.make_current()
        self._ctx = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_100)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self._ctx)
        self._ctx.readDepthMap = mujoco.mjtDepthMap.mjDEPTH_ZEROFAR
        self._scene = mujoco.MjvScene(model, maxgeom=2000)
        flags = mujoco.mjtRndFlag
        for flag in (flags.mjRND_SHADOW, flags.mjRND_REFLECTION, flags.mjRND_SKYBOX):
            self._scene.flags[flag] = False
        self._option = mujoco.MjvOption()
        self._camera = mujoco.MjvCamera()
        self._camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self._rect = mujoco.MjrRect(0, 0, width, height)
        self._rgb = np.empty((height, width, 3), dtype=np.uint8)
        self._zbuf = np.empty((height, width), dtype=np.float32)
        self._seg = np.empty((height, width, 3), dtype=np.uint8)
        extent = model.stat.extent
        self.near = float(model.vis.map.znear * extent)
        self.far = float(model.vis.map.zfar * extent)
        # Reverse-Z perspective: depth = d / (z + c) (see mujoco.Renderer).
        c = -(self.far + self.near) / (self.far - self.near)
        d = -(2.0 * self.far * self.near) / (self.far - self.near)
        self._c, self._d = -0.5 * c - 0.5, -0.5 * d

    def scene_camera_extrinsics(self) -> np.ndarray:
        """World-from-camera (OpenCV axes) of the view last rendered, from the scene's GL camera (the mean of
        the two eyes); equals `camera_extrinsics` for model cameras and also works for free cameras."""
        cams = self._scene.camera
        pos = (np.array(cams[0].pos) + np.array(cams[1].pos)) / 2
        forward = np.array(cams[0].forward, dtype=float)
        up = np.array(cams[0].up, dtype=float)
        pose = np.eye(4)
        pose[:3, 0] = np.cross(forward, up)
        pose[:3, 1] = -up
        pose[:3, 2] = forward
        pose[:3, 3] = pos
        return pose

    def set_visible_groups(self, groups: dict[int, bool]) -> None:
        """Show or hide geom groups (e.g. hide visual meshes and draw collision ones)."""
        for group, visible in groups.items():
            self._option.geomgroup[group] = visible

    def render(
        self, data: mujoco.MjData, cam_id: int | mujoco.MjvCamera, *, rgb: bool = True, depth: bool = True,
        segmentation: bool = True
    ) -> dict[str, np.ndarray]:
        """Render model camera `cam_id` (or a free `MjvCamera`): a dict with the requested of ``rgb``,
        ``depth``, ``segmentation``."""
        self._gl.make_current()
        if isinstance(cam_id, mujoco.MjvCamera):
            camera = cam_id
        else:
            camera = self._camera
            camera.fixedcamid = cam_id
        mujoco.mjv_updateScene(self._model, data, self._option, None, camera, mujoco.mjtCatBit.mjCAT_ALL, self._scene)
        out: dict[str, np.ndarray] = {}
        if rgb or depth:
            mujoco.mjr_render(self._rect, self._scene, self._ctx)
            mujoco.mjr_readPixels(self._rgb if rgb else None, self._zbuf if depth else None, self._rect, self._ctx)
            if rgb:
                out["rgb"] = self._rgb[::-1].copy()
            if depth:
                z = self._zbuf[::-1].astype(np.float64)
                with np.errstate(divide="ignore"):
                    metric = self._d / (z + self._c)
                metric[z <= 0.0] = self.far
                out["depth"] = np.minimum(metric, self.far).astype(np.float32)
        if segmentation:
            out["segmentation"] = self._render_segmentation()
        return out

    def _render_segmentation(self) -> np.ndarray:
        scene = self._scene
        flags = scene.flags
        flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = True
        flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = True
        try:
            mujoco.mjr_render(self._rect, scene, self._ctx)
            mujoco.mjr_readPixels(self._seg, None, self._rect, self._ctx)
        finally:
            flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = False
            flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = False
        seg = self._seg[::-1].astype(np.int32)
        segid = seg[..., 0] | (seg[..., 1] << 8) | (seg[..., 2] << 16)
        # segid = index of the scene geom + 1; 0 is background.
        lut = np.zeros(scene.ngeom + 1, dtype=np.int32)
        geom_type = int(mujoco.mjtObj.mjOBJ_GEOM)
        for i in range(scene.ngeom):
            g = scene.geoms[i]
            if g.objtype == geom_type and g.segid >= 0:
                lut[g.segid + 1] = self._geom_object_id[g.objid]
        return lut[np.clip(segid, 0, scene.ngeom)]

    def close(self) -> None:
        if getattr(self, "_ctx", None) is not None:
            self._gl.make_current()
            self._ctx.free()
            self._ctx = None
        if getattr(self, "_gl", None) is not None:
            self._gl.free()
            self._gl = None

    def __del__(self):
        try:
            self.close()
        except Exception:  # noqa: BLE001 - interpreter shutdown
            pass
