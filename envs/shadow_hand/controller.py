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
from numpy.linalg import _umath_linalg

try:  # the C functions np.einsum (optimize=False) and np.clip end in: same kernels, same bits,
    # without the ~3 us Python wrapper per call that the sensor-rate loop pays a dozen times
    from numpy._core.multiarray import c_einsum as _einsum
    from numpy._core.umath import clip as _clip
except ImportError:  # pragma: no cover - another numpy layout
    _einsum, _clip = np.einsum, np.clip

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
        self._plan_key: tuple = (None, None, None)  # (acc, q0, v0) the cached terms are of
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
        """Set the base forces for the next sensor interval (evaluated at its midpoint).

        :meth:`planned` and the PD law written out in Python floats over the 6 joints, with the
        terms that only change with ``acc`` (``0.5 acc``, ``armature acc``) computed once per
        period: elementwise float64 arithmetic is IEEE-exact in Python as in numpy, so these are
        the same operations in the same order, hence the same bits, without a dozen numpy calls
        on 6-vectors per sample."""
        acc, key = self.acc, (self.acc, self.q0, self.v0)
        if any(x is not y for x, y in zip(key, self._plan_key, strict=True)):  # a new period
            # (command and reset replace these arrays, never mutate them)
            self._plan_key, self._plan = key, (
                self.q0.tolist(), self.v0.tolist(), acc.tolist(), (0.5 * acc).tolist(),
                (self._armature * acc).tolist(), self._kp.tolist(), self._kd.tolist(),
            )  # fmt: skip
        q0, v0, a, half_a, feedforward, kp, kd = self._plan
        tau = t_mid - self.t0
        v = physics.views
        qpos, qvel = v.qpos[self._qadr].tolist(), v.qvel[self._dadr].tolist()
        v.ctrl[self._act] = [
            f + p * ((q + w * tau + h * tau * tau) - x) + g * ((w + c * tau) - y)
            for q, w, c, h, f, p, g, x, y in zip(
                q0, v0, a, half_a, feedforward, kp, kd, qpos, qvel, strict=True
            )
        ]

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
        rates = _umath_linalg.solve1(e, w, signature="dd->d")  # np.linalg.solve (see _solve)
        # The centroid is the world origin at reset; the hinges pivot about the wrist. Constant
        # acceleration over the period: the angles advance by the mean of the two rates.
        angles = q[3:] + 0.5 * (v[3:] + rates) * period
        rot = _rot_xyz(*angles)
        lever = rot @ (-self._pivot0)  # centroid - pivot
        v_slide = [x - y for x, y in zip(v_c.tolist(), _cross3(w, lever), strict=True)]
        return np.array(v_slide + rates.tolist())


def _cross3(a: np.ndarray, b: np.ndarray) -> list[float]:
    """``np.cross`` of two float64 3-vectors in Python floats: numpy's operations in numpy's
    order (``a1 b2 - a2 b1``, ...), so the same bits, for a tenth of its cost."""
    (a0, a1, a2), (b0, b1, b2) = a.tolist(), b.tolist()
    return [a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0]


def _rot_xyz(a: float, b: float, c: float) -> np.ndarray:
    # numpy's sin/cos (not math's: they may round differently), as Python floats, which
    # np.array takes faster than numpy scalars
    ca, sa, cb, sb = float(np.cos(a)), float(np.sin(a)), float(np.cos(b)), float(np.sin(b))
    cc, sc = float(np.cos(c)), float(np.sin(c))
    rx = np.array([[1, 0, 0], [0, ca, -sa], [0, sa, ca]])
    ry = np.array([[cb, 0, sb], [0, 1, 0], [-sb, 0, cb]])
    rz = np.array([[cc, -sc, 0], [sc, cc, 0], [0, 0, 1]])
    return rx @ ry @ rz


class FingerForceController:
    """Per-finger normal-force loops on Cartesian pad targets (see module docstring).

    :meth:`apply` runs at the sensor rate, so its per-sample work is a fixed, short sequence of
    batched numpy calls over index arrays built here (a call costs microseconds, the arithmetic
    nanoseconds). Each batched call does the same floating-point operations, on operands of the
    same memory layout, as the per-finger code it replaced, so the results are bit-identical
    (``tests/test_env_speed_equivalence.py`` checks it against a per-finger reference).
    """

    def __init__(self, physics: GraspPhysics, targets: GraspTargets, cfg: ControllerConfig):
        self.cfg = cfg
        self.targets = targets
        self._fingers = physics.index.fingers
        self._shares = targets.force_shares()
        # common translation along the squeeze axis: every target shifts by a u -> s_i += a (d_i.u)
        axis = targets.push[0] / np.linalg.norm(targets.push[0])
        self._common = targets.push @ axis
        self._common /= np.linalg.norm(self._common)
        nv = physics.model.nv
        # Per-finger arrays padded to the largest chain (the thumb's 5 actuated joints).
        n, width = len(self._fingers), max(len(fi.dofs) for fi in self._fingers)
        self._points = np.zeros((n, 3))
        self._pad_mask = np.zeros((n, width))
        self._bias_mask = np.zeros((n, width))
        self._qpos_pad = np.zeros((n, width), dtype=int)
        self._posture_pad = np.zeros((n, width))
        lo, hi = np.zeros((n, width)), np.zeros((n, width))
        ctrlrange = physics.model.actuator_ctrlrange
        # mj_jac writes finger i's [3, nv] Jacobian into block i of one flat buffer whose last
        # element is never written (always +0.0): one gather then builds the padded [F, 3, W]
        # batch, its padding columns reading that zero as the zero-filled batch did.
        self._jac_flat = np.zeros(n * 3 * nv + 1)
        self._jac_blocks = [self._jac_flat[i * 3 * nv : (i + 1) * 3 * nv].reshape(3, nv)
                            for i in range(n)]  # fmt: skip
        gather = np.full((n, 3, width), n * 3 * nv)
        couple_dst, couple_src = [], []  # flat [F, 3, W] entry of J1's column, distal column
        rows = np.arange(3)[:, None] * nv
        for i, fi in enumerate(self._fingers):
            k = len(fi.dofs)
            self._pad_mask[i, :k] = 1.0
            self._bias_mask[i, :k] = 1.0 if k > 3 else 0.0  # only the redundant thumb
            self._qpos_pad[i, :k] = fi.qpos
            self._posture_pad[i, :k] = targets.posture[i]
            lo[i, :k], hi[i, :k] = ctrlrange[fi.actuators, 0], ctrlrange[fi.actuators, 1]
            gather[i, :, :k] = i * 3 * nv + rows + np.asarray(fi.dofs)
            if fi.distal_dof >= 0:  # the passive distal joint follows J1
                couple_dst.extend((i * 3 + r) * width + k - 1 for r in range(3))
                couple_src.extend(i * 3 * nv + rows[:, 0] + fi.distal_dof)
        self._gather = gather
        self._couple_dst, self._couple_src = np.array(couple_dst, int), np.array(couple_src, int)
        self._ctrl_lo_pad, self._ctrl_hi_pad = lo, hi
        self._act_flat = np.concatenate([fi.actuators for fi in self._fingers])
        self._active = self._pad_mask.astype(bool)
        self._active_flat = np.flatnonzero(self._active)  # target[active] as one flat take
        self._tip_bodies = np.array([fi.body for fi in self._fingers])
        self._pad_local = np.asarray(targets.pad_local, dtype=float)[:, :, None]  # [F, 3, 1]
        self._tip_rot9 = np.zeros((n, 9))  # fingertip rotations, world <- tip, as read
        self._tip_rot = self._tip_rot9.reshape(n, 3, 3)
        self._tip_offset = np.zeros((n, 3, 1))  # R_tip @ pad_local
        self._tip_offset0 = self._tip_offset[..., 0]
        self._damping = cfg.ik_damping * np.eye(3)
        self._rhs = np.zeros((n, 3, 2))  # [e, J b] of the damped least-squares systems
        self._rhs_e, self._rhs_b = self._rhs[..., 0], self._rhs[..., 1]
        self._jac = np.zeros((n, 3, width))  # the padded batch, rebuilt by each apply
        self._jac_1d = self._jac.reshape(-1)
        # (output block, pad point view, body) of each finger's mj_jac call
        self._jac_calls = list(
            zip(self._jac_blocks, self._points, self._tip_bodies.tolist(), strict=True)
        )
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
        return _einsum("ij,ij->i", force, self.targets.push @ physics.views.mount_rot_t)

    def pad_points(self, physics: GraspPhysics, out: np.ndarray | None = None) -> np.ndarray:
        """Each fingertip's pad point, world [F, 3] (m), from the last forward pass. One stacked
        matmul does every finger's ``R_tip @ pad_local`` 3x3 @ 3 product, the same product (and
        bits) as one matmul per finger."""
        v = physics.views
        v.xmat.take(self._tip_bodies, axis=0, out=self._tip_rot9)
        np.matmul(self._tip_rot, self._pad_local, out=self._tip_offset)
        return np.add(v.xpos[self._tip_bodies], self._tip_offset0, out=out)

    def apply(self, physics: GraspPhysics, dt: float, force: np.ndarray | None = None) -> None:
        """One sensor-rate update: force loop, Cartesian targets, IK, actuator targets.

        All fingers are solved in one batch: Jacobians are padded to the thumb's 5 columns (zero
        columns give zero joint motion), and the damped least-squares system
        (J J^T + lambda I) x = [e, J b] yields both the task step and the thumb's null-space
        projection of the posture bias b.
        """
        v = physics.views
        m, d = v.model, v.data
        cfg = self.cfg
        if force is None:
            force = physics.tip_contacts()[1]
        push, rot_t = self.targets.push, v.mount_rot_t
        normal = _einsum("ij,ij->i", force, push @ rot_t)
        depth = self.depth + cfg.force_gain * dt * (self.desired - normal)
        depth -= (depth @ self._common) * self._common
        self.depth = depth = _clip(depth, *cfg.depth_limits)

        goal = v.mount_pos + (self.targets.contact + depth[:, None] * push) @ rot_t
        points = self.pad_points(physics, out=self._points)
        for block, point, body in self._jac_calls:
            mujoco.mj_jac(m, d, block, None, point, body)
        jac = self._jac_flat.take(self._gather, out=self._jac)  # [F, 3, W]
        self._jac_1d[self._couple_dst] += DISTAL_COUPLING * self._jac_flat[self._couple_src]
        q = v.qpos[self._qpos_pad] * self._pad_mask
        bias = cfg.posture_gain * (self._posture_pad - q) * self._bias_mask
        np.subtract(goal, points, out=self._rhs_e)  # the task-space error e
        self._rhs_b[...] = _einsum("fij,fj->fi", jac, bias)  # (out= would change its strides)
        lhs = _einsum("fij,fkj->fik", jac, jac) + self._damping
        sol = _solve(lhs, self._rhs)  # [F, 3, 2]
        # J^T (x_e - x_b): "fij,fi->fj" on J is "fji,fi->fj" on its transpose view, label for
        # label the same strides
        dq = _einsum("fij,fi->fj", jac, sol[..., 0] - sol[..., 1]) + bias
        target = _clip(q + dq, self._ctrl_lo_pad, self._ctrl_hi_pad)
        v.ctrl[self._act_flat] = target.take(self._active_flat)


def _solve(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``np.linalg.solve`` for stacked float64 systems without its per-call argument checks
    (~15 us): the same LAPACK gufunc on the same inputs, hence the same bits. The controller's
    systems J J^T + lambda I are positive definite, so the singular-matrix error it skips (here
    a NaN result and a RuntimeWarning) cannot arise; nor for the base's hinge-rate system, whose
    determinant cos(b) is never exactly 0 in floating point."""
    return _umath_linalg.solve(a, b, signature="dd->d")
