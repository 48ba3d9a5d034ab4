"""Boston Dynamics Spot with arm from the unmodified MuJoCo Menagerie model, adjusted through MjSpec.

- **Base**: `add_spot(base=...)` builds the joints one of `base_controllers.py`'s controllers drives.
  ``"holonomic"`` (default) replaces the free joint by slide x, slide y and yaw hinge joints with velocity
  actuators and holds the legs in their stance (legs do not collide; the body and arm do, so the body can nudge
  a door). ``"learned"`` keeps the free joint for the PPO-walked legs (`spot_legs.py`; feet-only leg contacts,
  as in its training). `MAX_SPEED` / `BASE_LIMITS` are the one source of Spot's speed limits.
- **Cameras**: ``front`` on the front of the body (looking ahead, 20 degrees down) and ``hand`` in the gripper,
  looking along it.
- **Grasping**: `AssistedGrasp` welds an object to the gripper when both jaws touch it while the gripper closes,
  and releases it when the gripper opens (the stock gripper spits objects out, see shared NOTES.md).
"""

from __future__ import annotations

import mujoco
import numpy as np

from sg_bench.envs.robots.panda import menagerie_dir
from sg_bench.errors import ConfigError

ARM_JOINTS = ("arm_sh0", "arm_sh1", "arm_el0", "arm_el1", "arm_wr0", "arm_wr1")
LEG_JOINTS = tuple(f"{leg}_{j}" for leg in ("fl", "fr", "hl", "hr") for j in ("hx", "hy", "kn"))
LEG_STANCE = np.array([0.0, 1.04, -1.8] * 4)
MAX_SPEED = 0.8  # m/s: the base's planar speed limit in the tasks and the locomotion policy's command range
MAX_YAW_RATE = 1.0  # rad/s: the same for turning
BASE_LIMITS = np.array([MAX_SPEED, MAX_SPEED, MAX_YAW_RATE])
"""(vx, vy, wz) at a base action of +-1 (SpotEnv), and the locomotion policy's per-axis command range."""
ARM_STOW = np.array([0.0, -3.14, 3.06, 0.0, 0.0, 0.0])
GRIPPER_OPEN, GRIPPER_CLOSED = -1.57, 0.0  # arm_f1x
STANCE_HEIGHT = 0.46
JAW_FACE = 0.031  # the fixed jaw's inner face is this far from the grip site, along the wrist's -z
BASES = ("holonomic", "learned")


def add_spot(spec: mujoco.MjSpec, *, base: str = "holonomic", prefix: str = "spot/") -> None:
    """Attach Spot-with-arm to `spec`'s world, standing at the origin facing +x."""
    if base not in BASES:
        raise ConfigError(f"base_controller={base!r} is not supported; choose one of {BASES}")
    spot = mujoco.MjSpec.from_file(str(menagerie_dir("boston_dynamics_spot") / "spot_arm.xml"))
    for light in list(spot.lights):
        spot.delete(light)
    for key in list(spot.keys):
        spot.delete(key)
    body = spot.body("body")
    body.pos = [0.0, 0.0, STANCE_HEIGHT]
    if base == "holonomic":
        spot.delete(spot.joint("freejoint"))
        for name, jtype, axis in (("base_x", mujoco.mjtJoint.mjJNT_SLIDE, [1, 0, 0]),
                                  ("base_y", mujoco.mjtJoint.mjJNT_SLIDE, [0, 1, 0]),
                                  ("base_yaw", mujoco.mjtJoint.mjJNT_HINGE, [0, 0, 1])):
            body.add_joint(name=name, type=jtype, axis=axis, damping=[0.0], armature=0.0)
        for name, kv in (("base_x", 2000.0), ("base_y", 2000.0), ("base_yaw", 500.0)):
            act = spot.add_actuator(name=f"{name}_vel", target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT)
            act.gainprm[0] = kv
            act.biastype = mujoco.mjtBias.mjBIAS_AFFINE
            act.biasprm[:3] = [0.0, 0.0, -kv]
            act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
            act.forcerange = [-5000.0, 5000.0]
        for geom in spot.geoms:  # legs hang in their stance: no contacts
            if geom.parent.name.split("_")[0] in ("fl", "fr", "hl", "hr"):
                geom.contype = geom.conaffinity = 0
    else:  # learned: the legs touch the world with their feet only (as in training), condim 3 like training
        for geom in spot.geoms:
            if geom.parent.name.split("_")[0] in ("fl", "fr", "hl", "hr"):
                if geom.name in ("FL", "FR", "HL", "HR"):
                    geom.condim = 3
                else:
                    geom.contype = geom.conaffinity = 0
    for link in spot.bodies:  # the arm's own controller compensates gravity (the bare kp=500 servos sag ~2 cm)
        if link.name.startswith("arm_"):
            link.gravcomp = 1.0
    finger = spot.actuator("arm_f1x")  # the stock finger servo can push 1000 N m and launches what it hits
    finger.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
    finger.forcerange = [-15.0, 15.0]
    # The finger joint has no armature: its tiny inertia bounces off what it closes on and flicks light objects
    # out of the jaws. A little reflected motor inertia (as a real geared finger has) makes it close smoothly.
    spot.joint("arm_f1x").armature = 0.05
    tilt = np.deg2rad(20)
    body.add_camera(name="front", pos=[0.45, 0.0, 0.04], xyaxes=[0, -1, 0, np.sin(tilt), 0, np.cos(tilt)], fovy=70)
    spot.body("arm_link_wr1").add_camera(name="hand", pos=[0.06, 0.0, 0.04], xyaxes=[0, -1, 0, 0, 0, 1], fovy=70)
    # Near the tip of the fixed jaw, which runs along the wrist's x axis on its -z side; the finger closes onto it
    # (rotating about y). The jaw's inner face lies `JAW_FACE` (3.1 cm) below this site along the wrist's z.
    spot.body("arm_link_wr1").add_site(name="grip", pos=[0.2, 0.0, -0.005], size=[0.01, 0.01, 0.01], group=4)
    frame = spec.worldbody.add_frame()
    spec.attach(spot, frame=frame, prefix=prefix)


def clip_norm(v, limit: float) -> np.ndarray:
    """`v` scaled down to norm `limit` (keeps the direction, unlike a per-axis clip)."""
    v = np.asarray(v, dtype=np.float64)
    norm = np.linalg.norm(v)
    return v * (limit / norm) if norm > limit else v


def jaws_touching(model: mujoco.MjModel, data: mujoco.MjData, body: int, palm: int, finger: int) -> bool:
    """Both the fixed jaw (on the wrist body `palm`) and the finger touch `body`."""
    jaws = set()
    for c in data.contact[: data.ncon]:
        b1, b2 = model.geom_bodyid[c.geom1], model.geom_bodyid[c.geom2]
        if body in (b1, b2):
            other = b2 if b1 == body else b1
            if other in (palm, finger):
                jaws.add(other)
    return len(jaws) == 2


class AssistedGrasp:
    """Weld an object to the gripper while the gripper closes on it with both jaws; release on opening.

    One inactive weld per graspable body is added at build time (`add_welds`); at run time `update` (called
    every control step) switches it. While welded, the object's contacts are off (otherwise the jaws squeezing
    a welded object build up penetration that launches it on release). When the gripper opens, the object stays
    welded until the finger has swung past `finger_clear`; then the weld goes off and the object's contacts come
    back at once (so it cannot fall through what it was put on), while the gripper's own contacts stay off until
    it is `clear` away from the object (so the jaws, still overlapping it, do not kick it away).
    """

    finger_clear = -0.9  # rad: the finger's angle beyond which it is out of anything the jaws held
    clear = 0.005  # m: gripper-object distance at which the gripper collides again after a release

    def __init__(self, model: mujoco.MjModel, objects: list[str], prefix: str = "spot/"):
        self.model = model
        self.palm = model.body(prefix + "arm_link_wr1").id
        self.finger = model.body(prefix + "arm_link_fngr").id
        self.objects = {name: model.body(name).id for name in objects}
        self.welds = {name: model.equality(f"grasp_{name}").id for name in objects}
        self.finger_qpos = model.jnt_qposadr[model.joint(prefix + "arm_f1x").id]
        self._geoms = {name: np.flatnonzero(model.geom_bodyid == bid) for name, bid in self.objects.items()}
        self._contacts = {name: (model.geom_contype[g].copy(), model.geom_conaffinity[g].copy())
                          for name, g in self._geoms.items()}
        jaws = np.isin(model.geom_bodyid, [self.palm, self.finger]) & (model.geom_contype + model.geom_conaffinity > 0)
        self._jaw_geoms = np.flatnonzero(jaws)
        self._jaw_contacts = (model.geom_contype[self._jaw_geoms].copy(),
                              model.geom_conaffinity[self._jaw_geoms].copy())
        self.held: str | None = None
        self.releasing: str | None = None

    @staticmethod
    def add_welds(spec: mujoco.MjSpec, objects: list[str], prefix: str = "spot/") -> None:
        for name in objects:
            spec.add_equality(name=f"grasp_{name}", type=mujoco.mjtEq.mjEQ_WELD, name1=prefix + "arm_link_wr1",
                              name2=name, objtype=mujoco.mjtObj.mjOBJ_BODY, active=False,
                              solref=[0.02, 1.0])

    def touching(self, data: mujoco.MjData, name: str) -> bool:
        return jaws_touching(self.model, data, self.objects[name], self.palm, self.finger)

    def _set_contacts(self, name: str, on: bool) -> None:
        geoms = self._geoms[name]
        contype, conaffinity = self._contacts[name]
        self.model.geom_contype[geoms] = contype if on else 0
        self.model.geom_conaffinity[geoms] = conaffinity if on else 0

    def _set_jaw_contacts(self, on: bool) -> None:
        contype, conaffinity = self._jaw_contacts
        self.model.geom_contype[self._jaw_geoms] = contype if on else 0
        self.model.geom_conaffinity[self._jaw_geoms] = conaffinity if on else 0

    def _gap(self, data: mujoco.MjData, name: str) -> float:
        """Smallest distance between the object's colliding geoms and the jaws (capped at 2 `clear`)."""
        contype, conaffinity = self._contacts[name]
        geoms = self._geoms[name][(contype + conaffinity) > 0]
        fromto = np.zeros(6)
        return min((mujoco.mj_geomDistance(self.model, data, int(g), int(j), 2 * self.clear, fromto)
                    for g in geoms for j in self._jaw_geoms), default=np.inf)

    def reset(self, data: mujoco.MjData) -> None:
        for name, eq in self.welds.items():
            data.eq_active[eq] = 0
            self._set_contacts(name, True)
        self._set_jaw_contacts(True)
        self.held = self.releasing = None

    def update(self, data: mujoco.MjData, closing: bool) -> None:
        if self.releasing is not None and self._gap(data, self.releasing) >= self.clear:
            self._set_jaw_contacts(True)
            self.releasing = None
        if self.held is not None and not closing and data.qpos[self.finger_qpos] < self.finger_clear:
            data.eq_active[self.welds[self.held]] = 0
            self._set_contacts(self.held, True)
            self._set_jaw_contacts(False)
            self.releasing, self.held = self.held, None
        if self.held is None and self.releasing is None and closing:
            for name in self.objects:
                if self.touching(data, name):
                    self._attach(data, name)
                    break

    def _attach(self, data: mujoco.MjData, name: str) -> None:
        eq, obj = self.welds[name], self.objects[name]
        # relpose: the object's pose in the palm frame now, so the weld holds it where it is.
        p_palm, r_palm = data.xpos[self.palm], data.xmat[self.palm].reshape(3, 3)
        rel_pos = r_palm.T @ (data.xpos[obj] - p_palm)
        q_palm_inv, rel_quat = np.empty(4), np.empty(4)
        mujoco.mju_negQuat(q_palm_inv, data.xquat[self.palm])
        mujoco.mju_mulQuat(rel_quat, q_palm_inv, data.xquat[obj])
        self.model.eq_data[eq, 0:3] = 0.0
        self.model.eq_data[eq, 3:6] = rel_pos
        self.model.eq_data[eq, 6:10] = rel_quat
        self.model.eq_data[eq, 10] = 1.0
        data.eq_active[eq] = 1
        self._set_contacts(name, False)
        self.held = name


def smoothed_mode(raw: np.ndarray) -> np.ndarray:
    """The supplement's smoothed mode signal from a raw per-step mode indicator (1 manipulation, 0 locomotion).

    For each switch at step t, add ``+sigmoid(k - t)`` (into manipulation) or ``-sigmoid(k - t)`` (into
    locomotion) to every step k; the starting mode is the constant the sum starts from. Thresholding the result
    at `MODE_THRESHOLD` gives back the raw mode, switching one step after each transition's midpoint.
    """
    raw = np.asarray(raw, dtype=np.float64).ravel()
    if raw.size == 0:
        return raw.astype(np.float32)
    if not np.all((raw == 0) | (raw == 1)):
        raise ValueError("raw mode must be 0 (locomotion) or 1 (manipulation) at every step")
    k = np.arange(len(raw))
    out = np.full(len(raw), raw[0])
    for t in np.flatnonzero(np.diff(raw)) + 1:
        sign = 1.0 if raw[t] > raw[t - 1] else -1.0
        out += sign * 0.5 * (1.0 + np.tanh((k - t) / 2.0))  # = sign * sigmoid(k - t), without exp overflow
    return out.astype(np.float32)


MODE_THRESHOLD = 0.5
"""mode > 0.5 is manipulation (base held still, arm active); otherwise locomotion (arm frozen, base active)."""
