"""The Shadow Hand grasp task as a TorchRL environment.

One step is one control period (default 10 Hz). The action is u = [centroid linear velocity (3),
angular velocity (3), grasp force F* (1)] in SI units; the observation is the tactile window of the
period (``W`` samples at the sensor rate, ``F`` grasping fingertips), the hand's joint positions,
and ground truth under ``"privileged"`` for baselines and evaluation (every key with its shape and
units: ``docs/ARCHITECTURE.md``):

* ``("tactile", "force")`` [W, F, 3]: force ON the object by each fingertip, world, N
* ``("tactile", "position")`` [W, F, 3]: contact point = fingertip FK + location on the pad, m
* ``("tactile", "contact")`` [W, F] bool; ``("tactile", "time")`` [W]: s since grasp acquisition
* with ``taxels`` (fingertip taxel arrays, ``envs.shadow_hand.taxels``): the three keys above
  from the arrays, and ``("tactile", "slip_velocity")`` [W, F, 3]: the sliding velocity of the
  object's surface relative to each pad (the taxels' normal-force-weighted mean), world, m/s
* ``("proprio", "qpos")`` [22]: hand joint positions, rad
* ``("privileged", k)``: ``object_position`` [3] m, ``object_orientation`` [4] (w, x, y, z),
  ``object_linear_velocity`` [3] m/s and ``object_angular_velocity`` [3] rad/s (world),
  ``object_trajectory`` [W, 3] (object centre at each sample), ``contact_position`` [W, F, 3]
  (the simulator's contact points), ``mass`` [1] kg, ``slip`` [1] (object displacement in the
  hand since acquisition, mm), ``grasp_duration`` [1] (time held so far, frozen when lost, s).

The episode starts from a held grasp (acquired at reset), is ``terminated`` when the object is lost
(slipped beyond ``task.slip_limit`` in the hand, or fewer than two fingertips in contact for a whole
period) and ``truncated`` at ``task.duration`` (25 s). The reward is 0: the env computes no energy;
``torchrl_energy.transforms`` do, downstream.

The nominal motion the trial is meant to follow is carried as ``env.motion`` (a
``torchrl_energy.motion.NominalMotion``) for the policy that drives ``action[..., :6]``; the env
itself executes whatever velocity it is sent.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping

import mujoco
import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.envs import EnvBase

from envs.shadow_hand.controller import ControllerConfig
from envs.shadow_hand.scene import SceneConfig
from envs.shadow_hand.sensors import TactileSensorConfig, TactileSensorModel
from envs.shadow_hand.task import TaskConfig, make_environment
from envs.shadow_hand.taxels import TaxelConfig
from envs.specs import done_flags, grasp_env_specs
from torchrl_energy.motion import NominalMotion

__all__ = ["ShadowHandGraspEnv", "make_env", "quat_rotate", "taxel_config"]

# action bounds: |v| <= 0.5 m/s, |omega| <= 3 rad/s per axis; 0 <= F* <= controller max
MAX_LINEAR_VELOCITY = 0.5
MAX_ANGULAR_VELOCITY = 3.0
# observation dtypes whose conversion numpy does (on the CPU); others go through torch
_NUMPY_DTYPES = {torch.float32: np.float32, torch.float64: np.float64}


def quat_rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate ``v`` [3] by the unit quaternion ``q`` [4] (w, x, y, z), e.g. a free joint's
    body-frame angular velocity into world frame: ``v + 2 u x (u x v + w v)``.

    A single float64 rotation (each observation's) is written out in Python floats: the same
    IEEE operations in the same order as ``np.cross`` (``a1 b2 - a2 b1``, ...), so the same
    bits, without two ``np.cross`` calls (~50 us each)."""
    q, v = np.asarray(q), np.asarray(v)
    if q.shape == (4,) and v.shape == (3,) and q.dtype == v.dtype == np.float64:
        w, x, y, z = q.tolist()
        a, b, c = v.tolist()
        t0, t1, t2 = (y * c - z * b) + w * a, (z * a - x * c) + w * b, (x * b - y * a) + w * c
        return np.array(
            [a + 2 * (y * t2 - z * t1), b + 2 * (z * t0 - x * t2), c + 2 * (x * t1 - y * t0)]
        )
    w, u = q[0], q[1:]
    return v + 2 * np.cross(u, np.cross(u, v) + w * v)


class ShadowHandGraspEnv(EnvBase):
    """Shadow Hand fingertip grasp in MuJoCo (dm_control task) as a TorchRL env, batch size ().

    Args:
        mass, size, friction, shape, com_offset: the object (override ``scene``'s fields when
            given; see ``SceneConfig``).
        motion: the trial's nominal motion, a ``NominalMotion`` or one of its kinds.
        sensor: fingertip sensor model (ideal by default).
        taxels: fingertip taxel arrays (``True`` for the default ``TaxelConfig``, or a
            ``TaxelConfig`` or a dict of its fields, as :func:`taxel_config` takes): the tactile
            keys come from them and ``("tactile", "slip_velocity")`` joins them; ``None`` /
            ``False``: MuJoCo's contact sensors alone. The physics is the same either way.
        seed: seeds the reset jitter and the sensor noise.
        scene, task, controller: full configurations (defaults otherwise).
        dtype: float dtype of the observations and the action.
        device: where the tensors live (the simulation runs on the CPU).
    """

    batch_locked = True

    def __init__(
        self,
        mass: float | None = None,
        motion: str | NominalMotion = "z_lift",
        size: tuple[float, float, float] | None = None,
        friction: float | None = None,
        sensor: TactileSensorConfig | None = None,
        seed: int | None = None,
        scene: SceneConfig | None = None,
        task: TaskConfig | None = None,
        controller: ControllerConfig | None = None,
        dtype: torch.dtype = torch.float32,
        device: str | torch.device = "cpu",
        shape: str | None = None,
        com_offset: tuple[float, float, float] | None = None,
        taxels: TaxelConfig | Mapping | bool | None = None,
    ):
        super().__init__(device=device, batch_size=torch.Size([]))
        obj = {"mass": mass, "size": size, "friction": friction, "shape": shape,
               "com_offset": com_offset}  # fmt: skip
        overrides = {k: v for k, v in obj.items() if v is not None}
        base_scene = scene or SceneConfig()
        if overrides.get("shape", base_scene.shape) != base_scene.shape:
            # another shape without a size takes its own default size, not the base scene's
            overrides.setdefault("size", None)
        self.scene = dataclasses.replace(base_scene, **overrides)
        self.task_cfg = task or TaskConfig()
        self.sensor_cfg = sensor or TactileSensorConfig()
        self.motion = motion if isinstance(motion, NominalMotion) else NominalMotion(motion)
        self.dtype = dtype
        self.taxel_cfg: TaxelConfig | None = taxel_config(taxels)
        self._dm = make_environment(self.scene, self.task_cfg, controller, taxels=self.taxel_cfg)
        self._task = self._dm.task
        grid = self._task.taxels
        self._sensor = TactileSensorModel(
            self.sensor_cfg,
            self._task.targets.pad_local if grid is None else grid.centre,
            taxels=grid is not None,
        )
        self._rng = np.random.default_rng(seed)
        self.n_fingers = len(self._task.targets.push)
        self.window = self.task_cfg.samples_per_step
        self.control_period = 1.0 / self.task_cfg.control_rate
        self._steps = 0
        self._held_time = 0.0
        self._make_specs(controller or ControllerConfig())
        if seed is not None:
            self.set_seed(seed)

    # --- specs ---
    def _make_specs(self, controller: ControllerConfig) -> None:
        specs = grasp_env_specs(
            self.window, self.n_fingers, len(self._dm.physics.index.hand_qpos),
            MAX_LINEAR_VELOCITY, MAX_ANGULAR_VELOCITY, controller.max_grasp_force, self.dtype,
            slip=self.has_taxels,
        )  # fmt: skip
        for name, spec in specs.items():
            setattr(self, name, spec)

    # --- EnvBase API ---
    def _set_seed(self, seed: int | None) -> None:
        self.seed_physics(seed)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        obs = self.reset_task()
        self._steps = 0
        self._held_time = 0.0
        return self._observation(obs, done_flags(False, False, self.device))

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get("action")
        a = action.detach().to("cpu", torch.float64).numpy().reshape(-1)
        if a.shape != (7,) or not np.isfinite(a).all():
            bad = np.flatnonzero(~np.isfinite(a)).tolist() if a.shape == (7,) else a.shape
            raise ValueError(
                f"action must be 7 finite numbers [v (3), omega (3), F* (1)], got {a.tolist()} "
                f"(non-finite entries or shape: {bad}); check the policy writing 'action'"
            )
        spec = self.action_spec
        a = np.clip(a, spec.space.low.double().numpy(), spec.space.high.double().numpy())
        ts = self._dm.step(a)
        self._steps += 1
        obs = ts.observation
        lost = bool(obs["lost"][0])
        if not lost:
            self._held_time = self._steps * self.control_period
        truncated = not lost and self._steps * self.control_period >= (
            self.task_cfg.duration - 1e-9
        )
        reward = {"reward": torch.zeros(1, dtype=self.dtype, device=self.device)}
        return self._observation(obs, {**reward, **done_flags(lost, truncated, self.device)})

    # --- the simulation, one control period at a time (what a hand server drives) ---
    # Named accessors in the manner of dm_control's cartpole (``physics.cart_position()``): the
    # sim hand server (``envs.hardware.server.SimBackend``) drives the task through these alone,
    # so it reproduces this env's episodes exactly. The TorchRL API above is built on them too.
    def seed_physics(self, seed: int | None) -> None:
        """Seed the sensor noise and the task's reset jitter (what ``set_seed`` seeds, without
        TorchRL's seed bookkeeping)."""
        self._rng = np.random.default_rng(seed)
        # the dm_control task draws the reset jitter from its own RandomState
        self._task._random = np.random.RandomState(
            None if seed is None else int(seed) % (2**32 - 1)
        )

    def reset_task(self) -> dict[str, np.ndarray]:
        """Acquire a new grasp and reset the sensor model; returns the task's raw observation
        (numpy, ``envs.shadow_hand.task``'s keys) of the acquisition's last period."""
        ts = self._dm.reset()
        self._sensor.reset(self._rng)
        return ts.observation

    def command(
        self,
        velocity: np.ndarray,
        grasp_force: float | None = None,
        finger_forces: np.ndarray | None = None,
        max_finger_force: float = math.inf,
    ) -> np.ndarray:
        """Set the next period's command: the base velocity [6] (m/s, rad/s, world; reaches
        the drive over the period) and either F* (N, split by :attr:`finger_shares`) or one
        normal-force target per fingertip [F] (N; these win when both are given); each
        fingertip target is then capped at ``max_finger_force``. Returns the fingertip targets
        [F] now applied (N)."""
        if grasp_force is None and finger_forces is None:
            raise ValueError("command needs grasp_force or finger_forces")
        task = self._task
        task.base.command(self._dm.physics, velocity, self.control_period)
        if finger_forces is not None:
            task.fingers.set_finger_forces(finger_forces)
        else:
            task.fingers.set_grasp_force(grasp_force)
        task.fingers.desired = np.minimum(task.fingers.desired, max_finger_force)
        return self.finger_targets

    def run_period(self) -> dict[str, np.ndarray]:
        """Run one control period with the last :meth:`command`; returns the task's raw
        observation (numpy, ``envs.shadow_hand.task``'s keys, ``lost`` included). Unlike
        :meth:`step` it keeps no episode count and ends nothing."""
        task, physics = self._task, self._dm.physics
        task.run_control_period(physics)
        return task.get_observation(physics)

    def read_sensors(self, obs: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """What the fingertip sensors report for a raw observation's window, in each fingertip's
        own frame (a hardware driver sends exactly this): (force [W, F, 3] N, contact location
        on the pad [W, F, 3] m, contact [W, F] bool). Draws the sensor noise from the env's
        seeded generator, as the env's own observations do."""
        return self._sensor.measure(obs, self._rng)

    def read_slip(self, obs: dict[str, np.ndarray], contact: np.ndarray) -> np.ndarray:
        """The slip velocity the taxel arrays report for a raw observation's window, in each
        fingertip's own frame [W, F, 3] (m/s), given the measured ``contact`` [W, F] of
        :meth:`read_sensors` on the same window (call it right after, as the env's own
        observations do: the noise draws follow those). Envs without taxels raise."""
        return self._sensor.measure_slip(obs, contact, self._rng)

    @property
    def has_taxels(self) -> bool:
        """The fingertips are taxel arrays: the env emits ``("tactile", "slip_velocity")``."""
        return self.taxel_cfg is not None

    @property
    def finger_shares(self) -> np.ndarray:
        """Each fingertip's normal-force target per N of F* [F] (force closure: thumb 1.5,
        fingers 0.75)."""
        return np.asarray(self._task.fingers.shares, dtype=float).copy()

    @property
    def finger_targets(self) -> np.ndarray:
        """The fingertip normal-force targets now applied [F], N (a copy)."""
        return self._task.fingers.desired.copy()

    # --- helpers ---
    def _observation(
        self, obs: dict[str, np.ndarray], extra: dict[str, torch.Tensor] | None = None
    ) -> TensorDict:
        """The TensorDict of a raw observation, with ``extra`` entries (reward, done flags)
        after its own, in one construction rather than a set / update each."""
        force, position, contact = self._sensor.read(obs, self._rng)
        slip = self._sensor.read_slip(obs, contact, self._rng) if self.has_taxels else None
        q = obs["object_quaternion"]
        vel = obs["object_velocity"]
        angular_world = quat_rotate(q, vel[3:])  # free-joint angular velocity is body-frame
        np_dtype = _NUMPY_DTYPES.get(self.dtype) if self.device.type == "cpu" else None

        def t(x):
            if np_dtype is not None:
                # numpy's float64 -> dtype cast is the same IEEE rounding as torch's; it and
                # from_numpy cost ~4 us against ~13 us for as_tensor(..., dtype=...)
                return torch.from_numpy(np.asarray(x).astype(np_dtype, copy=False))
            return torch.as_tensor(np.asarray(x), dtype=self.dtype, device=self.device)

        tactile = {
            "force": t(force),
            "position": t(position),
            "contact": torch.as_tensor(contact, device=self.device),
            "time": t(obs["tactile_time"]),
        }
        if slip is not None:
            tactile["slip_velocity"] = t(slip)
        return TensorDict(
            {
                "tactile": tactile,
                "proprio": {"qpos": t(obs["qpos"])},
                "privileged": {
                    "object_position": t(obs["object_position"]),
                    "object_orientation": t(q),
                    "object_linear_velocity": t(vel[:3]),
                    "object_angular_velocity": t(angular_world),
                    "object_trajectory": t(obs["object_position_window"]),
                    "contact_position": t(obs["tactile_position"]),
                    "mass": t([self.scene.mass]),
                    "slip": t(obs["slip"]),
                    "grasp_duration": t([self._held_time]),
                },
                **(extra or {}),
            },
            batch_size=(),
            device=self.device,
        )

    @property
    def physics(self):
        """The dm_control physics (for inspection and tests)."""
        return self._dm.physics

    def object_boxes(self) -> dict[str, np.ndarray]:
        """The object's shape as boxes in its own frame (the frame of ``("privileged",
        "object_position")`` / ``"object_orientation"``), for drawing it: ``centers`` [K, 3] m,
        ``half_sizes`` [K, 3] m, ``quaternions`` [K, 4] (w, x, y, z). A box geom is itself; any
        other geom (the prism's mesh) is its bounding box in the geom's frame."""
        model = self.physics.model
        body = self.physics.index.object_body
        geoms = np.flatnonzero(model.geom_bodyid == body)
        centers, halves, quats = [], [], []
        for g in geoms:
            aabb = model.geom_aabb[g]  # [center (3), half sizes (3)] in the geom's frame
            rot = np.zeros(9)
            mujoco.mju_quat2Mat(rot, model.geom_quat[g])
            centers.append(model.geom_pos[g] + rot.reshape(3, 3) @ aabb[:3])
            halves.append(aabb[3:])
            quats.append(model.geom_quat[g])
        return {
            "centers": np.asarray(centers),
            "half_sizes": np.asarray(halves),
            "quaternions": np.asarray(quats),
        }

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(shape={self.scene.shape}, mass={self.scene.mass}, "
            f"friction={self.scene.friction}, motion={self.motion.kind}, "
            f"window={self.window}, fingers={self.n_fingers}, "
            f"sensor={_sensor_repr(self.sensor_cfg)}"
            + (f", taxels={self.taxel_cfg}" if self.has_taxels else "")
            + ")"
        )


def _sensor_repr(cfg: TactileSensorConfig) -> str:
    if cfg.ideal:
        return "ideal"
    if cfg.ideal_force:  # only the slip velocity is noisy
        slip = ", ".join(
            f"{f.name}={getattr(cfg, f.name)}"
            for f in dataclasses.fields(cfg)
            if f.name.startswith("slip_") and getattr(cfg, f.name)
        )
        return f"ideal force and location ({slip})"
    return repr(cfg)


def make_env(
    mass: float = 0.9,
    motion: str | NominalMotion = "z_lift",
    size: tuple[float, float, float] | None = None,
    friction: float | None = None,
    sensor: TactileSensorConfig | dict | str | None = None,
    seed: int | None = None,
    sensor_rate: float | None = None,
    duration: float | None = None,
    shape: str | None = None,
    com_offset: tuple[float, float, float] | None = None,
    taxels: TaxelConfig | dict | bool | None = None,
    **kwargs,
) -> ShadowHandGraspEnv:
    """Factory for :class:`ShadowHandGraspEnv` (picklable through ``functools.partial`` for
    ``ParallelEnv``). ``sensor`` may be a dict of :class:`TactileSensorConfig` fields;
    ``sensor_rate`` (Hz) and ``duration`` (s) override the task's; ``shape``, ``size``,
    ``friction`` and ``com_offset`` the scene's object (None: ``SceneConfig``'s default);
    ``taxels`` (recipes: ``env.kwargs.taxels``) true, false or a dict of
    :class:`~envs.shadow_hand.taxels.TaxelConfig` fields: fingertip taxel arrays."""
    taxels = taxel_config(taxels)
    if isinstance(sensor, str):
        presets = {"ideal": TactileSensorConfig, "realistic": TactileSensorConfig.realistic}
        if sensor not in presets:
            raise ValueError(f"sensor must be one of {sorted(presets)} or a config, got {sensor!r}")
        sensor = presets[sensor]()
    if isinstance(sensor, dict):
        sensor = TactileSensorConfig(**sensor)
    task = kwargs.pop("task", None) or TaskConfig()
    task_overrides = {
        k: v for k, v in {"sensor_rate": sensor_rate, "duration": duration}.items() if v is not None
    }
    task = dataclasses.replace(task, **task_overrides)
    if not math.isfinite(mass) or mass <= 0:
        raise ValueError(f"mass must be a positive number of kg, got {mass!r}")
    return ShadowHandGraspEnv(
        mass=mass, motion=motion, size=size, friction=friction, sensor=sensor, seed=seed,
        task=task, shape=shape, com_offset=com_offset, taxels=taxels, **kwargs,
    )  # fmt: skip


def taxel_config(taxels) -> TaxelConfig | None:
    """``env.kwargs.taxels`` as a config: true (the default arrays), false / None (none), a
    :class:`TaxelConfig` or a dict of its fields. Anything else raises a ``ValueError`` naming
    the field."""
    if taxels is None or taxels is False:
        return None
    if taxels is True:
        return TaxelConfig()
    if isinstance(taxels, TaxelConfig):
        return taxels
    if isinstance(taxels, Mapping):
        known = {f.name for f in dataclasses.fields(TaxelConfig)}
        unknown = sorted(set(map(str, taxels)) - known)
        if unknown:
            raise ValueError(
                f"env.kwargs.taxels: unknown fields {unknown}; TaxelConfig has {sorted(known)}"
            )
        return TaxelConfig(**dict(taxels))
    raise ValueError(
        f"env.kwargs.taxels must be true, false or a map of TaxelConfig fields, got {taxels!r}"
    )
