"""Taxel arrays on the grasping fingertip pads: per-taxel 3-axis force and sliding velocity.

Each grasping fingertip carries a grid of taxels (``TaxelConfig``: 8 along the finger by 6
around it, 3 mm apart; 3.6 mm on the thumb) laid on the surface of its collision capsule, over
the palmar pad where the grasp's contacts fall (thumb: along its side; fingers: over the end of
the cylinder and the tip cap). At every tactile sample the grid reads, from MuJoCo's contacts
between the fingertip and the object:

* **force** per taxel [N, 3] (N, fingertip frame): each contact's force on the object (normal
  and friction, from the constraint solver: what MuJoCo's ``contact`` sensor sums) spread over
  the pad as the pressure of a compliant skin: a Hertzian patch of radius
  ``a = (3 F_n R / 4 E*)^(1/3)`` around the contact point (R the pad's radius, E* the skin's
  modulus, a at least half a pitch: the cover layer spreads any load over at least that),
  integrated over each taxel's area (3 x 3 points per taxel) and normalised by the same patch
  integrated on the same point lattice continued beyond the grid's edges, so that a contact's
  loads sum to its force wherever it falls on the lattice (a load that spills over the grid's
  edge is lost, as on a real array), times ``gain``;
* **pressure** per taxel [N] (Pa): the normal part of its force over its area;
* **sliding velocity** per taxel [N, 3] (m/s, fingertip frame): the velocity of the object's
  surface relative to the pad at the taxel, tangential to the pad (rigid-body velocities of the
  object and the fingertip at the taxel's position, from the same forward pass as the contacts).

A fingertip's reading is then what the existing keys mean: the total force (sum over taxels),
the contact location (the taxels' normal-force-weighted centroid), contact (any taxel loaded),
and the slip velocity: the normal-force-weighted mean of the taxels' sliding velocities. The
pad's outward normal at the load centroid comes with them (the sensor model keeps its slip
noise in the plane tangent to it, ``envs.shadow_hand.sensors``).

Why not MuJoCo's built-in ``tactile`` sensor (``mjSENS_TACTILE``, measured with MuJoCo 4.1 on
this scene; ``benchmarks/slip_signal.py`` repeats the measurements, its ``builtin`` entry):

* it samples the *rigid* interpenetration depth at its mesh vertices. MuJoCo's stiff contacts
  here penetrate 0.05-0.2 mm (about 5e4 N/m per contact), so on these 7-9 mm radius pads the
  penetrated patch is 1-2 mm across, below a taxel pitch. With an 8 x 6 ``plate`` mesh (16 x 12
  mm) tangent at each pad, in a static hold at F* = 8 N the middle finger's 48 taxels all read
  0, the first finger's 2 (up to 835 um: the flat plate's tilt against the face, not the load),
  the thumb's 32 (up to 324 um, the same tilt). The summed depth does not follow the force
  (first finger 0.98 mm at 7.1 N, 1.44 mm at 12.5 N; middle finger 0 at 6.8 N, 0.17 mm at
  12.9 N), so no pressure model calibrates on it;
* its two tangential channels are unsigned speeds ``|v . t1|``, ``|v . t2|``, no direction,
  and on a ``plate`` mesh they are the slip along one plate axis and the speed along the plate
  normal: a box sliding at (20.9, 10.4, 0.2) mm/s in the plate frame reads (10.4, 0.2) mm/s;
* it needs a ``mesh`` geom per pad and an SDF octree on any mesh object (the prism).

The grid here reads per taxel what the built-in sensor aims at, the contact's load and the
relative sliding velocity, from the constraint forces and the bodies' velocities instead of the
rigid depth, with the spatial extent, sign and direction a real fingertip array reports. No
per-taxel depth is reported (MuJoCo's rigid penetration is not a skin's, above): the pressure
is. It changes nothing in the simulation: the force controllers still close their loops on the
contact sensor, so an env with taxels runs the very same physics as one without.
"""

from __future__ import annotations

import dataclasses
import numbers
import warnings

import mujoco
import numpy as np

from envs.shadow_hand.grasp_pose import PAD_NORMAL_LOCAL

__all__ = ["PAD_CENTRE_S", "TaxelConfig", "TaxelGrid"]

# Where each pad's grid is centred along the capsule, m of arc length from the proximal end of
# its cylinder (the grid runs onto the tip cap beyond the cylinder). Measured contact points of
# the box grasp (F* 4-14 N): thumb along its side at 9-26 mm (two contacts at once above ~6 N);
# fingers on the cap, 26-28 mm, 33 deg from the palmar normal towards the thumb side.
PAD_CENTRE_S = {"th": 0.0175, "ff": 0.023, "mf": 0.023, "rf": 0.023}
_SUB = 3  # integration points per taxel and direction
_MAX_CONTACTS = 24  # per sample, all contacts of the scene (a capsule-box pair makes at most 2)
_ROWS = np.arange(3)
# lattice points beyond a patch's radius that its normalising integral spans (the chord between
# two lattice points is shorter than their arc on the curved pad)
_MARGIN = 2


@dataclasses.dataclass(frozen=True)
class TaxelConfig:
    """Layout and skin of the fingertip taxel arrays.

    Args:
        rows: taxels along the finger (the capsule axis).
        cols: taxels around the finger, centred on the pad's normal.
        pitch: taxel spacing along and around the finger pads, m of arc.
        thumb_pitch: the same on the thumb's larger pad, m.
        skin_modulus: effective modulus E* of the skin over the taxels, Pa (a silicone
            elastomer: 0.5-2 MPa); sets the patch a load spreads over.
        gain: taxel force per N of load, calibrated against MuJoCo's contact sensor: the
            least-squares ratio of the contact sensor's force to the unit-gain arrays' total
            over static holds of the 0.9 kg box at F* = 4, 8 and 14 N (every fingertip and
            sample of the last half second; ``benchmarks/slip_signal.py --calibrate``). Each
            contact's patch is normalised on its own lattice, so the arrays' total is the
            contact force wherever a patch lies wholly on the grid, as in those holds: the
            calibration gives 1.0. Another gain scales every taxel (a sensor's sensitivity).
        threshold: a taxel counts as loaded above this normal force, N (0: any load).
    """

    rows: int = 8
    cols: int = 6
    pitch: float = 0.003
    thumb_pitch: float = 0.0036
    skin_modulus: float = 1.0e6
    gain: float = 1.0
    threshold: float = 0.0

    def __post_init__(self) -> None:
        for name in ("rows", "cols"):
            v = getattr(self, name)
            if not (isinstance(v, numbers.Integral) and not isinstance(v, bool) and 1 <= v <= 32):
                raise ValueError(f"taxels.{name} must be an integer in [1, 32], got {v!r}")
        checks = {
            "pitch": (0.0005, 0.01, "m"),
            "thumb_pitch": (0.0005, 0.01, "m"),
            "skin_modulus": (1e4, 1e9, "Pa"),
            "gain": (0.1, 10.0, ""),
            "threshold": (0.0, np.inf, "N"),
        }
        for name, (lo, hi, unit) in checks.items():
            v = getattr(self, name)
            if not _is_number(v):
                raise ValueError(f"taxels.{name} must be a number ({unit or 'no unit'}), got {v!r}")
            if not (np.isfinite(v) and lo <= v <= hi):
                raise ValueError(f"taxels.{name} must be in [{lo:g}, {hi:g}] {unit}, got {v!r}")

    @property
    def count(self) -> int:
        return self.rows * self.cols


def _is_number(v) -> bool:
    return isinstance(v, numbers.Real) and not isinstance(v, bool | np.bool_)


def _capsule_point(s, phi, radius, length):
    """Surface point and outward normal of a capsule (axis z, cylinder z in [-L/2, L/2]) at arc
    length ``s`` from the cylinder's lower end and angle ``phi`` about the axis; beyond the
    cylinder the arc runs over the hemispherical caps. Arrays broadcast; returns ([..., 3],
    [..., 3], cos(latitude) [...])."""
    s, phi = np.broadcast_arrays(np.asarray(s, float), np.asarray(phi, float))
    over = np.clip(s - length, 0.0, None) - np.clip(-s, 0.0, None)  # arc beyond the cylinder
    theta = np.clip(over / radius, -np.pi / 2, np.pi / 2)  # latitude on the cap
    z_axis = np.clip(s, 0.0, length) - length / 2
    c = np.cos(theta)
    normal = np.stack([c * np.cos(phi), c * np.sin(phi), np.sin(theta)], -1)
    point = normal * radius
    point[..., 2] += z_axis
    return point, normal, c


def _capsule_coords(q, radius, length):
    """The inverse of :func:`_capsule_point` for a point ``q`` [..., 3] (capsule frame) near
    the surface: arc length ``s`` and angle ``phi`` of the nearest surface point, and the
    outward normal there [..., 3]. ``radius`` and ``length`` broadcast against ``q[..., 0]``."""
    z = q[..., 2]
    half = 0.5 * np.asarray(length, float)
    axis_z = np.clip(z, -half, half)  # the nearest point of the capsule's axis segment
    d = q.copy()
    d[..., 2] = z - axis_z
    dist = np.sqrt((d * d).sum(-1))
    normal = d / np.where(dist > 0, dist, 1.0)[..., None]
    theta = np.arctan2(z - axis_z, np.hypot(q[..., 0], q[..., 1]))  # latitude on a cap, else 0
    s = axis_z + half + radius * theta
    return s, np.arctan2(q[..., 1], q[..., 0]), normal


class TaxelGrid:
    """The taxel arrays of the grasping fingertips of a compiled scene, and the readings they
    take from the simulator's contacts (see the module docstring).

    Per tactile sample :meth:`record` copies what the readings need (contacts with the object,
    body velocities) into the window's buffers; :meth:`read` then computes the window's taxel
    and fingertip readings at once.
    """

    def __init__(self, cfg: TaxelConfig, model: mujoco.MjModel, index, window: int):
        self.cfg = cfg
        self.window = window
        fingers = index.fingers
        self.n_fingers = f = len(fingers)
        n, sub = cfg.count, _SUB
        self.positions = np.zeros((f, n, 3))  # taxel centres, fingertip (distal body) frame
        self.normals = np.zeros((f, n, 3))  # outward pad normals there
        self.areas = np.zeros((f, n))
        self._sub_points = np.zeros((f, n * sub * sub, 3))  # integration points
        self._sub_areas = np.zeros((f, n * sub * sub))
        self.radius = np.zeros(f)
        self.pitch = np.zeros(f)
        # the capsules (body <- geom rotation and offset, cylinder length) and each grid's
        # integration lattice: arc length and angle of its first point, its spacing
        self._geom_rot = np.zeros((f, 3, 3))
        self._geom_pos = np.zeros((f, 3))
        self._length = np.zeros(f)
        self._lattice = np.zeros((f, 3))  # (s of the first point, phi of the first, spacing)
        for i, fi in enumerate(fingers):
            field = "taxels.thumb_pitch" if fi.name == "th" else "taxels.pitch"
            pitch = cfg.thumb_pitch if fi.name == "th" else cfg.pitch
            rows = (np.arange(cfg.rows) - (cfg.rows - 1) / 2) * pitch
            cols = (np.arange(cfg.cols) - (cfg.cols - 1) / 2) * pitch
            offsets = (np.arange(sub) - (sub - 1) / 2) * pitch / sub
            g = fi.geom
            if model.geom_type[g] != mujoco.mjtGeom.mjGEOM_CAPSULE:
                raise ValueError(
                    f"env.kwargs.taxels: the {fi.name} fingertip's collision geom is not a "
                    "capsule, and the arrays are laid on capsules: use this package's Shadow "
                    "Hand scene, or taxels=false"
                )
            r, half = float(model.geom_size[g][0]), float(model.geom_size[g][1])
            rot = np.zeros(9)
            mujoco.mju_quat2Mat(rot, model.geom_quat[g])
            rot = rot.reshape(3, 3)  # body <- geom
            pos = model.geom_pos[g].copy()
            normal = rot.T @ PAD_NORMAL_LOCAL[fi.name]
            phi0 = np.arctan2(normal[1], normal[0])
            s0 = PAD_CENTRE_S[fi.name]
            limit = 2 * half + r * np.pi / 2  # the tip of the cap
            s = s0 + rows
            if s.min() - pitch / 2 < -r * np.pi / 2 or s.max() + pitch / 2 > limit:
                raise ValueError(
                    f"taxels.rows x {field}: {cfg.rows} rows at {pitch:g} m "
                    f"({cfg.rows * pitch * 1000:.1f} mm, centred {s0 * 1000:.1f} mm along the "
                    f"pad) run off the {fi.name} fingertip, whose surface runs from "
                    f"{-r * np.pi / 2 * 1000:.1f} to {limit * 1000:.1f} mm: fewer taxels.rows or "
                    f"a smaller {field}"
                )
            if cfg.cols * pitch > 2 * np.pi * r:
                raise ValueError(
                    f"taxels.cols x {field}: {cfg.cols} columns at {pitch:g} m "
                    f"({cfg.cols * pitch * 1000:.1f} mm) wrap past the {fi.name} fingertip's "
                    f"circumference ({2 * np.pi * r * 1000:.1f} mm): fewer taxels.cols or a "
                    f"smaller {field}"
                )
            phi = phi0 + cols / r
            ss, pp = np.meshgrid(s, phi, indexing="ij")  # [rows, cols]
            point, nrm, c = _capsule_point(ss, pp, r, 2 * half)
            self.positions[i] = (point.reshape(-1, 3) @ rot.T) + pos
            self.normals[i] = nrm.reshape(-1, 3) @ rot.T
            self.areas[i] = (pitch * pitch * c).reshape(-1)
            # integration points: sub x sub per taxel, in the taxels' order
            ds = ss[..., None, None] + offsets[:, None]  # [rows, cols, sub, 1]
            dp = pp[..., None, None] + offsets[None, :] / r  # [rows, cols, 1, sub]
            sp, _, sc = _capsule_point(ds, dp, r, 2 * half)
            self._sub_points[i] = (sp.reshape(-1, 3) @ rot.T) + pos
            self._sub_areas[i] = (sc * (pitch / sub) ** 2).reshape(-1)
            self.radius[i] = r
            self.pitch[i] = pitch
            self._geom_rot[i], self._geom_pos[i], self._length[i] = rot, pos, 2 * half
            h = pitch / sub
            self._lattice[i] = (
                s0 - (cfg.rows * sub - 1) / 2 * h,
                phi0 - (cfg.cols * sub - 1) / 2 * h / r,
                h,
            )
        self.centre = self.positions.mean(1)  # reported location when nothing touches
        self._centre_normal = self._normal_at(self.centre[None])[0]  # [F, 3]
        # [F, N * 3, 6]: the tangential sliding velocity at each taxel T from the fingertip-frame
        # [b, Omega] of a rigid relative motion (v = b + Omega x T): [P, -P [T]x], P = I - n n^T
        t, nrm = self.positions, self.normals
        zero = np.zeros(t.shape[:2])
        skew = np.stack(
            [
                np.stack([zero, -t[..., 2], t[..., 1]], -1),
                np.stack([t[..., 2], zero, -t[..., 0]], -1),
                np.stack([-t[..., 1], t[..., 0], zero], -1),
            ],
            -2,
        )  # [T]x
        proj = np.eye(3) - nrm[..., :, None] * nrm[..., None, :]
        self._slide_map = np.concatenate([proj, -proj @ skew], -1).reshape(f, n * 3, 6)
        self._sub_sq = (self._sub_points**2).sum(-1)  # [F, N * S^2]
        # body -> fingertip index (-1: another body), and the object's body
        self._tip_of_body = np.full(model.nbody, -1)
        self._tip_of_body[index.tip_bodies] = np.arange(f)
        self._object_body = index.object_body
        self._geom_body = model.geom_bodyid.copy()
        self._bodies = np.concatenate([[index.object_body], index.tip_bodies])
        self._roots = model.body_rootid[self._bodies]
        # per-window buffers of the raw contacts, filled by record(), processed by read()
        w, k = window, _MAX_CONTACTS
        self._ncon = np.zeros(w, dtype=int)
        self._geom = np.zeros((w, k, 2), dtype=int)
        self._pos = np.zeros((w, k, 3))
        self._frame = np.zeros((w, k, 9))
        self._efc = np.zeros((w, k, 3))  # contact-frame force (normal, friction) per contact
        self._active = np.zeros((w, k), dtype=bool)  # has those force rows
        self._cvel = np.zeros((w, len(self._bodies), 6))
        self._com = np.zeros((w, len(self._bodies), 3))
        self.truncated = 0  # samples with more contacts than the buffer holds (the rest dropped)

    def _normal_at(self, x: np.ndarray) -> np.ndarray:
        """The pads' outward normal [..., F, 3] at the surface points nearest ``x`` [..., F, 3]
        (fingertip frame)."""
        q = np.einsum("...fj,fji->...fi", x - self._geom_pos, self._geom_rot)  # capsule frame
        _, _, normal = _capsule_coords(q, self.radius, self._length)
        return np.einsum("fij,...fj->...fi", self._geom_rot, normal)

    def _lattice_integral(self, j: int, p: np.ndarray, a: np.ndarray) -> np.ndarray:
        """Each contact's Hertzian profile sqrt(1 - d^2 / a^2) integrated on fingertip ``j``'s
        integration lattice continued beyond the grid without bound (the pad's surface only)
        [C], around the contact points ``p`` [C, 3] (fingertip frame) with radii ``a`` [C]: what
        the grid's integral of the same contact sums to where the whole patch is on the grid."""
        r, length = self.radius[j], self._length[j]
        s_first, phi_first, h = self._lattice[j]
        q = (p - self._geom_pos[j]) @ self._geom_rot[j]  # capsule frame
        s, phi, _ = _capsule_coords(q, r, length)
        # the nearest lattice point (around the pad: within half a turn of the grid's first)
        i0 = np.round((s - s_first) / h)
        j0 = np.round((np.remainder(phi - phi_first + np.pi, 2 * np.pi) - np.pi) * r / h)
        reach = float(a.max())
        k_s = int(np.ceil(reach / h)) + _MARGIN
        # around the pad the lattice is denser towards the tip (spacing h cos(latitude)): span
        # the patch where it is densest, and never more than once around
        top = (s.max() + reach - length) / r
        bottom = -(s.min() - reach) / r
        c_min = np.cos(np.clip(max(top, bottom, 0.0), 0.0, np.pi / 2))
        k_p = int(np.ceil(reach / (h * max(c_min, 1e-6)))) + _MARGIN
        k_p = max(0, min(k_p, int(np.floor(np.pi * r / h - 1e-9))))
        di = np.arange(-k_s, k_s + 1, dtype=float)
        dj = np.arange(-k_p, k_p + 1, dtype=float)
        ss = s_first + (i0[:, None, None] + di[None, :, None]) * h  # [C, I, 1]
        pp = phi_first + (j0[:, None, None] + dj[None, None, :]) * h / r  # [C, 1, J]
        point, _, c = _capsule_point(ss, pp, r, length)  # [C, I, J, 3]
        on_pad = (ss >= -r * np.pi / 2) & (ss <= length + r * np.pi / 2)  # the surface only
        d2 = ((point - q[:, None, None, :]) ** 2).sum(-1)
        prof = np.sqrt(np.clip(1.0 - d2 / (a * a)[:, None, None], 0.0, None)) * c
        return np.where(on_pad, prof, 0.0).sum((-1, -2)) * h * h

    # --- per sample ---
    def record(self, data: mujoco.MjData, k: int) -> None:
        """Copy sample ``k``'s contacts and body velocities (the forward pass of the last
        ``mj_step``: the instant of the contact sensors). A handful of copies: the selection and
        everything else happen once per window in :meth:`read`."""
        data.cvel.take(self._bodies, axis=0, out=self._cvel[k])
        data.subtree_com.take(self._roots, axis=0, out=self._com[k])
        n = data.ncon
        if n > _MAX_CONTACTS:
            if not self.truncated:
                warnings.warn(
                    f"taxels: a sample has {n} contacts, more than the arrays' buffer holds "
                    f"(envs.shadow_hand.taxels._MAX_CONTACTS = {_MAX_CONTACTS}): the rest are "
                    "dropped from the taxel readings (TaxelGrid.truncated counts such samples)",
                    RuntimeWarning,
                    stacklevel=2,
                )
            self.truncated += 1
            n = _MAX_CONTACTS
        self._ncon[k] = n
        if n:
            con = data.contact
            self._geom[k, :n] = con.geom[:n]
            self._pos[k, :n] = con.pos[:n]
            self._frame[k, :n] = con.frame[:n]
            # elliptic cones: the first 3 rows of a contact are its force in the contact frame
            # (a contact without them, excluded or frictionless, is dropped in read())
            adr = con.efc_address[:n]
            self._active[k, :n] = (adr >= 0) & (con.dim[:n] >= 3)
            rows = np.clip(adr[:, None] + _ROWS, 0, max(data.nefc - 1, 0))
            if data.nefc:
                self._efc[k, :n] = data.efc_force[rows]

    # --- per window ---
    def read(self, pad_x: np.ndarray, pad_r: np.ndarray) -> dict[str, np.ndarray]:
        """The window's taxel readings from the recorded samples, with the fingertip frames
        ``pad_x`` [W, F, 3] and ``pad_r`` [W, F, 3, 3] (world <- fingertip) of the same
        instants. Returns (fingertip frame throughout):

        ``taxel_force`` [W, F, N, 3] N (on the object), ``taxel_pressure`` [W, F, N] Pa,
        ``taxel_slip`` [W, F, N, 3] m/s, and per fingertip ``taxel_total`` [W, F, 3] (force on
        the object), ``taxel_location`` [W, F, 3] (normal-force-weighted centroid; the grid's
        centre when nothing touches), ``taxel_normal`` [W, F, 3] (the pad's outward normal at
        that location), ``taxel_contact`` [W, F] and ``tactile_slip`` [W, F, 3] (the
        normal-force-weighted mean sliding velocity; 0 without contact)."""
        cfg = self.cfg
        w, f, n = self.window, self.n_fingers, cfg.count
        ws, ks = np.nonzero(np.arange(_MAX_CONTACTS) < self._ncon[:, None])
        body = self._geom_body[self._geom[ws, ks]]  # [C, 2]
        tip1, tip2 = self._tip_of_body[body[:, 0]], self._tip_of_body[body[:, 1]]
        first = (tip1 >= 0) & (body[:, 1] == self._object_body)  # the fingertip is geom1
        second = (tip2 >= 0) & (body[:, 0] == self._object_body)
        keep = (first | second) & self._active[ws, ks]
        ws, ks, first = ws[keep], ks[keep], first[keep]
        tip = np.where(first, tip1[keep], tip2[keep])
        force = np.zeros((w * f, n * 3))
        if ws.size:
            efc = self._efc[ws, ks]
            frame = self._frame[ws, ks].reshape(-1, 3, 3)  # rows: normal, tangent 1, tangent 2
            # force on the object, world: geom1 pushes geom2 along the frame
            f_world = np.einsum("cji,cj->ci", frame, efc) * np.where(first, 1.0, -1.0)[:, None]
            rot = pad_r[ws, tip]  # [C, 3, 3]
            p_loc = np.einsum("cji,cj->ci", rot, self._pos[ws, ks] - pad_x[ws, tip])
            f_loc = np.einsum("cji,cj->ci", rot, f_world)
            fn = np.clip(efc[:, 0], 0.0, None)
            a = np.maximum(
                np.cbrt(3 * fn * self.radius[tip] / (4 * cfg.skin_modulus)), 0.5 * self.pitch[tip]
            )
            share = np.empty((ws.size, n))
            for j in range(f):  # per fingertip: squared distances as one product
                on = np.flatnonzero(tip == j)
                if on.size == 0:
                    continue
                p = p_loc[on]
                d2 = self._sub_sq[j] - 2.0 * (p @ self._sub_points[j].T)
                d2 += (p * p).sum(-1)[:, None]
                # Hertzian pressure 3 / (2 pi a^2) sqrt(1 - r^2 / a^2) per N of load, its
                # integral over the pad the lattice's sum: the same sum over the lattice without
                # the grid's bounds normalises it (the constant cancels)
                aa = a[on] * a[on]
                prof = np.sqrt(np.clip(1.0 - d2 / aa[:, None], 0.0, None))
                prof *= self._sub_areas[j]
                whole = self._lattice_integral(j, p, a[on])
                whole = np.where(whole > 0, whole, 1.0)  # no lattice point within the patch
                share[on] = prof.reshape(on.size, n, -1).sum(-1) / whole[:, None]
            share *= cfg.gain  # [C, N]
            # sum over each (sample, fingertip)'s contacts: one product with a 0/1 matrix
            owner = np.zeros((w * f, ws.size))
            owner[ws * f + tip, np.arange(ws.size)] = 1.0
            force = owner @ (share[:, :, None] * f_loc[:, None, :]).reshape(ws.size, n * 3)
        force = force.reshape(w, f, n, 3)
        normal = np.einsum("wfni,fni->wfn", force, self.normals)
        loaded = normal > cfg.threshold
        weight = np.where(loaded, normal, 0.0)
        total_w = weight.sum(-1)  # [W, F]
        contact = loaded.any(-1)
        safe = np.where(contact, total_w, 1.0)[..., None]
        location = np.einsum("wfn,fni->wfi", weight, self.positions) / safe
        location = np.where(contact[..., None], location, self.centre)
        normal_at = np.where(contact[..., None], self._normal_at(location), self._centre_normal)
        slip = self._sliding(pad_x, pad_r)  # [W, F, N, 3]
        mean_slip = np.einsum("wfn,wfni->wfi", weight, slip) / safe
        return {
            "taxel_force": force,
            "taxel_pressure": normal / self.areas,
            "taxel_slip": slip,
            "taxel_total": np.einsum("wfn,wfni->wfi", loaded.astype(float), force),
            "taxel_location": location,
            "taxel_normal": normal_at,
            "taxel_contact": contact,
            "tactile_slip": np.where(contact[..., None], mean_slip, 0.0),
        }

    def _sliding(self, pad_x: np.ndarray, pad_r: np.ndarray) -> np.ndarray:
        """Tangential velocity of the object's surface relative to the pad at every taxel
        [W, F, N, 3], fingertip frame.

        The rigid-body velocity difference is affine in the point: v(x) = b + Omega x x with
        Omega = omega_object - omega_tip and b from both bodies' velocities at their trees'
        centres of mass (MuJoCo's ``cvel``); in the fingertip frame the taxels' share of it is
        one product with their fixed skew matrices."""
        cvel, com = self._cvel, self._com  # [W, 1 + F, 6] ([angular, linear]), [W, 1 + F, 3]
        om, lin = cvel[..., :3], cvel[..., 3:]
        # velocity each body's motion gives the world origin: v - omega x c = v + c x omega
        at_origin = lin + np.cross(com, om)
        big_omega = om[:, :1] - om[:, 1:]  # [W, F, 3]
        b = at_origin[:, :1] - at_origin[:, 1:] + np.cross(big_omega, pad_x)  # at the pad origin
        x = np.concatenate([b, big_omega], -1)  # [W, F, 6] world
        x = np.einsum("wfji,wfjk->wfik", pad_r, x.reshape(*x.shape[:2], 2, 3).swapaxes(-1, -2))
        x = x.swapaxes(-1, -2).reshape(*x.shape[:2], 6)  # [b, Omega] in the fingertip frame
        # tangential part at every taxel: [P, P (-[T]x)] @ [b; Omega], P = I - n n^T
        rel = self._slide_map @ x.transpose(1, 2, 0)  # [F, N * 3, W]
        return rel.transpose(2, 0, 1).reshape(self.window, self.n_fingers, -1, 3)
