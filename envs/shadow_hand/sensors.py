"""Fingertip tactile sensor model: what a real hand's fingertip sensors would report.

A fingertip sensor measures, in its own (fingertip) frame, the 3-axis force it applies and where on
the pad the contact is. The world-frame contact point is then the fingertip pose from forward
kinematics of the joint positions (proprioception) composed with that contact location: never the
object's pose. This module turns the simulator's exact values into such a reading:

* force: per-episode bias (drawn once per fingertip and axis at reset) + white noise, then
  quantised to the sensor's resolution, in the fingertip frame, then rotated to the world frame;
* contact location: white noise, quantised, in the fingertip frame;
* contact flag: the simulator saw a contact *and* the measured force exceeds a threshold. Without
  contact the sensor still reads its bias and noise, and reports the pad centre as location;
* slip velocity (taxel sensors only, ``envs.shadow_hand.taxels``): per-episode bias + white noise
  in the plane tangent to the pad at the load centroid (an array's slip estimate is a sliding
  velocity along its surface: it has no component along the pad normal, where the large normal
  force would turn the noise into spurious friction work), quantised, in the fingertip frame,
  then rotated to the world frame like the force; 0 where the fingertip reports no contact
  (nothing slides on a pad that touches nothing).

With taxel arrays the exact values are the arrays' readings (total force, load centroid, any
taxel loaded, mean sliding velocity) rather than MuJoCo's contact sensor; the model is the same.

Everything is off by default (an ideal sensor, used by the tests); recipes that claim realism turn
it on. Randomness comes from a ``numpy.random.Generator`` the env seeds.
"""

from __future__ import annotations

import dataclasses

import numpy as np

try:  # the C function np.einsum (optimize=False) ends in: same kernel, no Python wrapper
    from numpy._core.multiarray import c_einsum as _einsum
except ImportError:  # pragma: no cover - another numpy layout
    _einsum = np.einsum

__all__ = ["TactileSensorConfig", "TactileSensorModel"]


@dataclasses.dataclass(frozen=True)
class TactileSensorConfig:
    """Noise, bias and quantisation of the fingertip sensors (all >= 0; 0 turns a term off).

    Args:
        force_noise: white noise std of each force axis, N.
        force_bias: std of a per-episode constant bias of each force axis, N.
        force_resolution: quantisation step of each force axis, N.
        location_noise: white noise std of the contact location on the pad, each axis, m.
        location_resolution: quantisation step of the contact location, m.
        contact_threshold: a contact is reported when the measured force exceeds this, N.
        slip_noise: white noise std of each slip velocity axis, m/s (taxel sensors), in the
            plane tangent to the pad.
        slip_bias: std of a per-episode constant bias of each slip velocity axis, m/s, in the
            plane tangent to the pad.
        slip_resolution: quantisation step of each slip velocity axis, m/s.
    """

    force_noise: float = 0.0
    force_bias: float = 0.0
    force_resolution: float = 0.0
    location_noise: float = 0.0
    location_resolution: float = 0.0
    contact_threshold: float = 0.0
    slip_noise: float = 0.0
    slip_bias: float = 0.0
    slip_resolution: float = 0.0

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"sensor.{f.name} must be a finite number >= 0, got {v!r}")

    @classmethod
    def realistic(cls) -> TactileSensorConfig:
        """Noise of a fingertip tactile sensor on a real hand (the recipes that claim realism):
        0.05 N force noise, 0.02 N per-episode bias (what is left after taring the sensors before
        the grasp) and 0.01 N resolution per axis, 0.5 mm contact location noise and 0.1 mm
        resolution, contact above 0.1 N; with taxel arrays, 2 mm/s slip velocity noise, 0.5 mm/s
        per-episode bias (each axis of the pad's tangent plane) and 0.1 mm/s resolution per axis
        (a slip estimate from a taxel array's shear field at 100 Hz; incipient slip of 1-10 mm/s
        stands above it). Orders of magnitude of capacitive / optical fingertip sensors; set them
        from your sensor's datasheet."""
        return cls(
            force_noise=0.05,
            force_bias=0.02,
            force_resolution=0.01,
            location_noise=0.0005,
            location_resolution=0.0001,
            contact_threshold=0.1,
            slip_noise=0.002,
            slip_bias=0.0005,
            slip_resolution=0.0001,
        )

    @property
    def ideal(self) -> bool:
        """No noise, bias, quantisation or threshold anywhere (force, location, slip)."""
        return all(getattr(self, f.name) == 0 for f in dataclasses.fields(self))

    @property
    def ideal_force(self) -> bool:
        """No noise, bias, quantisation or threshold on the force and the contact location (the
        slip velocity's fields aside)."""
        return all(
            getattr(self, f.name) == 0
            for f in dataclasses.fields(self)
            if not f.name.startswith("slip_")
        )

    @property
    def ideal_slip(self) -> bool:
        """No noise, bias or quantisation on the slip velocity."""
        return self.slip_noise == self.slip_bias == self.slip_resolution == 0


def _quantise(x: np.ndarray, step: float) -> np.ndarray:
    return np.round(x / step) * step if step > 0 else x


class TactileSensorModel:
    """Applies a :class:`TactileSensorConfig` to the simulator's tactile window."""

    def __init__(self, cfg: TactileSensorConfig, pad_centre: np.ndarray, taxels: bool = False):
        """``pad_centre`` [F, 3]: each pad's centre in its fingertip frame, m (the location
        reported when a fingertip touches nothing). ``taxels``: the fingertips are taxel arrays
        (the window carries their readings, ``envs.shadow_hand.taxels``), which also measure the
        slip velocity."""
        self.cfg = cfg
        self.pad_centre = np.asarray(pad_centre, dtype=float)
        self.n_fingers = len(self.pad_centre)
        self.taxels = bool(taxels)
        self._bias = np.zeros((self.n_fingers, 3))
        self._slip_bias = np.zeros((self.n_fingers, 3))

    def reset(self, rng: np.random.Generator) -> None:
        """Draw the per-episode force bias (and, with taxels, the slip velocity bias)."""
        self._bias = (
            rng.normal(0.0, self.cfg.force_bias, (self.n_fingers, 3))
            if self.cfg.force_bias > 0
            else np.zeros((self.n_fingers, 3))
        )
        self._slip_bias = (
            rng.normal(0.0, self.cfg.slip_bias, (self.n_fingers, 3))
            if self.taxels and self.cfg.slip_bias > 0
            else np.zeros((self.n_fingers, 3))
        )

    def measure(
        self,
        window: dict[str, np.ndarray],
        rng: np.random.Generator,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """What the sensors report, in each fingertip's own frame: (force [W, F, 3] N, contact
        location on the pad [W, F, 3] m, contact [W, F]); a hardware driver sends exactly this.

        ``window`` holds the task's exact ``tactile_force`` (world), ``tactile_location`` (fingertip
        frame), ``tactile_contact`` and ``pad_rotation`` (world <- fingertip); with taxels, the
        arrays' ``taxel_total`` (fingertip frame), ``taxel_location`` and ``taxel_contact`` (and,
        for :meth:`measure_slip`, ``tactile_slip`` and ``taxel_normal``).
        """
        cfg = self.cfg
        rot = window["pad_rotation"]
        if self.taxels:
            found = window["taxel_contact"]
            f_local = window["taxel_total"]
            loc = window["taxel_location"]
        else:
            found = window["tactile_contact"]
            f_local = _einsum("wfji,wfj->wfi", rot, window["tactile_force"])
            loc = window["tactile_location"]
        if not cfg.ideal_force:
            if cfg.force_noise > 0:
                f_local = f_local + rng.normal(0.0, cfg.force_noise, f_local.shape)
            f_local = _quantise(f_local + self._bias, cfg.force_resolution)
            if cfg.location_noise > 0:
                loc = loc + rng.normal(0.0, cfg.location_noise, loc.shape)
            loc = _quantise(loc, cfg.location_resolution)
        # |f| as np.linalg.norm(f_local, axis=-1) computes it, without its argument handling
        magnitude = np.sqrt(np.add.reduce(f_local * f_local, axis=-1))
        contact = found & (magnitude > cfg.contact_threshold)
        loc = np.where(contact[..., None], loc, self.pad_centre)
        return f_local, loc, contact

    def read(
        self,
        window: dict[str, np.ndarray],
        rng: np.random.Generator,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(force [W, F, 3] world N, position [W, F, 3] world m, contact [W, F]) as measured:
        :meth:`measure` composed with the fingertip frames (``pad_position``/``pad_rotation``,
        the forward kinematics of the joint positions)."""
        f_local, loc, contact = self.measure(window, rng)
        rot, pad = window["pad_rotation"], window["pad_position"]
        force = _einsum("wfij,wfj->wfi", rot, f_local)
        position = pad + _einsum("wfij,wfj->wfi", rot, loc)
        return force, position, contact

    def measure_slip(
        self, window: dict[str, np.ndarray], contact: np.ndarray, rng: np.random.Generator
    ) -> np.ndarray:
        """The slip velocity the taxel arrays report [W, F, 3] (m/s, fingertip frame): the
        window's exact ``tactile_slip`` with the configured bias and noise in the plane tangent
        to the pad at the load centroid (the window's ``taxel_normal``), quantised, and 0 where
        ``contact`` [W, F] (the measured contact, :meth:`measure`'s) is false. Call it after
        :meth:`measure` on the same window (the noise draws follow its)."""
        if not self.taxels:
            raise ValueError(
                "these fingertip sensors have no taxels, so they measure no slip velocity: "
                "build the env with taxels=True (env.kwargs.taxels=true, env=sim_taxels)"
            )
        cfg = self.cfg
        slip = window["tactile_slip"]
        if not cfg.ideal_slip:
            error = np.broadcast_to(self._slip_bias, slip.shape)
            if cfg.slip_noise > 0:
                error = error + rng.normal(0.0, cfg.slip_noise, slip.shape)
            normal = window["taxel_normal"]  # [W, F, 3], unit
            error = error - np.add.reduce(error * normal, axis=-1)[..., None] * normal
            slip = _quantise(slip + error, cfg.slip_resolution)
        return np.where(contact[..., None], slip, 0.0)

    def read_slip(
        self, window: dict[str, np.ndarray], contact: np.ndarray, rng: np.random.Generator
    ) -> np.ndarray:
        """[W, F, 3] slip velocity, world m/s, as measured: :meth:`measure_slip` composed with
        the fingertip frames (``pad_rotation``, forward kinematics), exactly like the force."""
        return _einsum(
            "wfij,wfj->wfi", window["pad_rotation"], self.measure_slip(window, contact, rng)
        )
