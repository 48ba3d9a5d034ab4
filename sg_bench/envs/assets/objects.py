"""Task objects built from primitives: toys (free bodies, 0.1-0.3 kg) and fixtures.

Every builder adds one body named `name` under `parent` and returns it; all geoms of an object live in that
body's subtree, which is how the env maps geoms to object ids for segmentation. Geoms carry group 0 (drawn)
and collide by default. Dimensions are in metres; `pos` places the body's origin at the object's bottom
centre so tasks can put objects "on" a surface at that surface's height.
"""

from __future__ import annotations

import mujoco
import numpy as np

_G = mujoco.mjtGeom
TOY_FRICTION = [2.0, 0.05, 0.02]  # sliding, torsional, rolling (condim 6: toys do not roll away)


VISUAL_ONLY = {"contype": 0, "conaffinity": 0}
DOOR_THICKNESS = 0.02  # the microwave's door


def _collider(body, name: str, half_xy: float, half_height: float) -> None:
    """The toy's contact shape: an invisible box (group 4, never drawn), as a plush toy sits on a flat base.

    Round collision shapes balance on one contact point, roll away when bumped and are squeezed out of a
    parallel gripper by the recessed fingertip pads; a box gives stable support and flat grasp faces.
    """
    g = body.add_geom(name=f"{name}/collision", type=_G.mjGEOM_BOX, size=[half_xy, half_xy, half_height],
                      pos=[0, 0, half_height], group=4, rgba=[0, 0, 0, 0], friction=TOY_FRICTION, condim=6)
    g.mass = 0.0


def _free_body(parent: mujoco.MjsBody, name: str, pos) -> mujoco.MjsBody:
    body = parent.add_body(name=name, pos=list(pos))
    body.add_freejoint(name=f"{name}/free")
    return body


def _geom(body, name, type_, size, pos=(0, 0, 0), rgba=(1, 1, 1, 1), mass=None, quat=None, **kw):
    g = body.add_geom(name=name, type=type_, size=list(size) + [0] * (3 - len(size)), pos=list(pos), rgba=list(rgba),
                      **kw)
    if mass is not None:
        g.mass = mass
    if quat is not None:
        g.quat = list(quat)
    return g


def add_pineapple(parent, name: str = "pineapple", pos=(0, 0, 0)) -> mujoco.MjsBody:
    """Plush pineapple: a yellow-brown ellipsoid fruit (r 3.2 cm, 9 cm tall) with a crown of green leaves; 0.15 kg."""
    body = _free_body(parent, name, pos)
    _geom(body, f"{name}/fruit", _G.mjGEOM_ELLIPSOID, [0.032, 0.032, 0.045], pos=[0, 0, 0.045],
          rgba=[0.85, 0.65, 0.1, 1], mass=0.13, **VISUAL_ONLY)
    _collider(body, name, half_xy=0.027, half_height=0.035)  # plush: squashes 2 cm at the top
    for k in range(5):
        a = 2 * np.pi * k / 5
        tilt = 0.45
        axis = np.array([-np.sin(a), np.cos(a), 0.0])
        quat = np.concatenate([[np.cos(tilt / 2)], np.sin(tilt / 2) * axis])
        _geom(body, f"{name}/leaf{k}", _G.mjGEOM_CAPSULE, [0.006, 0.022],
              pos=[0.012 * np.cos(a), 0.012 * np.sin(a), 0.105], quat=quat, rgba=[0.1, 0.55, 0.15, 1], mass=0.004,
              contype=0, conaffinity=0)
    return body


def add_apple(parent, name: str = "apple", pos=(0, 0, 0), rgba=(0.8, 0.05, 0.05, 1)) -> mujoco.MjsBody:
    """Toy apple: a red sphere (r 3.3 cm) with a brown stem and a green leaf; 0.12 kg."""
    body = _free_body(parent, name, pos)
    _geom(body, f"{name}/fruit", _G.mjGEOM_SPHERE, [0.033], pos=[0, 0, 0.033], rgba=list(rgba), mass=0.11,
          **VISUAL_ONLY)
    _collider(body, name, half_xy=0.027, half_height=0.029)
    _geom(body, f"{name}/stem", _G.mjGEOM_CAPSULE, [0.004, 0.008], pos=[0, 0, 0.072], rgba=[0.35, 0.2, 0.05, 1],
          mass=0.005, contype=0, conaffinity=0)
    _geom(body, f"{name}/leaf", _G.mjGEOM_ELLIPSOID, [0.012, 0.006, 0.002], pos=[0.01, 0, 0.074],
          rgba=[0.2, 0.6, 0.1, 1], mass=0.002, contype=0, conaffinity=0)
    return body


def add_banana(parent, name: str = "banana", pos=(0, 0, 0)) -> mujoco.MjsBody:
    """Toy banana: a yellow capsule lying on the table (r 1.8 cm, 14 cm long) with brown tips; 0.12 kg."""
    body = _free_body(parent, name, pos)
    q = [np.cos(np.pi / 4), 0, np.sin(np.pi / 4), 0]
    _geom(body, f"{name}/fruit", _G.mjGEOM_CAPSULE, [0.018, 0.05], pos=[0, 0, 0.018], quat=q,
          rgba=[0.95, 0.85, 0.15, 1], mass=0.11, friction=TOY_FRICTION, condim=6)
    for s in (-1, 1):
        _geom(body, f"{name}/tip{(s + 1) // 2}", _G.mjGEOM_SPHERE, [0.008], pos=[s * 0.068, 0, 0.018],
              rgba=[0.3, 0.2, 0.05, 1], mass=0.005, contype=0, conaffinity=0)
    return body


def add_giraffe(parent, name: str = "giraffe", pos=(0, 0, 0), yaw: float = 0.0) -> mujoco.MjsBody:
    """Toy giraffe (fixed on its surface): spotted yellow body on four legs, long neck and head; 12 cm tall."""
    body = parent.add_body(name=name, pos=list(pos), quat=[np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)])
    yellow, brown = [0.95, 0.75, 0.25, 1], [0.55, 0.3, 0.1, 1]
    for k, (x, y) in enumerate([(0.025, 0.012), (0.025, -0.012), (-0.025, 0.012), (-0.025, -0.012)]):
        _geom(body, f"{name}/leg{k}", _G.mjGEOM_CAPSULE, [0.005, 0.022], pos=[x, y, 0.025], rgba=yellow)
    _geom(body, f"{name}/body", _G.mjGEOM_ELLIPSOID, [0.04, 0.02, 0.018], pos=[0, 0, 0.058], rgba=yellow)
    _geom(body, f"{name}/spot0", _G.mjGEOM_SPHERE, [0.008], pos=[0.01, 0.015, 0.064], rgba=brown)
    _geom(body, f"{name}/spot1", _G.mjGEOM_SPHERE, [0.008], pos=[-0.015, -0.015, 0.062], rgba=brown)
    q = [np.cos(-0.3), 0, np.sin(-0.3), 0]
    _geom(body, f"{name}/neck", _G.mjGEOM_CAPSULE, [0.007, 0.03], pos=[0.045, 0, 0.092], quat=q, rgba=yellow)
    _geom(body, f"{name}/head", _G.mjGEOM_ELLIPSOID, [0.016, 0.009, 0.009], pos=[0.066, 0, 0.122], rgba=yellow)
    _geom(body, f"{name}/horn", _G.mjGEOM_CAPSULE, [0.003, 0.006], pos=[0.06, 0, 0.135], rgba=brown)
    return body


def add_chicken(parent, name: str = "chicken", pos=(0, 0, 0), yaw: float = 0.0) -> mujoco.MjsBody:
    """Toy chicken (fixed on its surface): white body, red comb and wattle, orange beak and legs; 9 cm tall."""
    body = parent.add_body(name=name, pos=list(pos), quat=[np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)])
    white, red, orange = [0.97, 0.97, 0.95, 1], [0.85, 0.05, 0.05, 1], [0.95, 0.55, 0.05, 1]
    for k, y in enumerate((0.012, -0.012)):
        _geom(body, f"{name}/leg{k}", _G.mjGEOM_CAPSULE, [0.004, 0.012], pos=[0, y, 0.012], rgba=orange)
    _geom(body, f"{name}/body", _G.mjGEOM_ELLIPSOID, [0.04, 0.028, 0.028], pos=[0, 0, 0.05], rgba=white)
    _geom(body, f"{name}/tail", _G.mjGEOM_ELLIPSOID, [0.012, 0.02, 0.02], pos=[-0.04, 0, 0.068], rgba=white)
    _geom(body, f"{name}/head", _G.mjGEOM_SPHERE, [0.017], pos=[0.035, 0, 0.085], rgba=white)
    _geom(body, f"{name}/comb", _G.mjGEOM_ELLIPSOID, [0.01, 0.004, 0.008], pos=[0.035, 0, 0.104], rgba=red)
    _geom(body, f"{name}/beak", _G.mjGEOM_ELLIPSOID, [0.01, 0.005, 0.004], pos=[0.055, 0, 0.085], rgba=orange)
    _geom(body, f"{name}/wattle", _G.mjGEOM_SPHERE, [0.005], pos=[0.048, 0, 0.072], rgba=red)
    return body


def add_bowl(parent, name: str = "bowl", pos=(0, 0, 0), radius: float = 0.085, height: float = 0.05,
             rgba=(0.2, 0.45, 0.85, 1)) -> mujoco.MjsBody:
    """Bowl fixed on the table: a disc bottom and a ring of 16 wall segments (inner radius `radius`)."""
    body = parent.add_body(name=name, pos=list(pos))
    _geom(body, f"{name}/bottom", _G.mjGEOM_CYLINDER, [radius + 0.005, 0.004], pos=[0, 0, 0.004], rgba=list(rgba))
    n = 16
    seg = np.pi * (radius + 0.006) / n * 1.15
    for k in range(n):
        a = 2 * np.pi * k / n
        _geom(body, f"{name}/wall{k}", _G.mjGEOM_BOX, [0.004, seg, height / 2],
              pos=[(radius + 0.004) * np.cos(a), (radius + 0.004) * np.sin(a), height / 2],
              quat=[np.cos(a / 2), 0, 0, np.sin(a / 2)], rgba=list(rgba))
    return body


def add_bookshelf(parent, name: str = "bookshelf", pos=(0, 0, 0), width: float = 0.5, depth: float = 0.4,
                  levels: int = 3, step: float = 0.16, lip: float = 0.09, thickness: float = 0.015) -> mujoco.MjsBody:
    """A stepped bookshelf fixed on the table, facing -x: `levels` boards rising towards the back.

    Board k (top surface ``k * step + thickness`` above `pos`) starts ``k * lip`` behind the front edge and runs
    to the back panel, so each level has an open front lip of depth `lip` (reachable from above) and a covered
    part under the next board (or the top board) that is seen only from the front. Origin: the front edge of
    the bottom board, on the table, centred in y.
    """
    body = parent.add_body(name=name, pos=list(pos))
    wood = [0.55, 0.38, 0.22, 1]
    for k in range(levels + 1):
        x0 = k * lip
        _geom(body, f"{name}/board{k}", _G.mjGEOM_BOX, [(depth - x0) / 2, width / 2, thickness / 2],
              pos=[(depth + x0) / 2, 0, k * step + thickness / 2], rgba=wood)
    total = levels * step + thickness
    for s, side in ((1, "left"), (-1, "right")):
        _geom(body, f"{name}/{side}", _G.mjGEOM_BOX, [depth / 2, thickness / 2, total / 2],
              pos=[depth / 2, s * (width / 2 + thickness / 2), total / 2], rgba=wood)
    _geom(body, f"{name}/back", _G.mjGEOM_BOX, [thickness / 2, width / 2, total / 2],
          pos=[depth + thickness / 2, 0, total / 2], rgba=[0.45, 0.3, 0.18, 1])
    return body


def bookshelf_level_heights(levels: int = 3, step: float = 0.16, thickness: float = 0.015) -> np.ndarray:
    """Heights of the level surfaces above the bookshelf origin."""
    return np.arange(levels) * step + thickness


def add_cabinet(parent, name: str = "cabinet", pos=(0, 0, 0), width: float = 0.34, depth: float = 0.3,
                height: float = 0.2, drawer_travel: float = 0.2) -> tuple[mujoco.MjsBody, mujoco.MjsBody]:
    """Cabinet fixed on the table, open towards -x, with one drawer on a slide joint ``{name}/drawer_slide``.

    The slide is 0 when closed and `drawer_travel` when fully open (the drawer moves towards -x). Returns the
    cabinet body and the drawer body; the drawer is its own object (a child body named ``{name}_drawer``).
    """
    body = parent.add_body(name=name, pos=list(pos))
    wood, t = [0.8, 0.8, 0.78, 1], 0.012
    _geom(body, f"{name}/top", _G.mjGEOM_BOX, [depth / 2, width / 2, t / 2], pos=[0, 0, height - t / 2], rgba=wood)
    for s, side in ((1, "left"), (-1, "right")):
        _geom(body, f"{name}/{side}", _G.mjGEOM_BOX, [depth / 2, t / 2, height / 2],
              pos=[0, s * (width / 2 - t / 2), height / 2], rgba=wood)
    _geom(body, f"{name}/back", _G.mjGEOM_BOX, [t / 2, width / 2, height / 2], pos=[depth / 2 - t / 2, 0, height / 2],
          rgba=wood)
    inner_w = width - 2 * t - 0.006
    dh, dd = height - t - 0.02, depth - t - 0.01
    drawer = body.add_body(name=f"{name}_drawer", pos=[-0.005, 0, 0.004])
    drawer.add_joint(name=f"{name}/drawer_slide", type=mujoco.mjtJoint.mjJNT_SLIDE, axis=[-1, 0, 0],
                     range=[0, drawer_travel], damping=[5.0], frictionloss=0.5)
    blue = [0.25, 0.55, 0.6, 1]
    _geom(drawer, f"{name}_drawer/bottom", _G.mjGEOM_BOX, [dd / 2, inner_w / 2, 0.004], pos=[0, 0, 0.004],
          rgba=blue, mass=0.3)
    _geom(drawer, f"{name}_drawer/front", _G.mjGEOM_BOX, [0.006, width / 2, dh / 2 + 0.006],
          pos=[-dd / 2 - 0.006, 0, dh / 2 + 0.004], rgba=blue, mass=0.2)
    _geom(drawer, f"{name}_drawer/rear", _G.mjGEOM_BOX, [0.005, inner_w / 2, dh / 2.5],
          pos=[dd / 2 - 0.005, 0, dh / 2.5], rgba=blue, mass=0.1)
    for s, side in ((1, "left"), (-1, "right")):
        _geom(drawer, f"{name}_drawer/{side}", _G.mjGEOM_BOX, [dd / 2, 0.004, dh / 2.5],
              pos=[0, s * (inner_w / 2 - 0.004), dh / 2.5], rgba=blue, mass=0.1)
    _geom(drawer, f"{name}_drawer/handle", _G.mjGEOM_CAPSULE, [0.008, 0.05], pos=[-dd / 2 - 0.025, 0, dh / 2 + 0.01],
          quat=[np.cos(np.pi / 4), np.sin(np.pi / 4), 0, 0], rgba=[0.3, 0.3, 0.3, 1], mass=0.05)
    return body, drawer


def add_microwave(parent, name: str = "microwave", pos=(0, 0, 0), width: float = 0.5, depth: float = 0.38,
                  height: float = 0.32, standoff: float = 0.05) -> tuple[mujoco.MjsBody, mujoco.MjsBody]:
    """Microwave oven (fixed), open towards -x, with a side-hinged door ``{name}_door`` (its own object).

    The door hangs on joint ``{name}/door_hinge`` at the +y edge of the front; the angle is 0 when closed and
    positive when open (the free edge swings towards -x), up to 110 degrees. Friction in the hinge keeps the door
    at whatever angle it was left. A vertical bar handle stands `standoff` in front of the door near its free
    edge. Returns the oven body and the door body.
    """
    body = parent.add_body(name=name, pos=list(pos))
    grey, dark, t = [0.82, 0.82, 0.85, 1], [0.15, 0.15, 0.17, 1], 0.015
    _geom(body, f"{name}/bottom", _G.mjGEOM_BOX, [depth / 2, width / 2, t / 2], pos=[0, 0, t / 2], rgba=grey)
    _geom(body, f"{name}/top", _G.mjGEOM_BOX, [depth / 2, width / 2, t / 2], pos=[0, 0, height - t / 2], rgba=grey)
    _geom(body, f"{name}/back", _G.mjGEOM_BOX, [t / 2, width / 2, height / 2], pos=[depth / 2 - t / 2, 0, height / 2],
          rgba=grey)
    for s, side in ((1, "left"), (-1, "right")):
        _geom(body, f"{name}/{side}", _G.mjGEOM_BOX, [depth / 2, t / 2, height / 2],
              pos=[0, s * (width / 2 - t / 2), height / 2], rgba=grey)
    _geom(body, f"{name}/plate", _G.mjGEOM_CYLINDER, [0.12, 0.003], pos=[0, 0, t + 0.003], rgba=[0.9, 0.9, 0.9, 1],
          **VISUAL_ONLY)
    dt = DOOR_THICKNESS
    door = body.add_body(name=f"{name}_door", pos=[-depth / 2 - dt / 2, width / 2, 0])
    # (MjSpec compiles hinge ranges in degrees by default)
    door.add_joint(name=f"{name}/door_hinge", type=mujoco.mjtJoint.mjJNT_HINGE, axis=[0, 0, -1],
                   range=[0, 110], damping=[2.0], frictionloss=1.0, armature=0.01)
    _geom(door, f"{name}_door/panel", _G.mjGEOM_BOX, [dt / 2, width / 2, height / 2],
          pos=[0, -width / 2, height / 2], rgba=grey, mass=1.0)
    _geom(door, f"{name}_door/window", _G.mjGEOM_BOX, [0.001, width / 2 - 0.08, height / 2 - 0.05],
          pos=[-dt / 2 - 0.001, -width / 2 + 0.04, height / 2], rgba=dark, **VISUAL_ONLY)
    hx, hy, hz = microwave_handle(width, standoff, height)
    _geom(door, f"{name}_door/handle", _G.mjGEOM_CAPSULE, [0.011, 0.07], pos=[hx, hy, hz],
          rgba=[0.3, 0.3, 0.32, 1], mass=0.05)
    for s in (-1, 1):
        _geom(door, f"{name}_door/standoff{(s + 1) // 2}", _G.mjGEOM_BOX, [standoff / 2, 0.008, 0.008],
              pos=[-dt / 2 - standoff / 2, hy, hz + s * 0.07], rgba=[0.3, 0.3, 0.32, 1], mass=0.01)
    return body, door


def microwave_handle(width: float = 0.5, standoff: float = 0.05, height: float = 0.32) -> np.ndarray:
    """The handle bar's centre in the door frame of `add_microwave` (the hinge)."""
    return np.array([-DOOR_THICKNESS / 2 - standoff, -width + 0.04, height / 2])


def add_cup(parent, name: str = "cup", pos=(0, 0, 0), radius: float = 0.035, height: float = 0.09) -> mujoco.MjsBody:
    """Tea cup: a white cylinder (default r 3.5 cm, 9 cm tall) with a handle; 0.15 kg.

    Its contact shape is an invisible square prism inside the round visual (like the toys' colliders): flat
    faces for the jaws, and it does not roll away when bumped.
    """
    body = _free_body(parent, name, pos)
    _geom(body, f"{name}/body", _G.mjGEOM_CYLINDER, [radius, height / 2], pos=[0, 0, height / 2],
          rgba=[0.95, 0.95, 0.92, 1], **VISUAL_ONLY)
    half = CUP_COLLIDER * radius
    _geom(body, f"{name}/collision", _G.mjGEOM_BOX, [half, half, height / 2], pos=[0, 0, height / 2], group=4,
          rgba=[0, 0, 0, 0], mass=0.15, friction=[1.0, 0.02, 0.002])
    _geom(body, f"{name}/tea", _G.mjGEOM_CYLINDER, [radius - 0.004, 0.001], pos=[0, 0, height + 0.0005],
          rgba=[0.55, 0.3, 0.1, 1], **VISUAL_ONLY)
    _geom(body, f"{name}/handle", _G.mjGEOM_CAPSULE, [0.005, 0.022], pos=[radius + 0.012, 0, height / 2],
          rgba=[0.95, 0.95, 0.92, 1], **VISUAL_ONLY)
    return body


CUP_COLLIDER = 0.86  # the cup collider's half width, as a fraction of its radius


def add_table(parent, name: str, pos=(0, 0, 0), half=(0.2, 0.2), height: float = 0.5, rgba=(0.6, 0.45, 0.3, 1)):
    """A plain table (fixed): a top of `half` x-y half sizes at `height` on one central leg."""
    body = parent.add_body(name=name, pos=list(pos))
    _geom(body, f"{name}/top", _G.mjGEOM_BOX, [half[0], half[1], 0.015], pos=[0, 0, height - 0.015], rgba=list(rgba))
    _geom(body, f"{name}/leg", _G.mjGEOM_BOX, [0.04, 0.04, (height - 0.03) / 2], pos=[0, 0, (height - 0.03) / 2],
          rgba=list(rgba))
    return body
