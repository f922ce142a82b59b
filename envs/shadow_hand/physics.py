"""dm_control ``Physics`` of the grasp scene with named accessors, so task code reads as physics.

The accessors return views or small copies of ``mjData`` through index arrays resolved once per
model: they sit on the sensor-rate hot path and avoid dm_control's string-indexed ``named`` views.
:attr:`GraspPhysics.views` goes one step further for the per-sample loop (controller, recording):
the raw ``mjModel``/``mjData`` and their arrays, bound once, so a sample pays no wrapper lookups.
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np
from dm_control import mujoco as dm_mujoco

from envs.shadow_hand.scene import BASE_JOINTS, GRASP_FINGERS

__all__ = ["DataViews", "GraspPhysics", "SceneIndex"]

# Actuated joints of each grasping finger, in chain order. The distal J0 joints are unactuated:
# a slack tendon couples them to J1 (J0 ~ DISTAL_COUPLING * J1).
FINGER_JOINTS: dict[str, tuple[str, ...]] = {
    "th": ("THJ4", "THJ3", "THJ2", "THJ1", "THJ0"),
    "ff": ("FFJ3", "FFJ2", "FFJ1"),
    "mf": ("MFJ3", "MFJ2", "MFJ1"),
    "rf": ("RFJ3", "RFJ2", "RFJ1"),
}
DISTAL_COUPLING = 0.00805 / 0.00705  # tendon T_XXJ1c coefficients


@dataclasses.dataclass
class FingerIndex:
    """Indices of one grasping finger in a compiled model."""

    name: str
    body: int  # distal body id
    geom: int  # distal capsule geom id
    dofs: np.ndarray  # dof addresses of the actuated joints
    qpos: np.ndarray  # qpos addresses of the actuated joints
    distal_dof: int  # dof address of the passive distal joint (-1 for the thumb)
    actuators: np.ndarray  # actuator ids, aligned with ``dofs``
    sensor: int  # sensordata address of the fingertip contact sensor (found, force, pos)


class SceneIndex:
    """Model indices used by the controller and the sensors, resolved once."""

    def __init__(self, model: mujoco.MjModel):
        def jid(name: str) -> int:
            return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)

        self.fingers: list[FingerIndex] = []
        for f in GRASP_FINGERS:
            joints = [jid(f"robot0:{j}") for j in FINGER_JOINTS[f]]
            acts = [
                mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, f"robot0:A_{j}")
                for j in FINGER_JOINTS[f]
            ]
            distal = -1 if f == "th" else int(model.jnt_dofadr[jid(f"robot0:{f.upper()}J0")])
            sens = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SENSOR, f"tip_{f}")
            self.fingers.append(
                FingerIndex(
                    name=f,
                    body=mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f"robot0:{f}distal"),
                    geom=mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, f"robot0:C_{f}distal"),
                    dofs=np.array([model.jnt_dofadr[j] for j in joints]),
                    qpos=np.array([model.jnt_qposadr[j] for j in joints]),
                    distal_dof=distal,
                    actuators=np.array(acts),
                    sensor=int(model.sensor_adr[sens]),
                )
            )
        base = [jid(n) for n in BASE_JOINTS]
        self.base_qpos = np.array([model.jnt_qposadr[j] for j in base])
        self.base_dofs = np.array([model.jnt_dofadr[j] for j in base])
        self.base_actuators = np.array(
            [mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_ACTUATOR, f"A_{n}") for n in BASE_JOINTS]
        )
        self.base_armature = model.dof_armature[self.base_dofs].copy()
        obj_joint = jid("object_free")
        self.object_qpos = int(model.jnt_qposadr[obj_joint])
        self.object_dof = int(model.jnt_dofadr[obj_joint])
        self.object_body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "object")
        self.object_geom = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "object")
        self.mount_body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "robot0:hand mount")
        hand_joints = [
            j
            for j in range(model.njnt)
            if mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, j).startswith("robot0:")
        ]
        self.hand_qpos = np.array([model.jnt_qposadr[j] for j in hand_joints])
        self.hand_dofs = np.array([model.jnt_dofadr[j] for j in hand_joints])
        self.hand_joint_names = [
            mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, j) for j in hand_joints
        ]
        # sensordata slices: per finger [found, fx, fy, fz, px, py, pz]
        self.tip_sensor = np.array([fi.sensor for fi in self.fingers])
        self.tip_block = self.tip_sensor[:, None] + np.arange(7)
        self.tip_bodies = np.array([fi.body for fi in self.fingers])


class DataViews:
    """The raw ``mjModel``/``mjData`` of a physics and views of the ``mjData`` arrays the
    sensor-rate loop reads and writes, fetched once: each dm_control wrapper lookup
    (``physics.data.ptr.xpos``) costs about a microsecond, and a sample makes dozens. The views
    alias ``mjData``'s buffers, which live as long as that ``mjData`` (rebound on a reload)."""

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, index: SceneIndex):
        self.model, self.data = model, data
        self.qpos, self.qvel, self.ctrl = data.qpos, data.qvel, data.ctrl
        self.xpos, self.xquat, self.sensordata = data.xpos, data.xquat, data.sensordata
        self.xmat = data.xmat  # [nbody, 9]
        mount = index.mount_body
        self.mount_pos = data.xpos[mount]  # [3] world
        self.mount_rot = data.xmat[mount].reshape(3, 3)  # world <- mount
        self.mount_rot_t = self.mount_rot.T  # mount <- world


class GraspPhysics(dm_mujoco.Physics):
    """Physics of the Shadow Hand grasp scene."""

    _index: SceneIndex | None = None
    _views: DataViews | None = None

    @property
    def index(self) -> SceneIndex:
        if self._index is None:
            self._index = SceneIndex(self.model.ptr)
        return self._index

    @property
    def views(self) -> DataViews:
        """Raw model/data and cached array views for the hot loop (see :class:`DataViews`);
        rebuilt after dm_control replaces the data (every replacement goes through
        ``_reload_from_data``)."""
        if self._views is None:
            self._views = DataViews(self.model.ptr, self.data.ptr, self.index)
        return self._views

    def _reload_from_data(self, data):  # dm_control hook: the model may have changed
        super()._reload_from_data(data)
        self._index = None
        self._views = None

    # --- object (ground truth, for evaluation and the observed-state baselines only) ---
    def object_position(self) -> np.ndarray:
        """Object centre, world frame, m, from the last forward pass (the same instant as the
        sensors and the fingertip kinematics; ``qpos`` is one step ahead after ``mj_step``)."""
        return self.data.xpos[self.index.object_body].copy()

    def object_quaternion(self) -> np.ndarray:
        """Object orientation quaternion (w, x, y, z)."""
        i = self.index.object_qpos
        return self.data.qpos[i + 3 : i + 7].copy()

    def object_velocity(self) -> np.ndarray:
        """Object [linear (world, m/s), angular (body frame of the free joint, rad/s)]."""
        i = self.index.object_dof
        return self.data.qvel[i : i + 6].copy()

    def object_mass(self) -> float:
        return float(self.model.body_mass[self.index.object_body])

    # --- hand ---
    def mount_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """Hand mount position (m) and rotation matrix (world <- mount)."""
        b = self.index.mount_body
        return self.data.xpos[b].copy(), self.data.xmat[b].reshape(3, 3).copy()

    def hand_qpos(self) -> np.ndarray:
        """Hand joint positions (the 22 finger and thumb joints), rad."""
        return self.data.qpos[self.index.hand_qpos].copy()

    def base_qpos(self) -> np.ndarray:
        return self.data.qpos[self.index.base_qpos].copy()

    def base_qvel(self) -> np.ndarray:
        return self.data.qvel[self.index.base_dofs].copy()

    def fingertip_frames(self) -> tuple[np.ndarray, np.ndarray]:
        """Per grasping fingertip: distal body position [F, 3] (world, m) and rotation [F, 3, 3]
        (world <- fingertip), by forward kinematics of the current joint positions (the last
        forward pass, the same instant as the contact sensors)."""
        b = self.index.tip_bodies
        return self.data.xpos[b].copy(), self.data.xmat[b].reshape(-1, 3, 3).copy()

    # --- fingertip contact sensors ---
    def tip_contacts(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per grasping fingertip (GRASP_FINGERS order): contact flag [F], force on the object
        [F, 3] (world, N) and force-weighted contact point [F, 3] (world, m).

        Values are those of the last forward pass (the state at the start of the last step).
        """
        block = self.views.sensordata[self.index.tip_block]
        return block[:, 0] > 0, block[:, 1:4], block[:, 4:7]
