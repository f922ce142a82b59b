"""Low-level hand controller: u = [v_C (3), omega_C (3), F* (1)] at 10 Hz -> actuator commands.

Two independent parts, both run at the sensor rate (default 100 Hz) inside each control period:

* :class:`BaseDriver` moves the hand's 6-DoF base so that the grasp centroid follows the commanded
  velocity. The command is the velocity at the end of the period; the base ramps linearly to it
  (constant acceleration per period) and is driven by ``armature * acceleration`` plus a PD term on
  the planned trajectory, so the contact solver sees the true acceleration.
* :class:`FingerForceController` realizes per-finger forces from the force-closure distribution
  (:func:`torchrl_energy.grasp.internal_forces`): each fingertip pad point has a Cartesian target
  ``p0 + s d`` (nominal contact point plus a squeeze depth along the push direction, both in the
  hand frame), mapped to joint targets by damped least-squares IK on MuJoCo Jacobians; an integral
  loop on the *measured* normal force sets the depth ``s``, so the realized squeeze tracks F*
  without the offset of a position-anchored finger. The depth vector is kept orthogonal to the
  common translation of the grasp along the squeeze axis, which fixes the grasp's position there.
"""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np
import torch

from envs.shadow_hand.physics import DISTAL_COUPLING, GraspPhysics
from torchrl_energy.grasp import internal_forces

__all__ = ["BaseDriver", "ControllerConfig", "FingerForceController", "GraspTargets"]


@dataclasses.dataclass(frozen=True)
class ControllerConfig:
    """Gains of the low-level controller.

    Args:
        force_gain: integral gain of the normal-force loop, m / (N s).
        depth_limits: squeeze depth range (min, max), m.
        ik_damping: damped least-squares regulariser, m^2.
        posture_gain: null-space pull of the thumb toward its nominal posture, 1/step.
        base_bandwidth: PD bandwidth of the base around its planned trajectory, Hz.
        max_grasp_force: F* is clipped to [0, max_grasp_force], N.
    """

    force_gain: float = 0.04
    depth_limits: tuple[float, float] = (-0.01, 0.02)
    ik_damping: float = 1e-5
    posture_gain: float = 0.05
    base_bandwidth: float = 5.0
    max_grasp_force: float = 15.0


@dataclasses.dataclass
class GraspTargets:
    """Nominal grasp of one fingertip set, in the hand-mount frame.

    Attributes:
        pad_local: pad point on each distal body ``[F, 3]`` (body frame), m.
        contact: nominal contact point of each pad ``[F, 3]`` (mount frame), m.
        push: unit push direction of each fingertip on the object ``[F, 3]`` (mount frame).
        posture: nominal joint positions, one array per finger (actuated joints), rad.
    """

    pad_local: np.ndarray
    contact: np.ndarray
    push: np.ndarray
    posture: list[np.ndarray]

    def force_shares(self) -> np.ndarray:
        """Normal force of each fingertip per newton of F* (force-closure distribution) [F]."""
        f = internal_forces(
            torch.as_tensor(self.contact, dtype=torch.float64),
            torch.tensor(1.0, dtype=torch.float64),
            directions=torch.as_tensor(self.push, dtype=torch.float64),
        ).numpy()
        return np.einsum("ij,ij->i", f, self.push)


class BaseDriver:
    """Drives the 6-DoF base along a velocity-ramp trajectory (see module docstring)."""

    def __init__(self, physics: GraspPhysics, pivot: np.ndarray, bandwidth: float):
        idx = physics.index
        self._act = idx.base_actuators
        self._qadr = idx.base_qpos
        self._dadr = idx.base_dofs
        self._armature = idx.base_armature
        w = 2 * np.pi * bandwidth
        self._kp = self._armature * w * w
        self._kd = self._armature * 2 * w
        self._pivot0 = np.asarray(pivot, dtype=float)  # pivot at reset, world frame
        self.reset(physics)

    def reset(self, physics: GraspPhysics) -> None:
        self.q0 = physics.data.qpos[self._qadr].copy()
        self.v0 = np.zeros(6)
        self.acc = np.zeros(6)
        self.t0 = physics.data.time

    def command(self, physics: GraspPhysics, u_motion: np.ndarray, period: float) -> None:
        """Start a control period: reach centroid velocity ``u_motion`` [6] after ``period`` s."""
        now = physics.data.time
        q, v = self.planned(now)
        self.q0, self.v0, self.t0 = q, v, now
        qd_target = self._joint_velocity(q, v, np.asarray(u_motion, dtype=float), period)
        self.acc = (qd_target - v) / period

    def planned(self, t: float) -> tuple[np.ndarray, np.ndarray]:
        tau = t - self.t0
        return self.q0 + self.v0 * tau + 0.5 * self.acc * tau * tau, self.v0 + self.acc * tau

    def apply(self, physics: GraspPhysics, t_mid: float) -> None:
        """Set the base forces for the next sensor interval (evaluated at its midpoint)."""
        q_des, v_des = self.planned(t_mid)
        d = physics.data.ptr
        err_q = q_des - d.qpos[self._qadr]
        err_v = v_des - d.qvel[self._dadr]
        d.ctrl[self._act] = self._armature * self.acc + self._kp * err_q + self._kd * err_v

    def _joint_velocity(
        self, q: np.ndarray, v: np.ndarray, u: np.ndarray, period: float
    ) -> np.ndarray:
        """Base joint rates at the end of the period that give the centroid velocity v_C and
        angular velocity w there (hinge angles predicted for that instant)."""
        v_c, w = u[:3], u[3:]
        a, b = q[3], q[4]
        ca, sa, cb, sb = np.cos(a), np.sin(a), np.cos(b), np.sin(b)
        # w = da e_x + db Rx(a) e_y + dc Rx(a) Ry(b) e_z  (hinges x, then y, then z)
        e = np.array([[1.0, 0.0, sb], [0.0, ca, -sa * cb], [0.0, sa, ca * cb]])
        rates = np.linalg.solve(e, w)
        # The centroid is the world origin at reset; the hinges pivot about the wrist. Constant
        # acceleration over the period: the angles advance by the mean of the two rates.
        angles = q[3:] + 0.5 * (v[3:] + rates) * period
        rot = _rot_xyz(*angles)
        lever = rot @ (-self._pivot0)  # centroid - pivot
        v_slide = v_c - np.cross(w, lever)
        return np.concatenate([v_slide, rates])


def _rot_xyz(a: float, b: float, c: float) -> np.ndarray:
    ca, sa, cb, sb, cc, sc = np.cos(a), np.sin(a), np.cos(b), np.sin(b), np.cos(c), np.sin(c)
    rx = np.array([[1, 0, 0], [0, ca, -sa], [0, sa, ca]])
    ry = np.array([[cb, 0, sb], [0, 1, 0], [-sb, 0, cb]])
    rz = np.array([[cc, -sc, 0], [sc, cc, 0], [0, 0, 1]])
    return rx @ ry @ rz


class FingerForceController:
    """Per-finger normal-force loops on Cartesian pad targets (see module docstring)."""

    def __init__(self, physics: GraspPhysics, targets: GraspTargets, cfg: ControllerConfig):
        self.cfg = cfg
        self.targets = targets
        self._fingers = physics.index.fingers
        self._shares = targets.force_shares()
        # common translation along the squeeze axis: every target shifts by a u -> s_i += a (d_i.u)
        axis = targets.push[0] / np.linalg.norm(targets.push[0])
        self._common = targets.push @ axis
        self._common /= np.linalg.norm(self._common)
        self._jacp = np.zeros((3, physics.model.nv))
        # Per-finger arrays padded to the largest chain (the thumb's 5 actuated joints).
        n, width = len(self._fingers), max(len(fi.dofs) for fi in self._fingers)
        self._jac_batch = np.zeros((n, 3, width))
        self._points = np.zeros((n, 3))
        self._pad_mask = np.zeros((n, width))
        self._bias_mask = np.zeros((n, width))
        self._qpos_pad = np.zeros((n, width), dtype=int)
        self._posture_pad = np.zeros((n, width))
        lo, hi = np.zeros((n, width)), np.zeros((n, width))
        ctrlrange = physics.model.actuator_ctrlrange
        for i, fi in enumerate(self._fingers):
            k = len(fi.dofs)
            self._pad_mask[i, :k] = 1.0
            self._bias_mask[i, :k] = 1.0 if k > 3 else 0.0  # only the redundant thumb
            self._qpos_pad[i, :k] = fi.qpos
            self._posture_pad[i, :k] = targets.posture[i]
            lo[i, :k], hi[i, :k] = ctrlrange[fi.actuators, 0], ctrlrange[fi.actuators, 1]
        self._ctrl_lo_pad, self._ctrl_hi_pad = lo, hi
        self._act_flat = np.concatenate([fi.actuators for fi in self._fingers])
        self._active = self._pad_mask.astype(bool)
        self._damping = cfg.ik_damping * np.eye(3)
        self.reset()

    def reset(self, depth: np.ndarray | None = None) -> None:
        n = len(self._fingers)
        self.depth = np.zeros(n) if depth is None else np.asarray(depth, dtype=float).copy()
        self.desired = np.zeros(n)

    @property
    def shares(self) -> np.ndarray:
        """Normal force of each fingertip per newton of F* [F] (force closure)."""
        return self._shares

    def set_grasp_force(self, grasp_force: float) -> None:
        f = float(np.clip(grasp_force, 0.0, self.cfg.max_grasp_force))
        self.desired = f * self._shares

    def set_finger_forces(self, forces: np.ndarray) -> None:
        """Per-finger normal force targets [F], N, each clipped to [0, max_grasp_force]."""
        forces = np.asarray(forces, dtype=float).reshape(-1)
        if forces.shape != self._shares.shape:
            raise ValueError(f"finger forces need {len(self._shares)} values, got {len(forces)}")
        self.desired = np.clip(forces, 0.0, self.cfg.max_grasp_force)

    def measured_normal(self, physics: GraspPhysics, force: np.ndarray | None = None) -> np.ndarray:
        """Normal force of each fingertip along its push direction, N ([F]).

        ``force``: fingertip forces on the object [F, 3] already read from the sensors.
        """
        if force is None:
            force = physics.tip_contacts()[1]
        rot = physics.data.xmat[physics.index.mount_body].reshape(3, 3)
        return np.einsum("ij,ij->i", force, self.targets.push @ rot.T)

    def apply(self, physics: GraspPhysics, dt: float, force: np.ndarray | None = None) -> None:
        """One sensor-rate update: force loop, Cartesian targets, IK, actuator targets.

        All fingers are solved in one batch: Jacobians are padded to the thumb's 5 columns (zero
        columns give zero joint motion), and the damped least-squares system
        (J J^T + lambda I) x = [e, J b] yields both the task step and the thumb's null-space
        projection of the posture bias b.
        """
        m, d = physics.model.ptr, physics.data.ptr
        cfg = self.cfg
        normal = self.measured_normal(physics, force)
        depth = self.depth + cfg.force_gain * dt * (self.desired - normal)
        depth -= (depth @ self._common) * self._common
        self.depth = np.clip(depth, *cfg.depth_limits)

        mb = physics.index.mount_body
        rot = d.xmat[mb].reshape(3, 3)
        goal = d.xpos[mb] + (self.targets.contact + self.depth[:, None] * self.targets.push) @ rot.T
        jac = self._jac_batch
        jac[:] = 0.0
        for i, fi in enumerate(self._fingers):
            mujoco.mj_jac(m, d, self._jacp, None, self._pad_world(d, i), fi.body)
            jac[i, :, : len(fi.dofs)] = self._jacp[:, fi.dofs]
            if fi.distal_dof >= 0:  # the passive distal joint follows J1
                jac[i, :, len(fi.dofs) - 1] += DISTAL_COUPLING * self._jacp[:, fi.distal_dof]
        q = d.qpos[self._qpos_pad] * self._pad_mask
        err = goal - self._points
        bias = cfg.posture_gain * (self._posture_pad - q) * self._bias_mask
        jb = np.einsum("fij,fj->fi", jac, bias)
        lhs = np.einsum("fij,fkj->fik", jac, jac) + self._damping
        sol = np.linalg.solve(lhs, np.stack([err, jb], axis=-1))  # [F, 3, 2]
        jt = jac.transpose(0, 2, 1)
        dq = np.einsum("fji,fi->fj", jt, sol[..., 0] - sol[..., 1]) + bias
        target = np.clip(q + dq, self._ctrl_lo_pad, self._ctrl_hi_pad)
        d.ctrl[self._act_flat] = target[self._active]

    def _pad_world(self, d, i: int) -> np.ndarray:
        body = self._fingers[i].body
        self._points[i] = d.xpos[body] + d.xmat[body].reshape(3, 3) @ self.targets.pad_local[i]
        return self._points[i]
