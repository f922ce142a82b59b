"""The energy abstraction (paper eqs. 1-6) as pure tensor functions; no TorchRL here.

The object is a virtual energy container. Per control step (one window of ``W`` tactile samples of
``F`` fingertips) we compute

* applied work P^A in R^3 (eqs. 1, 3): the work the fingertips did on the object during the step,
  integrated at the sensor rate, per axis: sum over sample pairs and fingers of
  1/2 (F_{k-1} + F_k) o (p_k - p_{k-1}) (trapezoid rule on the force; the first pair joins the
  previous window's last sample). A finger contributes to a pair only when in contact at both ends.
* "massless" retained energy E~^R = [g^T C, 1/2 C_dot o C_dot] in R^4 (eq. 2, g pointing up, so
  g^T C = g z is the potential energy per kg) of the grasp centroid C (mean contact point of the
  fingers in contact), with C and C_dot at the window's last sample from a least-squares polynomial
  fit over the last ``velocity_samples`` samples (degree ``velocity_order``). The fit is the only
  smoothing: it is exact for motions polynomial to that degree, and with 3 samples and degree 2 it
  is the 3-point backward difference. The same C feeds both terms, so no filter biases the ratio.
* P~^R_t = E~^R_t - E~^R_{t-1} (eq. 4) and the mass estimate m~ = 1^T P^A / 1^T P~^R (eq. 5),
  *valid* only where the step is well conditioned (``validity``): |1^T P~^R| > ``gate`` J/kg, the
  same fingers in contact (at least ``min_contacts``) over both windows, every sample finite.
* Theta (eq. 6): orientation of the grasp-centroid frame (rotation vector, world frame): x from the
  opposing fingertip (``opposing``, the thumb) to the mean of the others, y along the others' row
  (last to first; or world z cross x when there are only two), z = x cross y.
* the energy state x = [P^A, P~^R, Theta] in R^10 (:data:`STATE_SIZE`).
* optionally, dissipated work P^D in R^1: the energy friction dissipated at the contacts during
  the step, measured from the fingertips' slip velocity (a taxel sensor's
  ``("tactile", "slip_velocity")``), integrated at the sensor rate like P^A: the trapezoid rule
  over sample pairs of the dissipated power -sum_i F_i . v_slip,i (fingertips in contact; F_i
  the force on the object, v_slip,i the velocity of the object's surface relative to pad i:
  friction on the object opposes its sliding, so each fingertip's share is >= 0), the first
  pair again joining the previous window's last sample, and the step's sum clamped at 0 (once
  per step, so that zero-mean sensor noise averages out over the step instead of piling up).
  Where the slip velocity is exactly tangential to the pad, F . v_slip = F_t . v_slip: only
  friction does work on it. It extends the energy state to x = [P^A, P~^R, Theta, P^D] in
  R^11 (:data:`STATE_SIZE_DISSIPATION`; :func:`state_size`). From a pad's force-weighted mean
  slip velocity P^D is exact for a pad that translates against the object: a spin about the
  contact normal (pivoting) gives a mean slip of about 0, and its dissipation is missed. The
  slip velocity comes from taxel arrays, and those change the force and position inputs of the
  other terms too (``env=sim_taxels``: the arrays' totals and load centroids rather than
  MuJoCo's contact sensor), so a comparison with and without P^D runs both on the same taxel
  env.

Non-finite samples (a sensor fault) are replaced by zero and counted as no contact; the step is
flagged (``fault``) and invalid, and nothing downstream sees a NaN. The same holds for a window the
abstraction cannot evaluate as given: a non-finite sample time (its window's times are replaced by
the sample index, so the centroid fit stays finite), a non-finite observed orientation, or fewer
than two fingertips where Theta comes from the fingertips (the frame is undefined: Theta = 0).

Shapes: ``force``/``position``/``slip_velocity`` ``[*B, W, F, 3]``, ``contact`` ``[*B, W, F]``,
``time`` ``[*B, W]``.
"""

from __future__ import annotations

import dataclasses
import math

import torch

__all__ = [
    "DISSIPATION_INDEX",
    "STATE_SIZE",
    "STATE_SIZE_DISSIPATION",
    "DissipationSummary",
    "EnergyConfig",
    "WindowSummary",
    "applied_work",
    "combine",
    "combine_dissipation",
    "dissipation_rate",
    "energy_state",
    "fit_centroid",
    "frame_orientation",
    "mass_estimate",
    "quaternion_to_rotation_vector",
    "rotation_matrix_to_vector",
    "sanitize",
    "sanitize_time",
    "state_size",
    "summarize_dissipation",
    "summarize_window",
]

GRAVITY = 9.81
STATE_SIZE = 10  # x = [P^A (3), P~^R (4), Theta (3)]
STATE_SIZE_DISSIPATION = 11  # x = [P^A, P~^R, Theta, P^D (1)]
DISSIPATION_INDEX = 10  # where P^D sits in the extended state (last)


def state_size(dissipation: bool = False) -> int:
    """Entries of the energy state: 10, or 11 with the dissipated work P^D appended."""
    return STATE_SIZE_DISSIPATION if dissipation else STATE_SIZE


@dataclasses.dataclass(frozen=True)
class EnergyConfig:
    """Parameters of the abstraction (every filter and threshold is one of these).

    Args:
        gravity: |g|, m/s^2 (g points up in g^T C).
        velocity_order: degree of the polynomial fitted to C over the window's end (1 or 2).
        velocity_samples: samples in that fit (>= velocity_order + 1, <= W); None = the window W.
        gate: least |1^T P~^R| (J/kg) for a valid mass estimate; 0.02 J/kg ~ 2 mm of lift.
        min_contacts: least fingers in contact for a valid step.
        opposing: index of the opposing fingertip (the thumb) for the frame orientation.

    Examples:
        >>> from torchrl_energy.energy import EnergyConfig
        >>> EnergyConfig(velocity_order=1)
        EnergyConfig(gravity=9.81, velocity_order=1, velocity_samples=None, gate=0.02,
                     min_contacts=2, opposing=0)
        >>> EnergyConfig(velocity_order=3)
        Traceback (most recent call last):
            ...
        ValueError: EnergyConfig.velocity_order must be 1 or 2, got 3
    """

    gravity: float = GRAVITY
    velocity_order: int = 2
    velocity_samples: int | None = None
    gate: float = 0.02
    min_contacts: int = 2
    opposing: int = 0

    def __post_init__(self) -> None:
        if self.velocity_order not in (1, 2):
            raise ValueError(
                f"EnergyConfig.velocity_order must be 1 or 2, got {self.velocity_order}"
            )
        vs = self.velocity_samples
        if vs is not None and vs < self.velocity_order + 1:
            raise ValueError(
                f"EnergyConfig.velocity_samples must be >= velocity_order + 1 = "
                f"{self.velocity_order + 1}, got {vs}"
            )
        if not self.gate >= 0:
            raise ValueError(f"EnergyConfig.gate must be >= 0 J/kg, got {self.gate}")
        if self.min_contacts < 1:
            raise ValueError(f"EnergyConfig.min_contacts must be >= 1, got {self.min_contacts}")


def sanitize(
    force: torch.Tensor, position: torch.Tensor, contact: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Zero non-finite samples and mark them as no contact.

    Returns (force, position, contact, fault) with ``fault`` ``[*B]`` True where any sample of
    the window was non-finite.
    """
    finite = torch.isfinite(force).all(-1) & torch.isfinite(position).all(-1)  # [*B, W, F]
    fault = ~finite.flatten(-2).all(-1)
    keep = finite.unsqueeze(-1)
    force = torch.where(keep, force, torch.zeros_like(force))
    position = torch.where(keep, position, torch.zeros_like(position))
    return force, position, contact.bool() & finite, fault


def sanitize_time(time: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Replace the times of a window with any non-finite sample time by the sample index.

    ``time`` ``[*B, W]`` (s). Returns (time ``[*B, W]``, fault ``[*B]``). A NaN time would make the
    centroid fit, hence E~^R and the energy state, NaN; the index (0, 1, ..., W - 1, in units of
    "one sample") is strictly increasing, so the fit stays finite. The step is flagged and
    invalid, so the value it gives never enters a mass estimate or a mass reference.
    """
    fault = ~torch.isfinite(time).all(-1)
    index = torch.arange(time.shape[-1], dtype=time.dtype, device=time.device).expand_as(time)
    return torch.where(fault.unsqueeze(-1), index, time), fault


def applied_work(
    force: torch.Tensor,
    position: torch.Tensor,
    contact: torch.Tensor,
) -> torch.Tensor:
    """Work per axis over consecutive sample pairs, trapezoid on F: ``[*B, 3]``.

    ``force``/``position`` ``[*B, K, F, 3]``, ``contact`` ``[*B, K, F]``; sums the K - 1 pairs.
    """
    both = (contact[..., 1:, :] & contact[..., :-1, :]).unsqueeze(-1)
    f_mid = 0.5 * (force[..., 1:, :, :] + force[..., :-1, :, :])
    dp = position[..., 1:, :, :] - position[..., :-1, :, :]
    return torch.where(both, f_mid * dp, torch.zeros_like(dp)).sum((-3, -2))


def centroid(position: torch.Tensor, contact: torch.Tensor) -> torch.Tensor:
    """Mean contact point of the fingers in contact, per sample: ``[*B, W, 3]`` (0 if none)."""
    w = contact.to(position.dtype).unsqueeze(-1)
    n = w.sum(-2).clamp_min(1.0)
    return (position * w).sum(-2) / n


def fit_centroid(
    time: torch.Tensor, c: torch.Tensor, order: int = 2, samples: int | None = None
) -> tuple[torch.Tensor, torch.Tensor]:
    """Least-squares polynomial fit of C over the last ``samples`` samples; value and rate at the
    last sample: ``([*B, 3], [*B, 3])``."""
    n = time.shape[-1] if samples is None else min(samples, time.shape[-1])
    if n < order + 1:
        raise ValueError(f"a degree-{order} fit needs >= {order + 1} samples, the window has {n}")
    t = time[..., -n:]
    last = t[..., -1:]
    scale = (last - t[..., :1]).clamp_min(1e-9)
    s = (t - last) / scale  # in [-1, 0], 0 at the last sample
    value, rate = _fit_powers(s, c[..., -n:, :], order)
    return value, rate / scale


def _fit_powers(s: torch.Tensor, y: torch.Tensor, order: int) -> tuple[torch.Tensor, torch.Tensor]:
    """The first two coefficients of ``lstsq_few_columns([1, s, .., s^order], y)``, bit for bit.

    The same modified Gram-Schmidt operations in the same order, less those on the column of
    ones, whose outcome is known: its norm is sqrt(n) (a sum of n ones is n) and its q is
    1/sqrt(n) in every entry, computed by the same torch ops on a tensor of the norm's shape
    (torch's sqrt is not always math.sqrt: sqrt(2) differs in the last bit). A control step
    fits C once per window, in 69 torch ops instead of 96 (each ~11 us on a small
    tensor, far more than its arithmetic).
    """
    n = s.shape[-1]
    r00 = torch.full_like(s[..., :1], float(n)).sqrt()  # [*B, 1]
    zero, one = _constant(0.0, s), _constant(1.0, s)  # (a Python number in where is one op more)
    q0 = 1.0 / r00
    s2 = s * s  # s**2, as torch computes it
    cols = [s, s2][:order]
    q: list[torch.Tensor] = []
    r0: list[torch.Tensor] = []  # r[0][j]
    r: dict[tuple[int, int], torch.Tensor] = {}  # r[i][j], 1 <= i <= j
    keep: list[torch.Tensor] = []
    for j, u in enumerate(cols):
        squares = s2 if j == 0 else u * u
        size = squares.sum(-1, keepdim=True).sqrt()
        r0.append((u * q0).sum(-1, keepdim=True))
        u = u - r0[j] * q0
        for i in range(j):
            r[i, j] = (q[i] * u).sum(-1, keepdim=True)
            u = u - r[i, j] * q[i]
        norm = (u * u).sum(-1, keepdim=True).sqrt()
        keep.append(norm > 1e-10 * size)  # what is left of the column is not round-off
        r[j, j] = torch.where(keep[j], norm, one)
        q.append(torch.where(keep[j], u / r[j, j], zero))
    coef: list[torch.Tensor] = [None] * order
    for j in reversed(range(order)):
        acc = (q[j].unsqueeze(-1) * y).sum(-2)  # [*B, d]
        for i in range(j + 1, order):
            acc = acc - r[j, i] * coef[i]
        coef[j] = torch.where(keep[j], acc / r[j, j], zero)
    acc = (y * q0.unsqueeze(-1)).sum(-2)
    for i in range(order):
        acc = acc - r0[i] * coef[i]
    return acc / r00, coef[0]


def lstsq_few_columns(v: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """Least-squares solution of ``v @ coef = y`` for a few columns (``v [*B, n, k]``,
    ``y [*B, n, d]`` -> ``[*B, k, d]``) by modified Gram-Schmidt QR in elementwise ops.

    Bitwise repeatable, unlike ``torch.linalg.lstsq``: LAPACK's result there depends on where
    the operands lie in memory (measured: 12 of 39 buffer offsets changed the last bits), and
    one flipped bit in the energy state is enough for a planner to choose another force, so a
    learning run would not repeat itself, nor a resumed run match an uninterrupted one. A
    column that is (numerically) a combination of the previous ones gets coefficient 0.
    """
    k = v.shape[-1]
    q: list[torch.Tensor] = []
    r = [[None] * k for _ in range(k)]
    keep: list[torch.Tensor] = []
    for j in range(k):
        u = v[..., j]
        size = (u * u).sum(-1, keepdim=True).sqrt()
        for i in range(j):
            r[i][j] = (q[i] * u).sum(-1, keepdim=True)
            u = u - r[i][j] * q[i]
        norm = (u * u).sum(-1, keepdim=True).sqrt()
        keep.append(norm > 1e-10 * size)  # what is left of the column is not round-off
        r[j][j] = torch.where(keep[j], norm, torch.ones_like(norm))
        q.append(torch.where(keep[j], u / r[j][j], torch.zeros_like(u)))
    coef: list[torch.Tensor] = [None] * k
    for j in reversed(range(k)):
        acc = (q[j].unsqueeze(-1) * y).sum(-2)  # [*B, d]
        for i in range(j + 1, k):
            acc = acc - r[j][i] * coef[i]
        coef[j] = torch.where(keep[j], acc / r[j][j], torch.zeros_like(acc))
    return torch.stack(coef, -2)


_INDEX: dict = {}
_CONSTANT: dict = {}


def _constant(value: float, like: torch.Tensor) -> torch.Tensor:
    """A 0-dim tensor of ``value`` in ``like``'s dtype and device, made once; never written to."""
    k = (value, like.dtype, like.device)
    got = _CONSTANT.get(k)
    if got is None:
        got = _CONSTANT[k] = torch.tensor(value, dtype=like.dtype, device=like.device)
    return got


def _index(device: torch.device, entries: tuple[int, ...]) -> torch.Tensor:
    """A constant index tensor on ``device``, made once (a tensor per call costs an op)."""
    got = _INDEX.get((device, entries))
    if got is None:
        got = _INDEX[device, entries] = torch.tensor(entries, device=device)
    return got


def rotation_matrix_to_vector(r: torch.Tensor) -> torch.Tensor:
    """Rotation vector (axis * angle) of rotation matrices ``[*, 3, 3]`` (angle < pi)."""
    flat = r.flatten(-2)  # [r00 r01 r02 r10 ... r22]: skew = [r21 - r12, r02 - r20, r10 - r01]
    plus, minus = _index(r.device, (7, 2, 3)), _index(r.device, (5, 6, 1))
    skew = flat.index_select(-1, plus) - flat.index_select(-1, minus)
    sin2 = skew.norm(dim=-1, keepdim=True)  # 2 sin(angle)
    cos = ((r.diagonal(dim1=-2, dim2=-1).sum(-1, keepdim=True) - 1) / 2).clamp(-1.0, 1.0)
    angle = torch.atan2(sin2 / 2, cos)
    factor = torch.where(sin2 > 1e-8, angle / sin2.clamp_min(1e-12), torch.full_like(angle, 0.5))
    return skew * factor


def quaternion_to_rotation_vector(q: torch.Tensor) -> torch.Tensor:
    """Rotation vector of unit quaternions (w, x, y, z) ``[*, 4]``."""
    q = q * torch.where(q[..., :1] < 0, -1.0, 1.0)
    v = q[..., 1:]
    s = v.norm(dim=-1, keepdim=True)
    angle = 2 * torch.atan2(s, q[..., :1])
    return torch.where(s > 1e-12, v * angle / s.clamp_min(1e-12), 2 * v)


def frame_orientation(position: torch.Tensor, opposing: int = 0) -> torch.Tensor:
    """Rotation vector of the grasp-centroid frame from one sample of contact points ``[*B, F, 3]``.

    x: opposing fingertip -> mean of the others; y: along the others' row (last to first: the
    Shadow Hand's middle -> first finger, so a level pinch is the identity), or world z cross x
    for two fingertips; z = x cross y.
    """
    f = position.shape[-2]
    others = [i for i in range(f) if i != opposing]
    if opposing in (0, f - 1):  # a slice, not a gather with a new index tensor: the same entries
        rest = position[..., 1:, :] if opposing == 0 else position[..., :-1, :]
    else:
        rest = position[..., others, :]
    x = rest.mean(-2) - position[..., opposing, :]
    x = x / x.norm(dim=-1, keepdim=True).clamp_min(1e-9)
    if len(others) >= 2:
        row = position[..., others[0], :] - position[..., others[-1], :]
    else:
        up = torch.zeros_like(x)
        up[..., 2] = 1.0
        row = torch.linalg.cross(up, x)
    y = row - (row * x).sum(-1, keepdim=True) * x
    y = y / y.norm(dim=-1, keepdim=True).clamp_min(1e-9)
    z = torch.linalg.cross(x, y)
    return rotation_matrix_to_vector(torch.stack([x, y, z], -1))


@dataclasses.dataclass
class WindowSummary:
    """What one window contributes, independently of the others (all ``[*B, ...]``).

    Examples:
        >>> import torch
        >>> from torchrl_energy.energy import EnergyConfig, summarize_window
        >>> W, F = 5, 2  # samples, fingertips: two pads 4 cm apart lift the object 4 mm in 40 ms
        >>> time = torch.linspace(0.0, 0.04, W)  # s
        >>> lift = torch.stack([torch.zeros(W), torch.zeros(W), 0.1 * time], -1)  # m
        >>> pads = torch.tensor([[-0.02, 0.0, 0.0], [0.02, 0.0, 0.0]])
        >>> position = pads + lift[:, None, :]  # [W, F, 3]
        >>> force = torch.tensor([[3.0, 0.0, 2.0], [-3.0, 0.0, 2.0]]).expand(W, F, 3)  # N
        >>> contact = torch.ones(W, F, dtype=torch.bool)
        >>> s = summarize_window(force, position, contact, time, EnergyConfig(velocity_order=1))
        >>> s.inner_work  # J per axis: 4 N up over 4 mm; the squeeze does no work
        tensor([0.0000, 0.0000, 0.0160])
        >>> s.retained  # J/kg: [g z, 1/2 v^2 per axis] at the last sample
        tensor([0.0392, 0.0000, 0.0000, 0.0050])
        >>> bool(s.steady), bool(s.fault), s.last_force.shape
        (True, False, torch.Size([2, 3]))
    """

    inner_work: torch.Tensor  # [3] work over the window's own sample pairs
    first_force: torch.Tensor  # [F, 3]
    first_position: torch.Tensor  # [F, 3]
    first_contact: torch.Tensor  # [F]
    last_force: torch.Tensor  # [F, 3]
    last_position: torch.Tensor  # [F, 3]
    last_contact: torch.Tensor  # [F]
    retained: torch.Tensor  # [4] E~^R at the last sample
    steady: torch.Tensor  # [] the same >= min_contacts fingers touch throughout the window
    fault: torch.Tensor  # [] a non-finite sample was masked, or no frame (F < 2)
    orientation: torch.Tensor  # [3] Theta


def summarize_window(
    force: torch.Tensor,
    position: torch.Tensor,
    contact: torch.Tensor,
    time: torch.Tensor,
    cfg: EnergyConfig,
    orientation: torch.Tensor | None = None,
) -> WindowSummary:
    """Per-window quantities; ``orientation`` ``[*B, 3]`` overrides Theta (e.g. from an observed
    object). ``fault`` is set, and the step made invalid (not ``steady``), where a force, position,
    time or given orientation is non-finite, or where Theta would come from fewer than two
    fingertips (``F < 2``: no frame; Theta = 0 there).

    The summary's force and position fields may be views of ``force`` and ``position``.
    """
    total = force.sum() + position.sum() + time.sum()
    if orientation is not None:
        total = total + orientation.sum()
    # a finite sum means every sample is finite (a NaN or inf would carry into it): then the
    # masks of sanitize and sanitize_time keep every entry and are skipped (22 torch ops of a
    # step's ~220); an overflowing sum takes the masking path, with the same result
    clean = math.isfinite(total.item())
    if clean:
        contact = contact.to(torch.bool, copy=True)
        fault = torch.zeros(force.shape[:-3], dtype=torch.bool, device=force.device)
    else:
        force, position, contact, fault = sanitize(force, position, contact)
        time, time_fault = sanitize_time(time)
        fault = fault | time_fault
    if orientation is None:
        if position.shape[-2] < 2:
            # the frame needs the opposing fingertip and another one: without it Theta would be
            # NaN (the mean of no fingertips); flag the window rather than emit a made-up frame
            orientation = torch.zeros_like(position[..., -1, 0, :])
            fault = fault | torch.ones_like(fault)
            clean = False
        else:
            orientation = frame_orientation(position[..., -1, :, :], cfg.opposing)
    elif not clean:
        finite = torch.isfinite(orientation).all(-1)
        orientation = torch.where(finite.unsqueeze(-1), orientation, torch.zeros_like(orientation))
        fault = fault | ~finite
    c = centroid(position, contact)
    c_end, c_dot = fit_centroid(time, c, cfg.velocity_order, cfg.velocity_samples)
    retained = torch.cat([cfg.gravity * c_end[..., 2:3], 0.5 * c_dot * c_dot], -1)
    same = (contact == contact[..., :1, :]).all(-1).all(-1)
    steady = same & (contact[..., 0, :].sum(-1) >= cfg.min_contacts)
    if not clean:  # (fault is all False otherwise)
        steady = steady & ~fault
    return WindowSummary(
        inner_work=applied_work(force, position, contact),
        first_force=force[..., 0, :, :],
        first_position=position[..., 0, :, :],
        first_contact=contact[..., 0, :],
        last_force=force[..., -1, :, :],
        last_position=position[..., -1, :, :],
        last_contact=contact[..., -1, :],
        retained=retained,
        steady=steady,
        fault=fault,
        orientation=orientation,
    )


def combine(
    cur: WindowSummary,
    prev_force: torch.Tensor,
    prev_position: torch.Tensor,
    prev_contact: torch.Tensor,
    prev_retained: torch.Tensor,
    prev_steady: torch.Tensor,
    has_prev: torch.Tensor,
    cfg: EnergyConfig,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Powers of a step from its window and the previous window's carried values.

    Returns (P^A [*B, 3], P~^R [*B, 4], m~ [*B, 1], valid [*B, 1]); all zero where ``has_prev``
    is False (the first window of an episode) and m~ = 0 where not valid.
    """
    # applied_work over the pair (previous window's last sample, this one's first), unstacked
    both = (cur.first_contact & prev_contact).unsqueeze(-1)
    f_mid = 0.5 * (cur.first_force + prev_force)
    dp = cur.first_position - prev_position
    boundary = torch.where(both, f_mid * dp, torch.zeros_like(dp)).sum(-2)
    hp = has_prev.unsqueeze(-1)
    pa = torch.where(hp, cur.inner_work + boundary, torch.zeros_like(boundary))
    pr = torch.where(hp, cur.retained - prev_retained, torch.zeros_like(cur.retained))
    mass, valid = mass_estimate(pa, pr, cfg.gate)
    same_set = (prev_contact == cur.first_contact).all(-1)
    ok = has_prev & cur.steady & prev_steady & same_set
    valid = valid & ok.unsqueeze(-1)
    return pa, pr, torch.where(valid, mass, torch.zeros_like(mass)), valid


def mass_estimate(
    applied_power: torch.Tensor, retained_power: torch.Tensor, gate: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """m~ = 1^T P^A / 1^T P~^R and its validity |1^T P~^R| > gate: ``([*B, 1], [*B, 1])``."""
    num = applied_power.sum(-1, keepdim=True)
    den = retained_power.sum(-1, keepdim=True)
    valid = den.abs() > gate
    safe = torch.where(valid, den, torch.ones_like(den))
    return torch.where(valid, num / safe, torch.zeros_like(num)), valid


def energy_state(
    applied_power: torch.Tensor,
    retained_power: torch.Tensor,
    orientation: torch.Tensor,
    dissipated_power: torch.Tensor | None = None,
) -> torch.Tensor:
    """x = [P^A (3), P~^R (4), Theta (3)]: ``[*B, 10]``; with ``dissipated_power`` (P^D
    ``[*B, 1]``) x = [P^A, P~^R, Theta, P^D]: ``[*B, 11]``."""
    if dissipated_power is None:
        return torch.cat([applied_power, retained_power, orientation], -1)
    return torch.cat([applied_power, retained_power, orientation, dissipated_power], -1)


def dissipation_rate(
    force: torch.Tensor, slip_velocity: torch.Tensor, contact: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """Power dissipated by friction at each sample, -sum_i F_i . v_slip,i over the fingertips in
    contact: ``([*B, W], fault [*B])``, W (watts).

    ``force`` (N, the force ON the object) and ``slip_velocity`` (m/s, the velocity of the
    object's surface relative to the pad) ``[*B, W, F, 3]``, ``contact`` ``[*B, W, F]``.
    Friction on the object opposes its sliding, so with these conventions each fingertip's
    share -F_i . v_slip,i is >= 0; where the slip velocity is exactly tangential to the pad
    (an ideal sensor's), F . v_slip = F_t . v_slip. The rate is signed, not clamped: a noisy
    sensor's samples scatter around the true power (a slip velocity with a component along the
    pad normal multiplies the large normal force), and :func:`combine_dissipation` clamps the
    step's integral, so that zero-mean noise averages out over the step rather than being
    rectified sample by sample. It is exact for a pad translating against the object; a spin
    about the contact normal gives a force-weighted mean slip of about 0 (pivoting dissipation
    is not seen). A fingertip sample with a non-finite force or slip velocity counts as no
    contact (0 W) and sets ``fault``.
    """
    finite = torch.isfinite(force).all(-1) & torch.isfinite(slip_velocity).all(-1)  # [*B, W, F]
    use = contact.bool() & finite
    per_finger = -(force * slip_velocity).sum(-1)
    rate = torch.where(use, per_finger, torch.zeros_like(per_finger)).sum(-1)
    return rate, ~finite.flatten(-2).all(-1)


@dataclasses.dataclass
class DissipationSummary:
    """What one window contributes to the dissipated work P^D (all ``[*B, ...]``).

    Examples:
        >>> import torch
        >>> from torchrl_energy.energy import summarize_dissipation
        >>> W, F = 5, 2  # two pads press 4 N each, the object slides 1 cm/s past them, mu = 0.5
        >>> time = torch.linspace(0.0, 0.04, W)  # s
        >>> force = torch.tensor([[4.0, 0.0, 2.0], [-4.0, 0.0, 2.0]]).expand(W, F, 3)  # N
        >>> slip = torch.tensor([0.0, 0.0, -0.01]).expand(W, F, 3)  # m/s, against the friction
        >>> d = summarize_dissipation(force, slip, torch.ones(W, F, dtype=torch.bool), time)
        >>> d.last_rate  # W: 2 x mu F_n v = 2 x 0.5 x 4 N x 0.01 m/s
        tensor([0.0400])
        >>> d.inner  # J over the window's 4 sample pairs (40 ms)
        tensor([0.0016])
    """

    inner: torch.Tensor  # [1] J over the window's own sample pairs
    first_rate: torch.Tensor  # [1] W at the first sample
    first_time: torch.Tensor  # [1] s (0 where not finite)
    first_timed: torch.Tensor  # [1] the first sample's time is finite
    last_rate: torch.Tensor  # [1] W at the last sample
    last_time: torch.Tensor  # [1] s (0 where not finite)
    last_timed: torch.Tensor  # [1] the last sample's time is finite
    fault: torch.Tensor  # [] a non-finite force, slip velocity or time was masked


def summarize_dissipation(
    force: torch.Tensor, slip_velocity: torch.Tensor, contact: torch.Tensor, time: torch.Tensor
) -> DissipationSummary:
    """Per-window dissipation: the trapezoid rule on :func:`dissipation_rate` over the window's
    sample pairs, and its ends for the pair that joins the next window.

    A pair with a non-finite sample time contributes 0 (its duration is unknown); a non-finite
    force or slip velocity counts as 0 W at that fingertip sample. Either sets ``fault``.
    """
    rate, fault = dissipation_rate(force, slip_velocity, contact)
    timed = torch.isfinite(time)
    t = torch.where(timed, time, torch.zeros_like(time))
    pair = timed[..., 1:] & timed[..., :-1]
    dt = torch.where(pair, t[..., 1:] - t[..., :-1], torch.zeros_like(t[..., 1:]))
    inner = (0.5 * (rate[..., 1:] + rate[..., :-1]) * dt).sum(-1, keepdim=True)
    return DissipationSummary(
        inner=inner,
        first_rate=rate[..., :1],
        first_time=t[..., :1],
        first_timed=timed[..., :1],
        last_rate=rate[..., -1:],
        last_time=t[..., -1:],
        last_timed=timed[..., -1:],
        fault=fault | ~timed.all(-1),
    )


def combine_dissipation(
    cur: DissipationSummary,
    prev_rate: torch.Tensor,
    prev_time: torch.Tensor,
    prev_timed: torch.Tensor,
    has_prev: torch.Tensor,
) -> torch.Tensor:
    """P^D of a step, J: the window's own pairs plus the pair (previous window's last sample,
    this one's first), as :func:`combine` does for P^A, clamped at 0 (friction takes energy out;
    a negative sum is sensor noise): ``[*B, 1]``, 0 where ``has_prev`` (``[*B]``) is False.
    ``prev_rate``, ``prev_time``, ``prev_timed``: ``[*B, 1]``.
    """
    both = prev_timed & cur.first_timed
    dt = torch.where(both, cur.first_time - prev_time, torch.zeros_like(prev_time))
    boundary = 0.5 * (prev_rate + cur.first_rate) * dt
    hp = has_prev.unsqueeze(-1)
    work = cur.inner + boundary
    return torch.where(hp & (work > 0), work, torch.zeros_like(work))
