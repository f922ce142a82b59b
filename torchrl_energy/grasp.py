"""Force closure: distribute a scalar grasp force F* over the fingertips.

Pure functions of tensors (no TorchRL). With contact points p_i (i = 1..n) about a reference point
c, the grasp matrix G (6 x 3n) maps stacked fingertip forces to the net wrench on the object,

    G = [[I, I, ..., I], [[p_1 - c]x, ..., [p_n - c]x]].

A force set in the null space of G squeezes the object without pushing or twisting it (a pure
internal force). Following the grasp-force optimisation literature (Kerr & Roth 1986; Buss,
Hashimoto & Moore, "Dextrous hand grasping force optimization", IEEE T-RA 1996), the distribution is

    f_i = internal_i(F*) + load_i,  internal = s * (I - G^+ G) [d_1, ..., d_n] ,
    load = G^+ [m (a - g); 0],

where d_i are unit push directions (by default toward the grasp centroid; a hand that knows its
pad normals passes those), s scales the internal set so that the mean normal magnitude
1/n sum_i |f_i . d_i| equals F*, and the load share carries the object's weight and inertia.
Forces are the forces the fingertips apply ON the object, N; positions in m.
"""

from __future__ import annotations

import torch

__all__ = [
    "grasp_matrix",
    "internal_forces",
    "load_share",
    "distribute_grasp_force",
    "net_wrench",
]

GRAVITY = (0.0, 0.0, -9.81)


def _skew(v: torch.Tensor) -> torch.Tensor:
    """[*, 3] -> [*, 3, 3] cross-product matrices."""
    zero = torch.zeros_like(v[..., 0])
    x, y, z = v.unbind(-1)
    return torch.stack(
        [
            torch.stack([zero, -z, y], -1),
            torch.stack([z, zero, -x], -1),
            torch.stack([-y, x, zero], -1),
        ],
        -2,
    )


def _masked_centroid(positions: torch.Tensor, contact: torch.Tensor) -> torch.Tensor:
    w = contact.to(positions.dtype).unsqueeze(-1)
    return (positions * w).sum(-2) / w.sum(-2).clamp_min(1.0)


def grasp_matrix(positions: torch.Tensor, centre: torch.Tensor) -> torch.Tensor:
    """Grasp matrix G.

    Args:
        positions: contact points ``[*, n, 3]``, m.
        centre: wrench reference point ``[*, 3]``, m.

    Returns:
        ``[*, 6, 3n]``: rows 0-2 net force, rows 3-5 net torque about ``centre``.
    """
    n = positions.shape[-2]
    eye = torch.eye(3, dtype=positions.dtype, device=positions.device)
    top = eye.expand(*positions.shape[:-2], n, 3, 3)
    bottom = _skew(positions - centre.unsqueeze(-2))
    blocks = torch.cat([top, bottom], dim=-2)  # [*, n, 6, 3]
    return blocks.transpose(-3, -2).reshape(*positions.shape[:-2], 6, 3 * n)


def net_wrench(positions: torch.Tensor, forces: torch.Tensor, centre: torch.Tensor) -> torch.Tensor:
    """Net wrench ``[*, 6]`` (force, torque about ``centre``) of fingertip forces ``[*, n, 3]``."""
    g = grasp_matrix(positions, centre)
    return (g @ forces.reshape(*forces.shape[:-2], -1, 1)).squeeze(-1)


def internal_forces(
    positions: torch.Tensor,
    grasp_force: torch.Tensor,
    contact: torch.Tensor | None = None,
    directions: torch.Tensor | None = None,
) -> torch.Tensor:
    """Pure internal (squeeze) forces whose mean normal magnitude is the grasp force F*.

    Args:
        positions: contact points ``[*, n, 3]``, m.
        grasp_force: F* ``[*]`` or ``[*, 1]``, N (>= 0).
        contact: ``[*, n]`` bool; fingertips out of contact get no force. Default: all in contact.
        directions: unit push directions ``[*, n, 3]``; default: toward the contact centroid.

    Returns:
        ``[*, n, 3]`` forces ON the object with zero net force and torque. Zero where fewer than
        two fingertips are in contact (no squeeze is possible).
    """
    if contact is None:
        contact = torch.ones(positions.shape[:-1], dtype=torch.bool, device=positions.device)
    f_star = grasp_force.reshape(*positions.shape[:-2]) if grasp_force.dim() else grasp_force
    w = contact.to(positions.dtype).unsqueeze(-1)
    centre = _masked_centroid(positions, contact)
    if directions is None:
        directions = torch.nn.functional.normalize(centre.unsqueeze(-2) - positions, dim=-1)
    d = directions * w
    g = grasp_matrix(positions, centre) * w.repeat_interleave(3, dim=-2).transpose(-1, -2)
    flat = d.reshape(*d.shape[:-2], -1, 1)
    # I - G^+ G applied to flat: subtract the least-squares wrench-producing part
    projected = flat - torch.linalg.pinv(g, hermitian=False) @ (g @ flat)
    f = projected.reshape(d.shape) * w
    normal = (f * directions).sum(-1).abs()  # [*, n]
    n_contact = contact.sum(-1).to(positions.dtype)
    mean_normal = (normal * contact).sum(-1) / n_contact.clamp_min(1.0)
    ok = (n_contact >= 2) & (mean_normal > 1e-9)
    scale = torch.where(ok, f_star / mean_normal.clamp_min(1e-9), torch.zeros_like(mean_normal))
    return f * scale.unsqueeze(-1).unsqueeze(-1)


def load_share(
    positions: torch.Tensor,
    mass: torch.Tensor,
    acceleration: torch.Tensor | None = None,
    contact: torch.Tensor | None = None,
    gravity: tuple[float, float, float] = GRAVITY,
) -> torch.Tensor:
    """Least-norm fingertip forces ``[*, n, 3]`` that give the object m (a - g) and no torque.

    Args:
        positions: contact points ``[*, n, 3]``, m.
        mass: (estimated) object mass ``[*]`` or ``[*, 1]``, kg.
        acceleration: desired object acceleration ``[*, 3]``, m/s^2 (default 0).
        contact: ``[*, n]`` bool, default all in contact.
        gravity: gravity vector, m/s^2 (z up).
    """
    if contact is None:
        contact = torch.ones(positions.shape[:-1], dtype=torch.bool, device=positions.device)
    batch = positions.shape[:-2]
    g_vec = torch.tensor(gravity, dtype=positions.dtype, device=positions.device)
    acc = torch.zeros(*batch, 3, dtype=positions.dtype) if acceleration is None else acceleration
    m = mass.reshape(*batch, 1) if mass.dim() else mass
    wrench = torch.cat([m * (acc - g_vec), torch.zeros_like(acc)], dim=-1)
    w = contact.to(positions.dtype).unsqueeze(-1)
    centre = _masked_centroid(positions, contact)
    g = grasp_matrix(positions, centre) * w.repeat_interleave(3, dim=-2).transpose(-1, -2)
    f = torch.linalg.pinv(g) @ wrench.unsqueeze(-1)
    return f.reshape(positions.shape) * w


def distribute_grasp_force(
    positions: torch.Tensor,
    grasp_force: torch.Tensor,
    mass: torch.Tensor | None = None,
    acceleration: torch.Tensor | None = None,
    contact: torch.Tensor | None = None,
    directions: torch.Tensor | None = None,
) -> torch.Tensor:
    """Per-fingertip forces ``[*, n, 3]``: internal forces of magnitude F* plus the load share.

    ``mass`` is the (estimated) object mass m~; without it only the internal part is returned.
    """
    f = internal_forces(positions, grasp_force, contact, directions)
    if mass is not None:
        f = f + load_share(positions, mass, acceleration, contact)
    return f
