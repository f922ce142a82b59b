"""The nominal fingertip grasp: pad contact points on the cuboid and the hand posture reaching them.

The thumb pad sits on the -x face of the object (world frame at reset), the first, middle and ring
finger pads on the +x face at y = +spacing, 0, -spacing, all at mid-height. Joint positions come
from damped least-squares IK on MuJoCo Jacobians with a soft pad-orientation term (pad normal
along the push direction). Solved once per object size on a scratch ``MjData``.
"""

from __future__ import annotations

import mujoco
import numpy as np

from envs.shadow_hand.controller import GraspTargets
from envs.shadow_hand.physics import DISTAL_COUPLING, SceneIndex

__all__ = ["solve_grasp_targets", "PAD_LOCAL"]

THUMB_PAD_Z = 0.022
# The thumb's distal joint is held flexed in the pinch: with a straight thumb its middle phalanx
# lies along the object face and touches it.
THUMB_DISTAL_FLEX = -0.35
# Pad point on each distal capsule (body frame): along the capsule axis, on its palmar side
# (fingers flex toward local -y, the thumb toward local -x).
PAD_LOCAL = {
    "th": np.array([-0.00918, 0.0, THUMB_PAD_Z]),
    "ff": np.array([0.0, -0.00705, 0.016]),
    "mf": np.array([0.0, -0.00705, 0.016]),
    "rf": np.array([0.0, -0.00705, 0.016]),
}
PAD_NORMAL_LOCAL = {
    "th": np.array([-1.0, 0.0, 0.0]),
    "ff": np.array([0.0, -1.0, 0.0]),
    "mf": np.array([0.0, -1.0, 0.0]),
    "rf": np.array([0.0, -1.0, 0.0]),
}
# Initial guesses (actuated joints) near the pinch found by a workspace search.
_SEED = {
    "th": np.array([0.31, 1.17, 0.1, 0.34, THUMB_DISTAL_FLEX]),
    "ff": np.array([0.0, 1.3, 0.3]),
    "mf": np.array([-0.2, 1.4, 0.2]),
    "rf": np.array([0.0, 1.3, 0.3]),
}


def solve_grasp_targets(
    model: mujoco.MjModel,
    size: tuple[float, ...],
    spacing: float = 0.025,
    finger_height: float = 0.006,
    thumb_height: float = 0.0,
    yaw: float = 0.0,
    orientation_weight: float = 0.005,
    iterations: int = 300,
) -> tuple[GraspTargets, float]:
    """Solve the nominal grasp for an object centred at the origin whose gripped faces are
    ``size[0]`` apart along the squeeze axis (a cuboid's full extents, or any sequence whose first
    entry is the grip width, m; the other entries are not used).

    Returns:
        The targets (mount frame) and the largest pad position error of the IK, m.
    """
    idx = SceneIndex(model)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    mount_pos = data.xpos[idx.mount_body].copy()
    mount_rot = data.xmat[idx.mount_body].reshape(3, 3).copy()
    half_w = size[0] / 2
    rows = {"th": 0.0, "ff": spacing / 2, "mf": -spacing / 2}
    cy, sy = np.cos(yaw), np.sin(yaw)
    rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    heights = {"th": thumb_height, "ff": finger_height, "mf": finger_height}

    pad_local, contact, push, posture = [], [], [], []
    worst = 0.0
    jacp = np.zeros((3, model.nv))
    jacr = np.zeros((3, model.nv))
    for fi in idx.fingers:
        f = fi.name
        sign = 1.0 if f == "th" else -1.0
        goal = rz @ np.array([-sign * half_w, rows[f], heights[f]])
        direction = rz @ np.array([sign, 0.0, 0.0])
        lo = model.jnt_range[model.dof_jntid[fi.dofs], 0]
        hi = model.jnt_range[model.dof_jntid[fi.dofs], 1]
        q = _SEED[f].copy()
        for _ in range(iterations):
            data.qpos[fi.qpos] = q
            if fi.distal_dof >= 0:
                data.qpos[model.jnt_qposadr[model.dof_jntid[fi.distal_dof]]] = (
                    DISTAL_COUPLING * q[-1]
                )
            mujoco.mj_kinematics(model, data)
            mujoco.mj_comPos(model, data)
            rot = data.xmat[fi.body].reshape(3, 3)
            point = data.xpos[fi.body] + rot @ PAD_LOCAL[f]
            normal = rot @ PAD_NORMAL_LOCAL[f]
            mujoco.mj_jac(model, data, jacp, jacr, point, fi.body)
            cols = list(fi.dofs)
            jp, jr = jacp[:, cols].copy(), jacr[:, cols].copy()
            if fi.distal_dof >= 0:
                jp[:, -1] += DISTAL_COUPLING * jacp[:, fi.distal_dof]
                jr[:, -1] += DISTAL_COUPLING * jacr[:, fi.distal_dof]
            if f == "th":  # distal joint held (see THUMB_DISTAL_FLEX)
                jp[:, -1] = 0.0
                jr[:, -1] = 0.0
            jn = -np.cross(normal, jr.T).T  # d normal / dq = omega x normal
            jac = np.vstack([jp, orientation_weight * jn])
            err = np.concatenate([goal - point, orientation_weight * (direction - normal)])
            dq = jac.T @ np.linalg.solve(jac @ jac.T + 1e-6 * np.eye(6), err)
            q = np.clip(q + 0.5 * dq, lo, hi)
        worst = max(worst, float(np.linalg.norm(goal - point)))
        # Keep the reachable pad position tangentially, on the face along the squeeze axis, so
        # that the runtime IK never fights for an unreachable point.
        reached = point - ((point - goal) @ direction) * direction
        pad_local.append(PAD_LOCAL[f])
        contact.append(mount_rot.T @ (reached - mount_pos))
        push.append(mount_rot.T @ direction)
        posture.append(q)
    targets = GraspTargets(
        pad_local=np.array(pad_local),
        contact=np.array(contact),
        push=np.array(push),
        posture=posture,
    )
    return targets, worst
