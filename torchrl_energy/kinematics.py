"""Fingertip kinematics of a hand description, batched and differentiable (pytorch-kinematics).

A real hand's fingertip sensors report the force they apply and where on the pad the contact is,
both in the fingertip's own frame. Turning them into what the energy abstraction reads (world-frame
forces and contact points) needs the fingertip poses, i.e. forward kinematics of the measured joint
positions composed with the pose of the hand's root (from the arm, or the sim's mount):

    T_world_tip(q, base) = T_world_root(base) @ T_root_tip(q)
    force_world = R_world_tip @ force_tip;     point_world = T_world_tip @ location_tip

:class:`HandKinematics` builds the chain from an MJCF description (a string, or a file path) with
pytorch-kinematics, below a named root body. Joint values are passed in the description's joint
order (the hand driver's order), not the chain's. Everything is a torch op, so gradients flow to
the joint positions and the base pose; ``point_jacobian`` gives d point / d q.

MuJoCo 4 compatibility: pytorch-kinematics' MJCF parser looks joint types up by the mujoco enum,
which mujoco 4 no longer hashes like the integers its model arrays hold; the parser is given the
integer keys as well (:func:`_patch_pk`). Chains are built in float32 and converted to ``dtype``.
"""

from __future__ import annotations

import os
from collections.abc import Sequence

import torch

__all__ = ["HandKinematics", "quaternion_to_matrix"]


class _IntKeyed(dict):
    """Joint-type map that looks keys up by their integer value (enum, numpy or Python int)."""

    def __getitem__(self, key):
        return dict.__getitem__(self, int(key))


def _patch_pk() -> None:
    import pytorch_kinematics.mjcf as pk_mjcf

    if not isinstance(pk_mjcf.JOINT_TYPE_MAP, _IntKeyed):
        pk_mjcf.JOINT_TYPE_MAP = _IntKeyed({int(k): v for k, v in pk_mjcf.JOINT_TYPE_MAP.items()})


def quaternion_to_matrix(q: torch.Tensor) -> torch.Tensor:
    """Rotation matrices [..., 3, 3] of unit quaternions [..., 4] (w, x, y, z; normalised here)."""
    q = q / q.norm(dim=-1, keepdim=True)
    w, x, y, z = q.unbind(-1)
    return torch.stack(
        [
            1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
        ],
        dim=-1,
    ).reshape(*q.shape[:-1], 3, 3)  # fmt: skip


class HandKinematics:
    """Forward kinematics of a hand's fingertips below a root body.

    Args:
        mjcf: the hand description, MJCF text or a path to an ``.xml`` file (meshes are not
            needed for kinematics, but the file must compile in MuJoCo).
        root: the body whose world pose the hand reports (``base_position``/``base_quaternion``).
        fingertips: fingertip (sensor) body names, in the order of the tactile arrays.
        joints: joint names in the order the driver reports joint positions; every joint of the
            chain below ``root`` must be listed (extra names are an error).
        dtype: float dtype of the computation.

    Examples:
        >>> import math
        >>> import torch
        >>> from torchrl_energy.kinematics import HandKinematics
        >>> finger = (  # a one-joint finger, its tip 4 cm above the joint
        ...     '<body name="{0}" pos="{1} 0 0"><joint name="{0}_j" axis="0 1 0"/>'
        ...     '<geom size="0.01"/><body name="{0}_tip" pos="0 0 0.04"><geom size="0.01"/></body>'
        ...     "</body>"
        ... )
        >>> mjcf = (
        ...     '<mujoco><worldbody><body name="palm">' + finger.format("thumb", -0.05)
        ...     + finger.format("index", 0.05) + "</body></worldbody></mujoco>"
        ... )
        >>> tips, joints = ["thumb_tip", "index_tip"], ["index_j", "thumb_j"]  # the driver's order
        >>> hand = HandKinematics(mjcf, root="palm", fingertips=tips, joints=joints)
        >>> q = torch.tensor([[0.0, 0.0], [math.pi / 3, 0.0]])  # [B, J]: index, thumb
        >>> pos, rot = hand.fingertip_frames(q, base_position=torch.tensor([0.0, 0.0, 0.1]))
        >>> pos.shape, rot.shape  # [B, F, 3], [B, F, 3, 3]
        (torch.Size([2, 2, 3]), torch.Size([2, 2, 3, 3]))
        >>> pos[:, 1]  # the index tip, m: straight up, then turned 60 deg about y
        tensor([[0.0500, 0.0000, 0.1400],
                [0.0846, 0.0000, 0.1200]], dtype=torch.float64)
        >>> hand.point_jacobian(q, torch.zeros(2, 2, 3)).shape  # d point / d q: [B, F, 3, J]
        torch.Size([2, 2, 3, 2])
    """

    def __init__(
        self,
        mjcf: str,
        root: str,
        fingertips: Sequence[str],
        joints: Sequence[str],
        dtype: torch.dtype = torch.float64,
    ):
        import mujoco

        _patch_pk()
        text = mjcf
        if not mjcf.lstrip().startswith("<") and os.path.isfile(mjcf):
            with open(mjcf) as fh:
                text = fh.read()
            # relative mesh paths resolve against the description's directory
            cwd = os.getcwd()
            os.chdir(os.path.dirname(os.path.abspath(mjcf)))
            try:
                model = mujoco.MjModel.from_xml_string(text)
            finally:
                os.chdir(cwd)
        else:
            model = mujoco.MjModel.from_xml_string(text)
        if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, root) < 0:
            raise ValueError(f"hand description has no body {root!r} (the 'root' field)")
        self._model = model
        chain = _chain_from_model(model, root)
        self.chain = chain.to(dtype=dtype)
        self.dtype = dtype
        self.root = root
        self.fingertips = list(fingertips)
        self.joints = list(joints)
        missing = [t for t in self.fingertips if t not in chain.frame_to_idx]
        if missing:
            raise ValueError(
                f"fingertip bodies {missing} are not below {root!r} in the hand description "
                "(the 'fingertips' field)"
            )
        chain_joints = chain.get_joint_parameter_names()
        unknown = sorted(set(self.joints) - set(chain_joints))
        absent = sorted(set(chain_joints) - set(self.joints))
        if unknown or absent:
            raise ValueError(
                f"the 'joints' field must name every joint below {root!r} exactly once: unknown "
                f"{unknown}, not listed {absent}"
            )
        # chain joint vector = driver vector[perm]
        self._perm = torch.tensor([self.joints.index(j) for j in chain_joints])
        self._tips = chain.get_frame_indices(*self.fingertips)
        # the chain's root frame carries the root body's offset from its parent: undo it so the
        # transforms are relative to the root body itself
        root_link = chain._root.link.offset
        m = (
            torch.eye(4, dtype=dtype)
            if root_link is None
            else root_link.get_matrix()[0].to(dtype=dtype)
        )
        self._root_inv = torch.linalg.inv(m)

    @property
    def num_joints(self) -> int:
        return len(self.joints)

    def tip_transforms(self, qpos: torch.Tensor) -> torch.Tensor:
        """Fingertip poses relative to the root body [..., F, 4, 4] for joints [..., J]."""
        if qpos.shape[-1] != self.num_joints:
            raise ValueError(
                f"joint positions have {qpos.shape[-1]} entries, the hand description "
                f"{self.num_joints} ({self.joints[:3]}...)"
            )
        batch = qpos.shape[:-1]
        th = qpos.to(self.dtype).reshape(-1, self.num_joints)[:, self._perm]
        all_t = self.chain.forward_kinematics_tensor(th, analytical_grad=False)  # [N, B, 4, 4]
        tips = self._root_inv @ all_t[self._tips].transpose(0, 1)  # [B, F, 4, 4]
        return tips.reshape(*batch, len(self.fingertips), 4, 4)

    def fingertip_frames(
        self,
        qpos: torch.Tensor,
        base_position: torch.Tensor | None = None,
        base_quaternion: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """World fingertip positions [..., F, 3] and rotations [..., F, 3, 3] (world <- tip).

        ``base_position`` [..., 3] and ``base_quaternion`` [..., 4] (w, x, y, z) are the root
        body's world pose; omitted, the root is the world frame."""
        t = self.tip_transforms(qpos)
        pos, rot = t[..., :3, 3], t[..., :3, :3]
        if base_quaternion is not None:
            rb = quaternion_to_matrix(base_quaternion.to(self.dtype)).unsqueeze(-3)
            pos = (rb @ pos.unsqueeze(-1)).squeeze(-1)
            rot = rb @ rot
        if base_position is not None:
            pos = pos + base_position.to(self.dtype).unsqueeze(-2)
        return pos, rot

    def to_world(
        self,
        qpos: torch.Tensor,
        force: torch.Tensor,
        location: torch.Tensor,
        base_position: torch.Tensor | None = None,
        base_quaternion: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Fingertip-frame sensor readings -> world frame.

        Args:
            qpos: joint positions [..., J] at the sample instants.
            force: force each fingertip applies, fingertip frame [..., F, 3], N.
            location: contact location on each pad, fingertip frame [..., F, 3], m.

        Returns: (force [..., F, 3] world, contact point [..., F, 3] world).
        """
        pos, rot = self.fingertip_frames(qpos, base_position, base_quaternion)
        f = (rot @ force.to(self.dtype).unsqueeze(-1)).squeeze(-1)
        p = pos + (rot @ location.to(self.dtype).unsqueeze(-1)).squeeze(-1)
        return f, p

    def point_jacobian(self, qpos: torch.Tensor, location: torch.Tensor) -> torch.Tensor:
        """d(contact point)/d(joints) relative to the root body, [B, F, 3, J] for qpos [B, J]
        and pad locations [B, F, 3] (fingertip frame)."""

        def points(q):
            t = self.tip_transforms(q)
            p = t[..., :3, 3] + (t[..., :3, :3] @ location.to(self.dtype).unsqueeze(-1)).squeeze(-1)
            return p.sum(0)  # batch rows are independent: sum, then the batch is the last dim

        jac = torch.autograd.functional.jacobian(points, qpos.to(self.dtype), vectorize=True)
        return jac.permute(2, 0, 1, 3)  # [F, 3, B, J] -> [B, F, 3, J]


def _chain_from_model(model, root: str):
    """pytorch-kinematics chain below ``root`` of a compiled model (float32, as pk builds it)."""
    import pytorch_kinematics.transforms as tf
    from pytorch_kinematics import chain as pk_chain
    from pytorch_kinematics import frame as pk_frame
    from pytorch_kinematics.mjcf import _build_chain_recurse

    body = model.body(root)
    root_frame = pk_frame.Frame(
        body.name,
        link=pk_frame.Link(body.name, offset=tf.Transform3d(rot=body.quat, pos=body.pos)),
        joint=pk_frame.Joint(),
    )
    _build_chain_recurse(model, root_frame, body)
    return pk_chain.Chain(root_frame)
