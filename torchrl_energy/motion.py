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

``mixed`` runs the three motions in sequence (a ``schedule`` of ``MotionSegment``s, each a kind,
a period, an amplitude and a whole number of cycles; by default z_lift, xz_circle, y_rotate in
turn, ~``segment`` s each, at speeds drawn from ``speed_range`` with ``seed``), so that the load
on the grasp changes within a trial. Each motion returns to its start only at whole cycles, and
XZ-circle and Y-rotate still move there (v = A omega), so a segment is not cut: its phase rate
rises from 0 over ``ramp`` s, runs whole cycles, and falls back to 0 over ``ramp`` s, ending at
the start at rest (phase, rate and phase acceleration continuous: C, C' and C'' are continuous at
every switch). A segment lasts ``cycles * period + ramp`` s; after the last one the schedule
starts over. The schedule is a pure function of the fields, so every trial is the same.

The control signal of a step is u = [v_C (3), omega_C (3)] at the *end* of the control period
(`command`); a controller that ramps linearly to it tracks C(t) with piecewise-constant
acceleration.
"""

from __future__ import annotations

import dataclasses
import math
import random

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

__all__ = [
    "DEFAULT_AMPLITUDE",
    "DEFAULT_PERIOD",
    "KINDS",
    "MOTIONS",
    "MotionPolicy",
    "MotionSegment",
    "MotionState",
    "NominalMotion",
]

MOTIONS = ("z_lift", "xz_circle", "y_rotate")  # the periodic kinds
KINDS = (*MOTIONS, "mixed")  # every kind NominalMotion takes
DEFAULT_PERIOD = {"z_lift": 0.8, "xz_circle": 0.7, "y_rotate": 1.2}  # s
DEFAULT_AMPLITUDE = {"z_lift": 0.04, "xz_circle": 0.04, "y_rotate": math.radians(25.0)}  # m, m, rad
# a generated mixed schedule covers at least this long before it repeats (a 25 s trial plus the
# planner's horizon), s
MIXED_COVER = 60.0


@dataclasses.dataclass
class MotionState:
    """Centroid kinematics at query times ``[*T]`` (world frame, z up).

    Examples:
        >>> import torch
        >>> from torchrl_energy.motion import NominalMotion
        >>> st = NominalMotion("xz_circle").state(torch.linspace(0.0, 2.0, 5))  # t, s
        >>> st.position.shape, st.velocity.shape, st.angular_velocity.shape
        (torch.Size([5, 3]), torch.Size([5, 3]), torch.Size([5, 3]))
    """

    position: torch.Tensor  # [*T, 3] C(t) - C(0), m
    velocity: torch.Tensor  # [*T, 3] m/s
    acceleration: torch.Tensor  # [*T, 3] m/s^2
    rotation: torch.Tensor  # [*T, 3] rotation vector Theta(t), rad
    angular_velocity: torch.Tensor  # [*T, 3] rad/s


@dataclasses.dataclass(frozen=True)
class MotionSegment:
    """One segment of a ``mixed`` motion: ``cycles`` whole periods of one periodic kind.

    Args:
        kind: one of ``MOTIONS``.
        period: s, > 0; None: ``DEFAULT_PERIOD[kind]``.
        amplitude: m (z_lift, xz_circle) or rad (y_rotate), >= 0; None: ``DEFAULT_AMPLITUDE``.
        cycles: whole periods, >= 1 (the segment lasts ``cycles * period + ramp`` s).

    Examples:
        >>> from torchrl_energy.motion import MotionSegment, NominalMotion
        >>> MotionSegment("xz_circle", cycles=2)  # period and amplitude default per kind
        MotionSegment(kind='xz_circle', period=0.7, amplitude=0.04, cycles=2)
        >>> schedule = [MotionSegment("z_lift", cycles=2), {"kind": "xz_circle"}]  # dicts work too
        >>> mixed = NominalMotion("mixed", ramp=0.8, schedule=schedule)
        >>> mixed.switch_times  # s: 2 x 0.8 + 0.8, then 4 x 0.7 + 0.8 more
        tensor([2.4000, 6.0000], dtype=torch.float64)
    """

    kind: str = "z_lift"
    period: float | None = None
    amplitude: float | None = None
    cycles: int = 4

    def __post_init__(self) -> None:
        if self.kind not in MOTIONS:
            raise ValueError(f"motion.schedule[].kind must be one of {MOTIONS}, got {self.kind!r}")
        if self.period is None:
            object.__setattr__(self, "period", DEFAULT_PERIOD[self.kind])
        if self.amplitude is None:
            object.__setattr__(self, "amplitude", DEFAULT_AMPLITUDE[self.kind])
        if not (math.isfinite(self.period) and self.period > 0):
            raise ValueError(f"motion.schedule[].period must be > 0 s, got {self.period}")
        if not (math.isfinite(self.amplitude) and self.amplitude >= 0):
            raise ValueError(f"motion.schedule[].amplitude must be >= 0, got {self.amplitude}")
        if not (int(self.cycles) == self.cycles and self.cycles >= 1):
            raise ValueError(
                f"motion.schedule[].cycles must be a whole number >= 1, got {self.cycles}"
            )


@dataclasses.dataclass(frozen=True)
class NominalMotion:
    """A periodic nominal motion of the grasp centroid.

    Args:
        kind: one of ``KINDS`` (the periodic ``MOTIONS`` or ``mixed``).
        amplitude: m for ``z_lift`` / ``xz_circle`` (half the peak-to-peak travel / the radius),
            rad for ``y_rotate``. Default per kind when None: 0.04 m, 0.04 m, 25 deg. ``mixed``:
            None (each segment has its own).
        period: s, > 0. Default per kind when None: ``DEFAULT_PERIOD``. ``mixed``: None.
        ramp: s, time over which the phase rate rises from 0 to 2 pi / period (>= 0); ``mixed``:
            also the time over which it falls to 0 at the end of each segment (> 0).
        pivot: ``y_rotate`` only: pivot minus centroid at t = 0, world frame, m.
        schedule: ``mixed`` only: the segments in order (``MotionSegment``s or dicts of their
            fields); None: generated from ``seed``, ``segment`` and ``speed_range``.
        seed: ``mixed`` only: seeds the generated schedule's speeds.
        segment: ``mixed`` only: target length of a generated segment, s (rounded to whole
            cycles, at least ``ramp / period`` of them).
        speed_range: ``mixed`` only: a generated segment runs at ``DEFAULT_PERIOD[kind] / v``
            with v uniform in this range (1: the default speed, 2: twice as fast).

    Examples:
        >>> import torch
        >>> from torchrl_energy.motion import NominalMotion
        >>> motion = NominalMotion("z_lift")  # 4 cm at 0.8 s, phase ramp 0.8 s
        >>> motion.amplitude, motion.period, round(motion.peak_acceleration(), 2)  # m, s, m/s^2
        (0.04, 0.8, 2.47)
        >>> t = torch.tensor([0.0, 0.8, 1.2])  # s: at rest, the top, back at the start
        >>> motion.state(t).position[:, 2].round(decimals=4)  # m
        tensor([0.0000, 0.0800, 0.0000], dtype=torch.float64)
        >>> motion.command(t).shape  # u[..., :6] = [v_C, omega_C]
        torch.Size([3, 6])
        >>> NominalMotion("mixed", seed=0).schedule[0].kind  # generated: z_lift, xz_circle, ...
        'z_lift'
    """

    kind: str = "z_lift"
    amplitude: float | None = None
    period: float | None = None
    ramp: float = 0.8
    pivot: tuple[float, float, float] = (-0.061, 0.0, 0.095)
    schedule: tuple[MotionSegment, ...] | None = None
    seed: int = 0
    segment: float = 4.0
    speed_range: tuple[float, float] = (1.0, 1.5)

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"motion.kind must be one of {KINDS}, got {self.kind!r}")
        if self.kind == "mixed":
            self._init_mixed()
            return
        if self.schedule is not None:
            raise ValueError(
                f"motion.schedule is for kind 'mixed' only, got kind {self.kind!r}: drop it or "
                "set motion.kind=mixed"
            )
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

    def _init_mixed(self) -> None:
        for name in ("period", "amplitude"):
            if getattr(self, name) is not None:
                raise ValueError(
                    f"motion.{name} is not used by kind 'mixed' (each segment has its own), got "
                    f"{getattr(self, name)}: leave it null and set motion.schedule or "
                    "motion.speed_range"
                )
        if not (math.isfinite(self.ramp) and self.ramp > 0):
            raise ValueError(
                f"motion.ramp must be > 0 s for kind 'mixed' (segments blend through rest over "
                f"it), got {self.ramp}"
            )
        if self.schedule is None:
            rng_ok = len(self.speed_range) == 2
            lo, hi = (float(v) for v in self.speed_range) if rng_ok else (0.0, 0.0)
            if not (rng_ok and 0 < lo <= hi and math.isfinite(hi)):
                raise ValueError(
                    f"motion.speed_range must be [low, high] with 0 < low <= high, got "
                    f"{list(self.speed_range)}"
                )
            if not (math.isfinite(self.segment) and self.segment > 0):
                raise ValueError(f"motion.segment must be > 0 s, got {self.segment}")
            object.__setattr__(self, "speed_range", (lo, hi))
            rng = random.Random(self.seed)
            segments, total = [], 0.0
            while total < MIXED_COVER:
                kind = MOTIONS[len(segments) % len(MOTIONS)]
                period = DEFAULT_PERIOD[kind] / rng.uniform(lo, hi)
                # whole cycles nearest the target length, and enough that the two ramps fit
                cycles = max(math.ceil(self.ramp / period - 1e-9),
                             round((self.segment - self.ramp) / period), 1)  # fmt: skip
                segments.append(MotionSegment(kind, period, None, cycles))
                total += cycles * period + self.ramp
        else:
            segments = [
                seg if isinstance(seg, MotionSegment) else MotionSegment(**dict(seg))
                for seg in self.schedule
            ]
            if not segments:
                raise ValueError("motion.schedule must hold at least one segment, got []")
            for i, seg in enumerate(segments):
                if seg.cycles * seg.period < self.ramp - 1e-12:
                    raise ValueError(
                        f"motion.schedule[{i}]: cycles x period = {seg.cycles * seg.period:g} s "
                        f"is shorter than motion.ramp = {self.ramp:g} s (the rate could not rise "
                        "and fall back): raise its cycles or lower motion.ramp"
                    )
        object.__setattr__(self, "schedule", tuple(segments))

    @property
    def switch_times(self) -> torch.Tensor:
        """``mixed``: the end of each segment in the first pass of the schedule, s ([S])."""
        if self.kind != "mixed":
            raise AttributeError(f"switch_times is for kind 'mixed', not {self.kind!r}")
        d = torch.tensor(
            [s.cycles * s.period + self.ramp for s in self.schedule], dtype=torch.float64
        )
        return torch.cumsum(d, 0)

    @property
    def omega(self) -> float:
        if self.kind == "mixed":
            raise AttributeError("a 'mixed' motion has no single rate; see its schedule")
        return 2 * math.pi / self.period

    def phase(self, t: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """phi, dphi/dt, d2phi/dt2 at times ``t`` (s)."""
        t = torch.as_tensor(t, dtype=torch.float64).clamp_min(0.0)
        w, tr = self.omega, self.ramp
        if tr == 0:
            return w * t, torch.full_like(t, w), torch.zeros_like(t)
        if bool((t >= tr).all()):  # all past the ramp (most calls): the branch below, alone
            return w * (tr / 2 + (t - tr)), torch.full_like(t, w), torch.zeros_like(t)
        u = (t / tr).clamp(max=1.0)
        in_ramp = t < tr
        phi = torch.where(in_ramp, w * tr * (u**3 - u**4 / 2), w * (tr / 2 + (t - tr)))
        dphi = torch.where(in_ramp, w * (3 * u**2 - 2 * u**3), torch.full_like(t, w))
        ddphi = torch.where(in_ramp, w * (6 * u - 6 * u**2) / tr, torch.zeros_like(t))
        return phi, dphi, ddphi

    def state(self, t: torch.Tensor) -> MotionState:
        """Centroid kinematics at times ``t`` (any shape, s)."""
        if self.kind == "mixed":
            return self._mixed_state(t)
        phi, dphi, ddphi = self.phase(t)
        return _kinematics(self.kind, self.amplitude, phi, dphi, ddphi, self.pivot)

    def _mixed_state(self, t: torch.Tensor) -> MotionState:
        t = torch.as_tensor(t, dtype=torch.float64).clamp_min(0.0)
        segs, tr = self.schedule, self.ramp
        ends = self.switch_times
        total = float(ends[-1])
        length = torch.tensor([s.cycles * s.period + tr for s in segs], dtype=torch.float64)
        omega = torch.tensor([2 * math.pi / s.period for s in segs], dtype=torch.float64)
        turns = torch.tensor([2 * math.pi * s.cycles for s in segs], dtype=torch.float64)
        amp = torch.tensor([s.amplitude for s in segs], dtype=torch.float64)
        kind = torch.tensor([MOTIONS.index(s.kind) for s in segs])
        local = torch.remainder(t, total)  # the schedule repeats; each segment ends at rest
        i = torch.searchsorted(ends, local, right=True).clamp(max=len(segs) - 1)
        tau = local - (ends[i] - length[i])
        w, n, d = omega[i], turns[i], length[i]
        # the phase rate rises over the first ramp and falls over the last (mirror image)
        up = _ramp_phase(w, tau.clamp(max=tr), tr)
        down = _ramp_phase(w, (d - tau).clamp(min=0.0, max=tr), tr)
        first, last = tau < tr, tau > d - tr
        phi = torch.where(first, up[0], torch.where(last, n - down[0], w * (tr / 2 + tau - tr)))
        dphi = torch.where(first, up[1], torch.where(last, down[1], w))
        ddphi = torch.where(first, up[2], torch.where(last, -down[2], torch.zeros_like(w)))
        a = amp[i]
        parts = [_kinematics(k, a, phi, dphi, ddphi, self.pivot) for k in MOTIONS]
        out = []
        for field in dataclasses.fields(MotionState):
            value = getattr(parts[0], field.name)
            for k in range(1, len(MOTIONS)):
                value = torch.where((kind[i] == k)[..., None], getattr(parts[k], field.name), value)
            out.append(value)
        return MotionState(*out)

    def command(self, t: torch.Tensor) -> torch.Tensor:
        """u[..., :6] = [v_C, omega_C] at times ``t`` (pass the end of each control period)."""
        if self.kind == "mixed":
            st = self.state(t)
            return torch.cat([st.velocity, st.angular_velocity], -1)
        # the velocities alone (a planner asks for them every step): the same arithmetic as
        # ``state``'s, without the positions and accelerations
        phi, dphi, _ = self.phase(t)
        return _velocity_command(self.kind, self.amplitude, phi, dphi, self.pivot)

    def peak_acceleration(self, samples: int = 2000) -> float:
        """Largest |C''(t)| over one steady-state period (``mixed``: over its whole schedule, at
        ``samples`` points per segment), m/s^2."""
        if self.kind == "mixed":
            total = float(self.switch_times[-1])
            t = torch.linspace(0, total, samples * len(self.schedule), dtype=torch.float64)
            return float(self.state(t).acceleration.norm(dim=-1).max())
        t = self.ramp + torch.linspace(0, self.period, samples, dtype=torch.float64)
        return float(self.state(t).acceleration.norm(dim=-1).max())


def _ramp_phase(
    w: torch.Tensor, t: torch.Tensor, tr: float
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Phase, rate and acceleration over a rate ramp from 0 to ``w`` (smoothstep on the rate),
    at times ``t`` in [0, ``tr``] s: NominalMotion.phase's ramp."""
    u = t / tr
    return (
        w * tr * (u**3 - u**4 / 2),
        w * (3 * u**2 - 2 * u**3),
        w * (6 * u - 6 * u**2) / tr,
    )


def _velocity_command(kind: str, a: float, phi, dphi, pivot) -> torch.Tensor:
    """[v_C, omega_C] ``[..., 6]`` of one periodic kind: ``_kinematics``' velocity rows."""
    s, c = torch.sin(phi), torch.cos(phi)
    zero = torch.zeros_like(phi)
    if kind == "z_lift":
        return torch.stack([zero, zero, a * s * dphi, zero, zero, zero], -1)
    if kind == "xz_circle":
        return torch.stack([a * c * dphi, zero, a * s * dphi, zero, zero, zero], -1)
    theta, dtheta = a * s, a * c * dphi  # y_rotate (see ``_kinematics``)
    _, _, rx, rz = _y_rotate_lever(theta, pivot)
    return torch.stack([dtheta * rz, zero, -dtheta * rx, zero, dtheta, zero], -1)


def _y_rotate_lever(theta, pivot):
    """y_rotate's lever r = C - pivot at rest (r0x, r0z) and rotated about y by ``theta``:
    r(theta) = R_y(theta) r0, its (rx, rz)."""
    px, _, pz = pivot
    r0x, r0z = -px, -pz
    ct, st = torch.cos(theta), torch.sin(theta)
    return r0x, r0z, ct * r0x + st * r0z, -st * r0x + ct * r0z


def _kinematics(kind: str, a, phi, dphi, ddphi, pivot) -> MotionState:
    """Centroid kinematics of one periodic kind at phase ``phi`` (rate ``dphi``, acceleration
    ``ddphi``) and amplitude ``a`` (a float, or a tensor shaped like ``phi``)."""
    s, c = torch.sin(phi), torch.cos(phi)
    zero = torch.zeros_like(phi)
    if kind == "z_lift":
        pos = torch.stack([zero, zero, a * (1 - c)], -1)
        vel = torch.stack([zero, zero, a * s * dphi], -1)
        acc = torch.stack([zero, zero, a * (c * dphi**2 + s * ddphi)], -1)
        rot = torch.zeros_like(pos)
        angvel = torch.zeros_like(pos)
    elif kind == "xz_circle":
        pos = torch.stack([a * s, zero, a * (1 - c)], -1)
        vel = torch.stack([a * c * dphi, zero, a * s * dphi], -1)
        acc = torch.stack([a * (-s * dphi**2 + c * ddphi), zero, a * (c * dphi**2 + s * ddphi)], -1)
        rot = torch.zeros_like(pos)
        angvel = torch.zeros_like(pos)
    else:  # y_rotate: theta = a sin(phi) about world y through the pivot
        theta = a * s
        dtheta = a * c * dphi
        ddtheta = a * (-s * dphi**2 + c * ddphi)
        r0x, r0z, rx, rz = _y_rotate_lever(theta, pivot)  # lever r = C - pivot
        pos = torch.stack([rx - r0x, zero, rz - r0z], -1)
        # v = omega x r with omega = (0, dtheta, 0): (dtheta rz, 0, -dtheta rx)
        vel = torch.stack([dtheta * rz, zero, -dtheta * rx], -1)
        acc = torch.stack([ddtheta * rz - dtheta**2 * rx, zero, -ddtheta * rx - dtheta**2 * rz], -1)
        rot = torch.stack([zero, theta, zero], -1)
        angvel = torch.stack([zero, dtheta, zero], -1)
    return MotionState(pos, vel, acc, rot, angvel)


class MotionPolicy(TensorDictModuleBase):
    """TensorDict policy: the nominal motion drives ``action[..., :6]``, F* is constant.

    Reads the tactile sample times of the last window (``time_key``, ``[*B, W]``) and writes
    ``action`` ``[*B, 7]`` = [v_C, omega_C] at the end of the next control period and
    ``grasp_force`` in the last entry (the fixed-force baseline; a planner downstream in a
    ``TensorDictSequential`` overwrites ``action[..., 6]``).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl_energy.motion import MotionPolicy, NominalMotion
        >>> policy = MotionPolicy(NominalMotion("xz_circle"), control_period=0.1, grasp_force=4.0)
        >>> times = torch.linspace(0.0, 0.1, 5).expand(2, 5)  # s, the last window's samples
        >>> td = policy(TensorDict(tactile={"time": times}, batch_size=[2]))
        >>> td["action"].shape
        torch.Size([2, 7])
        >>> td["action"]  # [v_C, omega_C] at t = 0.2 s, then F* = 4 N
        tensor([[0.0558, 0.0000, 0.0055, 0.0000, 0.0000, 0.0000, 4.0000],
                [0.0558, 0.0000, 0.0055, 0.0000, 0.0000, 0.0000, 4.0000]])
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
