"""MJCF for the Shadow Hand fingertip-grasp scene, assembled from the installed assets.

The hand comes from the ``gymnasium-robotics`` package (Apache-2.0, its ``LICENSE.md`` travels with
the installed assets; nothing is copied into this repository). The scene is built at run time:

* the Shadow Hand, palm down, wrist locked, mounted on a 6-DoF base (slides x, y, z then hinges
  x, y, z pivoting about the wrist) that performs the nominal motions;
* a free rigid object held below the palm by the thumb against the first and middle fingertips
  (``SceneConfig.shape``, see ``OBJECT_SHAPES``): the cuboid ``box``; a ``prism`` of trapezoidal
  cross-section gripped on its two sloped faces; a ``hammer`` held by its handle, its heavy head
  hanging below the grasp. Each has an explicit mass and inertia about its centre of mass
  (``com_offset``, or the shape's own);
* a MuJoCo ``contact`` sensor per fingertip (net force on the object and force-weighted contact
  point, world frame).

World frame at reset: the object centre is at the origin, +z up, the squeeze axis is x (fingers on
the +x face pushing -x, thumb on the -x face pushing +x), the finger row runs along y.

Physics settings and why (each measured on this scene while it was built):

* ``implicitfast`` integrator, elliptic friction cones, ``impratio=10``, ``noslip_iterations=5``:
  pyramidal cones grip much more weakly, and impratio 1 / noslip 0 add force-independent creep.
* Fingertip and object ``solref="0.004 2"`` (stiff, overdamped; 0.004 s = 2 time steps, the
  stiffest MuJoCo allows): soft contacts let the box creep in the hand under the wrist rotation
  whatever the squeeze (0.55 mm/s at "0.01 1", 0.3 mm/s here, measured at 10 N).
* Friction, condim, solref and solimp are set on the fingertip geoms *and* the object (MuJoCo takes
  the max friction of the two geoms; a class the distal geoms do not inherit never reaches them).
* Finger actuator stiffness and joint damping x20, force range x3: the original 1 Nm/rad servos
  cannot hold 0.9 kg by fingertip friction.
* ``gravcomp`` on every hand and base body: the hand's own weight would otherwise load the finger
  servos and bias the force loop.
* The base carries huge joint armature so that contact reactions cannot push it; it is driven by
  feed-forward + PD forces computed from the planned trajectory (an overwritten qpos/qvel hides the
  acceleration from the solver and produces fake oscillating slip).
* The two tiny thumb visual boxes that collide with the palm permanently lose their collisions.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import os
import xml.etree.ElementTree as ET

import numpy as np

__all__ = [
    "BASE_JOINTS",
    "DEFAULT_SIZE",
    "FINGERS",
    "GRASP_FINGERS",
    "OBJECT_SHAPES",
    "SceneConfig",
    "asset_dir",
    "build_scene_xml",
    "mount_rotation",
    "object_inertial",
    "wrist_pivot",
]

# Fingertips that grasp (thumb first: it opposes the others). Ring and little fingers stay open:
# on this hand the ring fingertip cannot reach the face the thumb opposes.
GRASP_FINGERS: tuple[str, ...] = ("th", "ff", "mf")
FINGERS: tuple[str, ...] = ("th", "ff", "mf", "rf", "lf")
BASE_JOINTS: tuple[str, ...] = ("base_x", "base_y", "base_z", "base_rx", "base_ry", "base_rz")

# The thumb of this hand opposes the fingers along a diagonal of the hand's x-z plane, not along
# its z axis. SQUEEZE_AXIS_IN_MOUNT is that direction (thumb pad normal of the pinch posture found
# by a workspace search, mount frame); the hand is mounted so that it maps to world +x, the finger
# row (hand x) to world y and the palm normal (hand -y) roughly to world -z.
SQUEEZE_AXIS_IN_MOUNT = np.array([-0.65, 0.07, 0.76])
# Where the hand holds the object (centre of a 4 cm wide box between the thumb and middle finger
# pads), mount frame, m. The base frame origin sits here: the object centre is at the world
# origin at reset.
GRASP_CENTRE_IN_MOUNT = np.array([0.033, -0.075, 0.378])
_WRIST_IN_MOUNT = np.array([0.0, 0.01, 0.256])  # robot0:wrist origin in the mount frame, m

# The objects. Their frame is the world frame at reset with its origin at the grasp centre (x the
# squeeze axis, y the finger row, z up); ``size`` per shape, m:
#   box:    [x, y, z] full extents, centred on the grasp;
#   prism:  [bottom width x, length y, height z, top width x]: a trapezoid in the x-z plane
#           extruded along the finger row, mid-height at the grasp. Wider at the bottom, as it
#           stands on a table to be picked from above: the fingers press on its sloped faces, so
#           the squeeze itself pushes it down (each normal force has a share sin(slope) along -z)
#           and friction must carry that as well as the weight: the grasp needs mu > tan(slope);
#   hammer: [handle x, handle y, handle length z, head length y, head side]: a handle gripped
#           HAMMER_GRIP_BELOW_TOP below its top end, hanging down, with a square head across its
#           lower end (along the finger row). HAMMER_HEAD_FRACTION of the mass is in the head, so
#           the centre of mass sits in the handle's axis well below the grasp (7.8 cm by default):
#           the squeeze carries no static torque, but every horizontal acceleration or tilt of the
#           hand swings the head.
OBJECT_SHAPES: tuple[str, ...] = ("box", "prism", "hammer")
DEFAULT_SIZE: dict[str, tuple[float, ...]] = {
    "box": (0.04, 0.07, 0.025),
    # 320 g trapezoidal prism of the paper's hardware experiments; its mid-height width is the
    # box's 4 cm, its faces slope 15 deg (tan = 0.267)
    "prism": (0.048, 0.07, 0.03, 0.032),
    # 350 g hammer: 2.4 x 3.6 cm handle (the fingers at +-1.25 cm along y stay on its face),
    # 12 cm long, 10 cm head of 2.6 cm side
    "hammer": (0.024, 0.036, 0.12, 0.10, 0.026),
}
HAMMER_GRIP_BELOW_TOP = 0.015  # m, grasp centre below the handle's top end
HAMMER_HEAD_FRACTION = 0.7  # share of the mass in the head (a steel head on a wooden handle)


def asset_dir() -> str:
    """Directory of the installed gymnasium-robotics Shadow Hand assets.

    Located without importing ``gymnasium_robotics`` (its import prints unrelated warnings).

    Raises:
        RuntimeError: the package is not installed.
    """
    spec = importlib.util.find_spec("gymnasium_robotics")
    if spec is None or not spec.submodule_search_locations:
        raise RuntimeError(
            "gymnasium-robotics is not installed: it provides the Shadow Hand meshes. "
            "Install the project with `make setup` (or `pip install gymnasium-robotics`)."
        )
    path = os.path.join(spec.submodule_search_locations[0], "envs", "assets")
    if not os.path.isfile(os.path.join(path, "hand", "robot.xml")):
        raise RuntimeError(f"Shadow Hand assets not found under {path}/hand")
    return path


@dataclasses.dataclass(frozen=True)
class SceneConfig:
    """Object and physics parameters of the grasp scene.

    Args:
        mass: object mass, kg (> 0).
        size: object extents per ``shape`` (see ``DEFAULT_SIZE``; box: full extents, x = squeeze
            axis, y = finger row, z = height), m; None: the shape's default.
        friction: sliding friction coefficient of object and fingertips (MuJoCo uses the max).
        timestep: physics time step, s.
        finger_kp: position-servo stiffness of the finger and thumb joints, Nm/rad.
        finger_damping: joint damping of the finger and thumb joints, Nm s/rad.
        force_scale: multiplier of the original actuator force ranges.
        contact_solref: ``solref`` (time constant, damping ratio) of fingertip and object contacts.
        noslip_iterations: MuJoCo noslip solver iterations (removes residual creep).
        impratio: ratio of frictional to normal constraint impedance.
        object_offset: object frame origin relative to the nominal grasp centre at reset, m (hand
            frame aligned with the world at reset).
        shape: ``box``, ``prism`` or ``hammer`` (``OBJECT_SHAPES``).
        com_offset: centre of mass in the object frame, m; None: the shape's own (its centroid,
            for the hammer in its head). Moving it moves the shape's mass distribution rigidly
            (as a hidden ballast would): the inertia about the centre of mass is the shape's.
    """

    mass: float = 0.5
    size: tuple[float, ...] | None = None
    friction: float = 1.0
    timestep: float = 0.002
    finger_kp: float = 20.0
    finger_damping: float = 2.0
    force_scale: float = 3.0
    contact_solref: tuple[float, float] = (0.004, 2.0)
    noslip_iterations: int = 5
    impratio: float = 10.0
    object_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    shape: str = "box"
    com_offset: tuple[float, float, float] | None = None

    def __post_init__(self) -> None:
        if self.shape not in OBJECT_SHAPES:
            raise ValueError(f"scene.shape must be one of {OBJECT_SHAPES}, got {self.shape!r}")
        if self.size is None:
            object.__setattr__(self, "size", DEFAULT_SIZE[self.shape])
        object.__setattr__(self, "size", tuple(float(v) for v in self.size))
        if not self.mass > 0:
            raise ValueError(f"scene.mass must be > 0 kg, got {self.mass}")
        n = len(DEFAULT_SIZE[self.shape])
        if len(self.size) != n or not all(s > 0 for s in self.size):
            raise ValueError(
                f"scene.size of a {self.shape} must be {n} positive extents in m (see "
                f"DEFAULT_SIZE), got {self.size}"
            )
        if self.shape == "hammer" and not (
            self.size[3] >= self.size[1] and self.size[4] < self.size[2]
        ):
            raise ValueError(
                f"scene.size of a hammer: head length y >= handle y and head side < handle "
                f"length, got {self.size}"
            )
        if self.com_offset is not None:
            object.__setattr__(self, "com_offset", tuple(float(v) for v in self.com_offset))
            if len(self.com_offset) != 3 or not all(np.isfinite(self.com_offset)):
                raise ValueError(
                    f"scene.com_offset must be 3 finite numbers in m, got {self.com_offset}"
                )
        if not self.friction > 0:
            raise ValueError(f"scene.friction must be > 0, got {self.friction}")
        if not 0 < self.timestep <= 0.005:
            raise ValueError(f"scene.timestep must be in (0, 0.005] s, got {self.timestep}")
        if not self.contact_solref[0] >= 2 * self.timestep:
            raise ValueError(
                f"scene.contact_solref[0] = {self.contact_solref[0]} s is below 2 x timestep "
                f"({2 * self.timestep} s), where MuJoCo silently clamps it: raise it or lower "
                "scene.timestep"
            )

    @property
    def grip_width(self) -> float:
        """Object width between the thumb and finger pads along the squeeze axis, m."""
        if self.shape == "prism":
            return 0.5 * (self.size[0] + self.size[3])  # at mid-height, where the pads sit
        return self.size[0]


def mount_rotation() -> np.ndarray:
    """Rotation (3x3, world <- mount) of the hand mount at reset."""
    x_w = SQUEEZE_AXIS_IN_MOUNT / np.linalg.norm(SQUEEZE_AXIS_IN_MOUNT)
    y_w = np.array([1.0, 0.0, 0.0]) - x_w[0] * x_w
    y_w /= np.linalg.norm(y_w)
    z_w = np.cross(x_w, y_w)
    # rows: the world axes expressed in the mount frame
    return np.stack([x_w, y_w, z_w])


def wrist_pivot() -> np.ndarray:
    """World position of the wrist at reset (pivot of the base hinges), m."""
    return mount_rotation() @ (_WRIST_IN_MOUNT - GRASP_CENTRE_IN_MOUNT)


def _fmt(v) -> str:
    return " ".join(f"{float(x):.9g}" for x in np.atleast_1d(v))


def _lock_wrist(root: ET.Element) -> None:
    """Remove the two wrist joints with their servos, tendons and sensors.

    The wrist servos (5 Nm/rad) would sag ~0.2 rad under a 0.9 kg object's inertial load; the base
    hinges, pivoting at the wrist, stand for the arm's wrist instead.
    """
    wrist = ("robot0:WRJ1", "robot0:WRJ0")
    for body in root.iter("body"):
        for joint in list(body.findall("joint")):
            if joint.get("name") in wrist:
                body.remove(joint)
    for section in ("actuator", "sensor", "tendon"):
        node = root.find(section)
        for el in list(node):
            refs = {el.get("joint")} | {j.get("joint") for j in el.findall("joint")}
            if refs & set(wrist):
                node.remove(el)


def build_scene_xml(cfg: SceneConfig) -> str:
    """The complete MJCF of the scene as a string (meshes referenced by absolute path)."""
    assets = asset_dir()
    hand_dir = os.path.join(assets, "hand")
    import mujoco  # local: keeps module import cheap for config validation

    # The asset scenes use nested <include>; MjSpec flattens them.
    flat = mujoco.MjSpec.from_file(os.path.join(hand_dir, "reach.xml")).to_xml()
    root = ET.fromstring(flat)

    compiler = root.find("compiler")
    compiler.set("meshdir", os.path.join(assets, "stls", "hand"))
    compiler.set("texturedir", os.path.join(assets, "textures"))

    option = root.find("option")
    for k, v in {
        "timestep": f"{cfg.timestep:g}",
        "integrator": "implicitfast",
        "cone": "elliptic",
        "impratio": f"{cfg.impratio:g}",
        "noslip_iterations": str(cfg.noslip_iterations),
        "iterations": "50",
        "gravity": "0 0 -9.81",
    }.items():
        option.set(k, v)

    worldbody = root.find("worldbody")
    # Drop the reach task's floor and target sites: the object may fall freely.
    for child in list(worldbody):
        if child.tag in ("geom", "body") and child.get("name", "").startswith("floor0"):
            worldbody.remove(child)
    mount = next(b for b in worldbody.iter("body") if b.get("name") == "robot0:hand mount")
    parent = next(p for p in worldbody.iter() if mount in list(p))
    parent.remove(mount)

    rot = mount_rotation()
    pivot = wrist_pivot()
    base = ET.SubElement(worldbody, "body", name="hand_base", pos="0 0 0", gravcomp="1")
    ET.SubElement(base, "inertial", pos="0 0 0", mass="0.1", diaginertia="1e-3 1e-3 1e-3")
    # Huge armature: contact reactions (a few N) cannot move the base; the controller applies
    # armature * planned acceleration plus a PD correction (see controller.BaseDriver).
    for name, axis in zip(BASE_JOINTS[:3], ("1 0 0", "0 1 0", "0 0 1"), strict=True):
        ET.SubElement(base, "joint", name=name, type="slide", axis=axis, armature="1e5",
                      damping="0", limited="false")  # fmt: skip
    for name, axis in zip(BASE_JOINTS[3:], ("1 0 0", "0 1 0", "0 0 1"), strict=True):
        ET.SubElement(base, "joint", name=name, type="hinge", axis=axis, pos=_fmt(pivot),
                      armature="1e3", damping="0", limited="false")  # fmt: skip
    mount.set("pos", _fmt(-rot @ GRASP_CENTRE_IN_MOUNT))
    mount.attrib.pop("euler", None)
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, rot.reshape(-1))
    mount.set("quat", _fmt(quat))
    base.append(mount)
    for body in mount.iter("body"):
        body.set("gravcomp", "1")

    _lock_wrist(root)
    # Finger servos: stiffer, damped, stronger (see module docstring).
    for joint in mount.iter("joint"):
        name = joint.get("name", "")
        if name.startswith("robot0:") and not name.startswith("robot0:WR"):
            joint.set("damping", f"{cfg.finger_damping:g}")
    for act in root.find("actuator"):
        act.set("gainprm", f"{cfg.finger_kp:g}")
        act.set("biasprm", f"0 {-cfg.finger_kp:g}")
        lo, hi = (float(x) for x in act.get("forcerange").split())
        act.set("forcerange", _fmt((lo * cfg.force_scale, hi * cfg.force_scale)))

    solref = _fmt(cfg.contact_solref)
    friction = _fmt((cfg.friction, 0.005, 0.0001))
    for geom in mount.iter("geom"):
        name = geom.get("name", "")
        if name in ("robot0:V_thbase", "robot0:V_thhub"):
            geom.set("contype", "0")
            geom.set("conaffinity", "0")
        if name.endswith("distal") and name.startswith("robot0:C_"):
            geom.set("friction", friction)
            geom.set("condim", "4")
            geom.set("solref", solref)
            geom.set("solimp", "0.95 0.99 0.001")

    # Base actuators: plain force inputs; the controller computes feed-forward + PD.
    actuator = root.find("actuator")
    for name in BASE_JOINTS:
        ET.SubElement(actuator, "motor", name=f"A_{name}", joint=name, ctrllimited="false",
                      gear="1")  # fmt: skip

    obj = ET.SubElement(worldbody, "body", name="object", pos=_fmt(cfg.object_offset))
    ET.SubElement(obj, "freejoint", name="object_free")
    contact = dict(friction=friction, condim="4", solref=solref, solimp="0.95 0.99 0.001",
                   contype="1", conaffinity="1")  # fmt: skip
    if cfg.shape == "box" and cfg.com_offset is None:
        # the cuboid of earlier versions, attribute for attribute (the same MJCF text): MuJoCo
        # derives its inertia from the geom's mass
        half = np.asarray(cfg.size) / 2
        ET.SubElement(obj, "geom", name="object", type="box", size=_fmt(half),
                      mass=f"{cfg.mass:g}", **contact, rgba="0.85 0.45 0.2 1")  # fmt: skip
    else:
        com, inertia = object_inertial(cfg)
        # full precision: the model's inertia is exactly the computed one
        exact = " ".join(f"{float(x):.17g}" for x in inertia)
        ET.SubElement(obj, "inertial", pos=" ".join(f"{float(x):.17g}" for x in com),
                      mass=f"{cfg.mass:.17g}", diaginertia=exact)  # fmt: skip
        _object_geoms(root, obj, cfg, contact)
    ET.SubElement(obj, "site", name="object_centre", pos="0 0 0", size="0.003")

    sensor = root.find("sensor")
    for f in FINGERS:
        ET.SubElement(sensor, "contact", name=f"tip_{f}", body1=f"robot0:{f}distal",
                      body2="object", data="found force pos", reduce="netforce")  # fmt: skip
    return ET.tostring(root, encoding="unicode")


def _prism_width(size: tuple[float, ...], z):
    """Width along x of the prism at height ``z`` (object frame, m)."""
    b, _, h, a = size
    return b + (a - b) * (np.asarray(z) / h + 0.5)


def _box_inertia(mass: float, x: float, y: float, z: float) -> np.ndarray:
    return mass / 12 * np.array([y * y + z * z, x * x + z * z, x * x + y * y])


def object_inertial(cfg: SceneConfig) -> tuple[np.ndarray, np.ndarray]:
    """Centre of mass (object frame, m) and principal moments about it (kg m^2, along the object
    axes: every shape is symmetric about the x-z and y-z planes through the grasp).

    The centre of mass is ``cfg.com_offset`` when set, else the shape's own; the moments are the
    shape's about its own centre of mass in either case (see ``SceneConfig.com_offset``).
    """
    m, size = cfg.mass, cfg.size
    if cfg.shape == "box":
        com, inertia = np.zeros(3), _box_inertia(m, *size)
    elif cfg.shape == "prism":
        b, length, h, a = size
        # exact for the polynomial integrands (degree <= 3 in z)
        nodes, weights = np.polynomial.legendre.leggauss(4)
        z, wq = nodes * h / 2, weights * h / 2
        w = _prism_width(size, z)
        area = float(wq @ w)
        density = m / (area * length)
        zc = float(wq @ (w * z)) / area
        sxx = density * length * float(wq @ (w**3 / 12))  # integral of x^2 dm
        syy = density * length**3 / 12 * area  # of y^2 dm
        szz = density * length * float(wq @ (w * (z - zc) ** 2))  # of (z - zc)^2 dm
        com = np.array([0.0, 0.0, zc])
        inertia = np.array([syy + szz, sxx + szz, sxx + syy])
    else:  # hammer
        hx, hy, hl, head_y, side = size
        m_head = HAMMER_HEAD_FRACTION * m
        m_handle = m - m_head
        z_handle = HAMMER_GRIP_BELOW_TOP - hl / 2
        z_head = HAMMER_GRIP_BELOW_TOP - hl + side / 2  # flush with the handle's lower end
        zc = (m_handle * z_handle + m_head * z_head) / m
        inertia = _box_inertia(m_handle, hx, hy, hl) + _box_inertia(m_head, side, head_y, side)
        # parallel axes: both parts sit on the z axis, offset along z from the centre of mass
        shift = m_handle * (z_handle - zc) ** 2 + m_head * (z_head - zc) ** 2
        inertia = inertia + np.array([shift, shift, 0.0])
        com = np.array([0.0, 0.0, zc])
    if cfg.com_offset is not None:
        com = np.asarray(cfg.com_offset, dtype=float)
    return com, inertia


def _object_geoms(root: ET.Element, body: ET.Element, cfg: SceneConfig, contact: dict) -> None:
    """The object's collision geoms (mass and inertia come from the body's ``inertial``)."""
    colour = "0.85 0.45 0.2 1"
    if cfg.shape == "box":
        ET.SubElement(body, "geom", name="object", type="box", size=_fmt(np.asarray(cfg.size) / 2),
                      rgba=colour, **contact)  # fmt: skip
    elif cfg.shape == "prism":
        b, length, h, a = cfg.size
        corners = [(sx, sy) for sx in (-1, 1) for sy in (-1, 1)]
        verts = [(sx * w / 2, sy * length / 2, z) for z, w in ((-h / 2, b), (h / 2, a))
                 for sx, sy in corners]  # fmt: skip
        # an inline convex mesh: MuJoCo collides with its convex hull, the prism itself
        ET.SubElement(root.find("asset"), "mesh", name="object_prism",
                      vertex=" ".join(_fmt(v) for v in verts))  # fmt: skip
        ET.SubElement(body, "geom", name="object", type="mesh", mesh="object_prism",
                      rgba=colour, **contact)  # fmt: skip
    else:  # hammer: the gripped handle is "object"; the head hangs below
        hx, hy, hl, head_y, side = cfg.size
        top = HAMMER_GRIP_BELOW_TOP
        ET.SubElement(body, "geom", name="object", type="box", size=_fmt((hx / 2, hy / 2, hl / 2)),
                      pos=_fmt((0, 0, top - hl / 2)), rgba="0.7 0.5 0.3 1", **contact)  # fmt: skip
        ET.SubElement(body, "geom", name="object_head", type="box",
                      size=_fmt((side / 2, head_y / 2, side / 2)),
                      pos=_fmt((0, 0, top - hl + side / 2)), rgba="0.4 0.4 0.45 1",
                      **contact)  # fmt: skip
