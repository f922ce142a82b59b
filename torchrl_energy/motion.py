"""Nominal motion generator: the paper's Z-lift, XZ-circle and Y-rotate, queryable at any time.

Each motion is a periodic trajectory of the grasp centroid C(t) and orientation Theta(t)
(rotation vector, world frame), started from rest: the phase phi(t) accelerates smoothly from 0
to the nominal rate omega = 2 pi / period over the first ``ramp`` seconds (smoothstep on the phase
rate), then runs at omega. After the ramp the motion repeats every period and returns to its
start whenever phi is a multiple of 2 pi.

* ``z_lift``:   C = [0, 0, A (1 - cos phi)]                       (A = amplitude, m)
* ``xz_circle``: C = [A sin phi, 0, A (1 - cos phi)]              (circle of radius A, m)
* ``y_rotate``: Theta = [0, A sin phi, 0] (A in rad) about a pivot offset from the centroid, so
  C = pivot + R_y(theta) (C_0 - pivot) moves on an arc (the hand turns about its wrist).

Default periods differ per motion (``DEFAULT_PERIOD``) so that each loads the grasp differently:
Z-lift 4 cm at 0.8 s -> peak A omega^2 = 2.47 m/s^2; XZ-circle 4 cm at 0.7 s -> 3.22 m/s^2 (and a
horizontal load the squeeze must carry); Y-rotate 25 deg about the wrist (11 cm lever) at 1.2 s
-> 1.4 m/s^2 but a gravity direction that turns 25 deg in the hand. Inertial loads are then a
quarter to a third of the weight, so the holding force depends on the motion. Y-rotate is slower
because at 0.8-1.0 s the simulated box creeps in the hand at every force (a soft-contact solver
effect, see ``docs/RESULTS.md``).

The control signal of a step is u = [v_C (3), omega_C (3)] at the *end* of the control period
(`command`); a controller that ramps linearly to it tracks C(t) with piecewise-constant
acceleration.
"""

from __future__ import annotations

import dataclasses
import math

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

__all__ = ["DEFAULT_PERIOD", "MOTIONS", "MotionPolicy", "NominalMotion", "MotionState"]

MOTIONS = ("z_lift", "xz_circle", "y_rotate")
DEFAULT_PERIOD = {"z_lift": 0.8, "xz_circle": 0.7, "y_rotate": 1.2}  # s


@dataclasses.dataclass
class MotionState:
    """Centroid kinematics at query times ``[*T]`` (world frame, z up)."""

    position: torch.Tensor  # [*T, 3] C(t) - C(0), m
    velocity: torch.Tensor  # [*T, 3] m/s
    acceleration: torch.Tensor  # [*T, 3] m/s^2
    rotation: torch.Tensor  # [*T, 3] rotation vector Theta(t), rad
    angular_velocity: torch.Tensor  # [*T, 3] rad/s


@dataclasses.dataclass(frozen=True)
class NominalMotion:
    """A periodic nominal motion of the grasp centroid.

    Args:
        kind: one of ``MOTIONS``.
        amplitude: m for ``z_lift`` / ``xz_circle`` (half the peak-to-peak travel / the radius),
            rad for ``y_rotate``. Default per kind when None: 0.04 m, 0.04 m, 25 deg.
        period: s, > 0. Default per kind when None: ``DEFAULT_PERIOD``.
        ramp: s, time over which the phase rate rises from 0 to 2 pi / period (>= 0).
        pivot: ``y_rotate`` only: pivot minus centroid at t = 0, world frame, m.
    """

    kind: str = "z_lift"
    amplitude: float | None = None
    period: float | None = None
    ramp: float = 0.8
    pivot: tuple[float, float, float] = (-0.061, 0.0, 0.095)

    def __post_init__(self) -> None:
        if self.kind not in MOTIONS:
            raise ValueError(f"motion.kind must be one of {MOTIONS}, got {self.kind!r}")
        if self.period is None:
            object.__setattr__(self, "period", DEFAULT_PERIOD[self.kind])
        if not self.period > 0:
            raise ValueError(f"motion.period must be > 0 s, got {self.period}")
        if not self.ramp >= 0:
            raise ValueError(f"motion.ramp must be >= 0 s, got {self.ramp}")
        if self.amplitude is None:
            default = math.radians(25.0) if self.kind == "y_rotate" else 0.04
            object.__setattr__(self, "amplitude", default)
        if not self.amplitude >= 0:
            raise ValueError(f"motion.amplitude must be >= 0, got {self.amplitude}")

    @property
    def omega(self) -> float:
        return 2 * math.pi / self.period

    def phase(self, t: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """phi, dphi/dt, d2phi/dt2 at times ``t`` (s)."""
        t = torch.as_tensor(t, dtype=torch.float64).clamp_min(0.0)
        w, tr = self.omega, self.ramp
        if tr == 0:
            return w * t, torch.full_like(t, w), torch.zeros_like(t)
        u = (t / tr).clamp(max=1.0)
        in_ramp = t < tr
        phi = torch.where(in_ramp, w * tr * (u**3 - u**4 / 2), w * (tr / 2 + (t - tr)))
        dphi = torch.where(in_ramp, w * (3 * u**2 - 2 * u**3), torch.full_like(t, w))
        ddphi = torch.where(in_ramp, w * (6 * u - 6 * u**2) / tr, torch.zeros_like(t))
        return phi, dphi, ddphi

    def state(self, t: torch.Tensor) -> MotionState:
        """Centroid kinematics at times ``t`` (any shape, s)."""
        phi, dphi, ddphi = self.phase(t)
        a = self.amplitude
        s, c = torch.sin(phi), torch.cos(phi)
        zero = torch.zeros_like(phi)
        if self.kind == "z_lift":
            pos = torch.stack([zero, zero, a * (1 - c)], -1)
            vel = torch.stack([zero, zero, a * s * dphi], -1)
            acc = torch.stack([zero, zero, a * (c * dphi**2 + s * ddphi)], -1)
            rot = torch.zeros_like(pos)
            angvel = torch.zeros_like(pos)
        elif self.kind == "xz_circle":
            pos = torch.stack([a * s, zero, a * (1 - c)], -1)
            vel = torch.stack([a * c * dphi, zero, a * s * dphi], -1)
            acc = torch.stack(
                [a * (-s * dphi**2 + c * ddphi), zero, a * (c * dphi**2 + s * ddphi)], -1
            )
            rot = torch.zeros_like(pos)
            angvel = torch.zeros_like(pos)
        else:  # y_rotate: theta = a sin(phi) about world y through the pivot
            theta = a * s
            dtheta = a * c * dphi
            ddtheta = a * (-s * dphi**2 + c * ddphi)
            px, _, pz = self.pivot
            # lever r = C - pivot, rotated about y: r(theta) = R_y(theta) r0
            r0x, r0z = -px, -pz
            ct, st = torch.cos(theta), torch.sin(theta)
            rx = ct * r0x + st * r0z
            rz = -st * r0x + ct * r0z
            pos = torch.stack([rx - r0x, zero, rz - r0z], -1)
            # v = omega x r with omega = (0, dtheta, 0): (dtheta rz, 0, -dtheta rx)
            vel = torch.stack([dtheta * rz, zero, -dtheta * rx], -1)
            acc = torch.stack(
                [ddtheta * rz - dtheta**2 * rx, zero, -ddtheta * rx - dtheta**2 * rz], -1
            )
            rot = torch.stack([zero, theta, zero], -1)
            angvel = torch.stack([zero, dtheta, zero], -1)
        return MotionState(pos, vel, acc, rot, angvel)

    def command(self, t: torch.Tensor) -> torch.Tensor:
        """u[..., :6] = [v_C, omega_C] at times ``t`` (pass the end of each control period)."""
        st = self.state(t)
        return torch.cat([st.velocity, st.angular_velocity], -1)

    def peak_acceleration(self, samples: int = 2000) -> float:
        """Largest |C''(t)| over one steady-state period, m/s^2."""
        t = self.ramp + torch.linspace(0, self.period, samples, dtype=torch.float64)
        return float(self.state(t).acceleration.norm(dim=-1).max())


class MotionPolicy(TensorDictModuleBase):
    """TensorDict policy: the nominal motion drives ``action[..., :6]``, F* is constant.

    Reads the tactile sample times of the last window (``time_key``, ``[*B, W]``) and writes
    ``action`` ``[*B, 7]`` = [v_C, omega_C] at the end of the next control period and
    ``grasp_force`` in the last entry (the fixed-force baseline; a planner downstream in a
    ``TensorDictSequential`` overwrites ``action[..., 6]``).
    """

    def __init__(
        self,
        motion: NominalMotion,
        control_period: float = 0.1,
        grasp_force: float = 0.0,
        time_key: str | tuple[str, ...] = ("tactile", "time"),
        action_key: str | tuple[str, ...] = "action",
    ):
        super().__init__()
        if not control_period > 0:
            raise ValueError(f"control_period must be > 0 s, got {control_period}")
        if not (math.isfinite(grasp_force) and grasp_force >= 0):
            raise ValueError(f"grasp_force must be a finite force >= 0 N, got {grasp_force}")
        self.motion = motion
        self.control_period = control_period
        self.grasp_force = grasp_force
        self.time_key, self.action_key = time_key, action_key
        self.in_keys = [time_key]
        self.out_keys = [action_key]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        time = tensordict.get(self.time_key)
        t_next = time[..., -1].to(torch.float64) + self.control_period
        u = self.motion.command(t_next)
        force = torch.full_like(u[..., :1], self.grasp_force)
        tensordict.set(self.action_key, torch.cat([u, force], -1).to(time.dtype))
        return tensordict
