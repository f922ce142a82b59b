"""The grasp task (dm_control): acquire a fingertip grasp at reset, then hold it through a motion.

One control step (default 10 Hz) runs ``W`` sensor samples (default 100 Hz); at each the low-level
controller updates the finger force loops and the base drive, the physics advances, and the
fingertip contact sensors are recorded into the window that the step emits.

Observations (numpy, per step):
    ``tactile_force`` [W, F, 3] force on the object per fingertip, world, N;
    ``tactile_location`` [W, F, 3] contact point in the fingertip (distal body) frame, m: what a
    fingertip tactile sensor reports; ``pad_position`` [W, F, 3] and ``pad_rotation`` [W, F, 3, 3]
    the fingertip frames (world <- fingertip) by forward kinematics of the joint positions;
    ``tactile_position`` [W, F, 3] the simulator's contact point, world, m (for checks only);
    ``tactile_contact`` [W, F]; ``tactile_time`` [W] s since the grasp was acquired (the instant
    of the sample: sensors, contact points and kinematics all come from the same forward pass);
    ``joint_positions`` / ``joint_velocities`` [W, 22] and ``base_position`` [W, 3] /
    ``base_quaternion`` [W, 4] (hand mount pose, world) at each sample: proprioception, what a
    hardware driver reports (zeros unless ``TaskConfig.record_proprio``: they cost ~25 us per
    sample and the sim env does not emit them); ``qpos`` [22] hand joints at the end of the step;
    ``object_position`` [3], ``object_quaternion`` [4], ``object_velocity`` [6] and
    ``object_position_window`` [W, 3] (the object centre at each sample) (privileged);
    ``slip`` [1] mm, object displacement relative to the grasp centroid since acquisition, in the
    hand frame (privileged); ``lost`` [1] 1.0 once the object is lost.
The reward is 0: this env computes no energy (the energy transforms do, downstream).
"""

from __future__ import annotations

import collections
import dataclasses

import dm_env
import mujoco
import numpy as np
from dm_control.rl import control
from dm_control.suite import base
from dm_env import specs

from envs.shadow_hand.controller import (
    BaseDriver,
    ControllerConfig,
    FingerForceController,
    GraspTargets,
)
from envs.shadow_hand.grasp_pose import solve_grasp_targets
from envs.shadow_hand.physics import GraspPhysics
from envs.shadow_hand.scene import SceneConfig, build_scene_xml, wrist_pivot
from envs.shadow_hand.taxels import TaxelConfig, TaxelGrid

__all__ = ["GraspEnvironment", "GraspTask", "TaskConfig", "make_environment"]


@dataclasses.dataclass(frozen=True)
class TaskConfig:
    """Timing, acquisition and failure criteria of the grasp task.

    Args:
        control_rate: control steps per second, Hz.
        sensor_rate: tactile samples per second (a multiple of control_rate), Hz.
        duration: episode length (the paper's target grasp duration), s.
        acquisition_force: F* while the grasp is acquired at reset, N.
        acquisition_time: seconds of closing without gravity, then the same of gravity ramp.
        slip_limit: the object counts as lost beyond this displacement in the hand, mm.
        reset_jitter: standard deviation of a random offset of the object's start position (each
            axis, m), drawn from the task's seeded random state; 0 starts every episode from the
            same state. The only source of randomness in the simulation itself.
        record_proprio: record joint positions / velocities and the base pose at every sample
            (the hardware sim server sends them; the physics is the same either way).
    """

    control_rate: float = 10.0
    sensor_rate: float = 100.0
    duration: float = 25.0
    acquisition_force: float = 5.0
    acquisition_time: float = 0.5
    slip_limit: float = 10.0
    reset_jitter: float = 0.0005
    record_proprio: bool = False

    def __post_init__(self) -> None:
        ratio = self.sensor_rate / self.control_rate
        if not self.control_rate > 0 or abs(ratio - round(ratio)) > 1e-9 or ratio < 1:
            raise ValueError(
                "task.sensor_rate must be a positive multiple of task.control_rate, got "
                f"{self.sensor_rate} Hz and {self.control_rate} Hz"
            )
        if not self.slip_limit > 0:
            raise ValueError(f"task.slip_limit must be > 0 mm, got {self.slip_limit}")
        if not 0 <= self.reset_jitter <= 0.003:
            raise ValueError(f"task.reset_jitter must be in [0, 0.003] m, got {self.reset_jitter}")

    @property
    def samples_per_step(self) -> int:
        return int(round(self.sensor_rate / self.control_rate))


class GraspTask(base.Task):
    """Hold a cuboid in a fingertip grasp while the base performs a motion."""

    def __init__(
        self,
        physics: GraspPhysics,
        scene: SceneConfig,
        task: TaskConfig | None = None,
        controller: ControllerConfig | None = None,
        random=None,
        taxels: TaxelConfig | None = None,
    ):
        super().__init__(random=random)
        self.scene = scene
        self.cfg = task or TaskConfig()
        self.controller_cfg = controller or ControllerConfig()
        # the pads sit on the faces the grasp squeezes: only the width between them matters
        self.targets: GraspTargets = solve_grasp_targets(physics.model.ptr, (scene.grip_width,))[0]
        self.fingers = FingerForceController(physics, self.targets, self.controller_cfg)
        self.base = BaseDriver(physics, wrist_pivot(), self.controller_cfg.base_bandwidth)
        dt = physics.model.opt.timestep
        self.physics_steps_per_sample = max(1, int(round(1.0 / (self.cfg.sensor_rate * dt))))
        self._sample_dt = dt * self.physics_steps_per_sample
        self._gravity = physics.model.opt.gravity.copy()
        self._window: dict[str, np.ndarray] = {}
        self._last_force = physics.tip_contacts()[1]  # latest sensor sample's forces [F, 3]
        self._lost = False
        self._slip = 0.0
        self._rel0 = np.zeros(3)
        self._t0 = 0.0
        self._hand_qpos_index = physics.index.hand_qpos
        # fingertip taxel arrays (None: the contact sensors alone, the default)
        self.taxels = (
            None
            if taxels is None
            else TaxelGrid(taxels, physics.model.ptr, physics.index, self.cfg.samples_per_step)
        )

    # --- dm_control Task API ---
    def action_spec(self, physics):
        hi = np.array([0.5, 0.5, 0.5, 3.0, 3.0, 3.0, self.controller_cfg.max_grasp_force])
        lo = -hi
        lo[6] = 0.0
        return specs.BoundedArray((7,), np.float64, lo, hi, name="action")

    def initialize_episode(self, physics: GraspPhysics) -> None:
        self.acquire(physics)
        super().initialize_episode(physics)

    def before_step(self, action, physics: GraspPhysics) -> None:
        action = np.asarray(action, dtype=float)
        self.base.command(physics, action[:6], 1.0 / self.cfg.control_rate)
        self.fingers.set_grasp_force(action[6])

    def after_step(self, physics: GraspPhysics) -> None:
        pass

    def get_observation(self, physics: GraspPhysics):
        obs = collections.OrderedDict(self._window)
        obs["qpos"] = physics.hand_qpos()
        obs["object_position_window"] = obs.pop("object_position")
        obs["object_position"] = physics.object_position()
        obs["object_quaternion"] = physics.object_quaternion()
        obs["object_velocity"] = physics.object_velocity()
        obs["slip"] = np.array([self._slip])
        obs["lost"] = np.array([float(self._lost)])
        return obs

    def get_reward(self, physics):
        return 0.0

    def get_termination(self, physics):
        return 0.0 if self._lost else None

    # --- grasp physics ---
    def acquire(self, physics: GraspPhysics) -> None:
        """Close the fingertips on the object without gravity, then ramp gravity in.

        Deterministic for a given random state: every episode starts with the hand in the nominal
        pinch posture, pads retracted, the object at rest at ``scene.object_offset`` plus the seeded
        ``reset_jitter``; nothing is welded. The last control period is recorded as the first
        window, and episode time 0 is its last sample.
        """
        m, d = physics.model, physics.data
        with physics.reset_context():
            d.qpos[:] = m.qpos0
            d.qvel[:] = 0
            for fi, q in zip(physics.index.fingers, self.targets.posture, strict=True):
                d.qpos[fi.qpos] = q
            i = physics.index.object_qpos
            jitter = (
                self.random.normal(0.0, self.cfg.reset_jitter, 3) if self.cfg.reset_jitter else 0
            )
            d.qpos[i : i + 3] = np.asarray(self.scene.object_offset) + jitter
            d.qpos[i + 3 : i + 7] = (1, 0, 0, 0)
        self._last_force = physics.tip_contacts()[1]
        self.fingers.reset(depth=np.full(len(self.targets.push), -0.002))
        self.base.reset(physics)
        self.fingers.set_grasp_force(self.acquisition_grasp_force())
        n = int(round(self.cfg.acquisition_time * self.cfg.sensor_rate))
        w = self.cfg.samples_per_step
        m.opt.gravity[:] = 0.0
        try:
            for k in range(2 * n - w):
                m.opt.gravity[:] = self._gravity * min(1.0, max(0.0, (k - n) / n * 1.5))
                self._substep(physics)
            m.opt.gravity[:] = self._gravity
            # the last control period of the acquisition (full gravity, at rest) is the first
            # window the episode emits; episode time 0 is its last sample
            self._t0 = 0.0
            win = self._record_window(physics)
        finally:
            m.opt.gravity[:] = self._gravity
        self._t0 = float(win["tactile_time"][-1])
        win["tactile_time"] -= self._t0
        self._rel0 = self._object_in_hand(physics)
        self._lost = False
        self._slip = 0.0
        self._window = win

    def acquisition_grasp_force(self) -> float:
        """F* while the grasp is acquired, N: ``task.acquisition_force``, raised where friction
        alone would not carry the object's weight with a 1.5x margin (a low friction, a heavy
        object, the prism's sloped faces that the squeeze pushes down), so that every object
        starts held; a real hand picks an object up with the force that lifts it.

        Each fingertip's normal force N carries mu N cos(slope) - N sin(slope) of weight (the
        slope of the gripped faces: the prism's; 0 for box and hammer)."""
        s = self.scene
        slope = 0.0
        if s.shape == "prism":
            slope = np.arctan2(0.5 * (s.size[0] - s.size[3]), s.size[2])
        per_newton = (s.friction * np.cos(slope) - np.sin(slope)) * self.fingers.shares.sum()
        weight = s.mass * float(np.linalg.norm(self._gravity))
        need = 1.5 * weight / per_newton if per_newton > 0 else np.inf
        return float(
            min(max(self.cfg.acquisition_force, need), self.controller_cfg.max_grasp_force)
        )

    def run_control_period(self, physics: GraspPhysics) -> None:
        """Advance one control period at the sensor rate, recording the tactile window."""
        win = self._record_window(physics)
        if physics.data.warning[mujoco.mjtWarning.mjWARN_BADQACC].number:
            raise RuntimeError(
                "MuJoCo reported an unstable simulation (bad qacc); lower scene.timestep"
            )
        self._slip = float(np.linalg.norm(self._object_in_hand(physics) - self._rel0)) * 1000
        few_contacts = (win["tactile_contact"].sum(-1) < 2).all()
        if self._slip > self.cfg.slip_limit or few_contacts:
            self._lost = True
        self._window = win

    def _record_window(self, physics: GraspPhysics) -> dict[str, np.ndarray]:
        """Run one control period of sensor samples and record them.

        Each sample copies what it needs straight into the window's buffers (the sensor block,
        the fingertip poses, the object centre, the time); the derived keys (force, position and
        contact split from the sensor block, the contact location in the fingertip frame, the
        episode time) are computed once for the whole window, with the same elementwise
        operations the per-sample code did, so the window is bit-identical and a sample costs
        a handful of numpy calls. Every window gets new arrays: the observation hands them out."""
        w, f = self.cfg.samples_per_step, len(self.targets.push)
        nj = len(self._hand_qpos_index)
        v = physics.views
        index = physics.index
        xpos, xmat, tips, obj = v.xpos, v.xmat, index.tip_bodies, index.object_body
        sens = np.empty((w, f, 7))  # per sample: the sensor block [found, force (3), pos (3)]
        pad_x, pad_r, obj_x = np.empty((w, f, 3)), np.empty((w, f, 3, 3)), np.empty((w, 3))
        pad_r9 = pad_r.reshape(w, f, 9)
        times = np.empty(w)
        proprio = {
            "joint_positions": np.zeros((w, nj)),
            "joint_velocities": np.zeros((w, nj)),
            "base_position": np.zeros((w, 3)),
            "base_quaternion": np.zeros((w, 4)),
        }
        record = proprio if self.cfg.record_proprio else None
        grid = self.taxels
        for k in range(w):
            self._substep(physics, sens[k], record, k)
            xpos.take(tips, axis=0, out=pad_x[k])
            xmat.take(tips, axis=0, out=pad_r9[k])
            obj_x[k] = xpos[obj]
            times[k] = v.data.time
            if grid is not None:
                grid.record(v.data, k)
        force, pos = sens[:, :, 1:4].copy(), sens[:, :, 4:7].copy()
        taxels = {} if grid is None else grid.read(pad_x, pad_r)
        return {
            "tactile_force": force,
            "tactile_position": pos,
            "tactile_location": np.einsum("wfji,wfj->wfi", pad_r, pos - pad_x),
            "pad_position": pad_x,
            "pad_rotation": pad_r,
            "tactile_contact": sens[:, :, 0] > 0,
            # the sensors are from the forward pass at the start of the sample's last mj_step
            "tactile_time": times - physics.model.opt.timestep - self._t0,
            "object_position": obj_x,
            **proprio,
            **taxels,
        }

    def _substep(
        self,
        physics: GraspPhysics,
        out: np.ndarray | None = None,
        proprio: dict[str, np.ndarray] | None = None,
        k: int = 0,
    ) -> None:
        """Controller update on the latest sensor sample, then physics to the next sample.

        The new sample's sensor block [F, 7] (found, force, position per fingertip) is written to
        ``out`` (else a new array) and its force becomes the latest sample; ``proprio`` (the
        window's proprioception buffers) gets the joints and the base pose of sample ``k``."""
        v = physics.views
        m, d = v.model, v.data
        dt = self._sample_dt
        self.fingers.apply(physics, dt, self._last_force)
        self.base.apply(physics, d.time + 0.5 * dt)
        n = self.physics_steps_per_sample
        if proprio is not None:
            if n > 1:
                mujoco.mj_step(m, d, n - 1)
            # joints at the instant of the last forward pass (the sensors' instant): mj_step
            # integrates qpos after the pass that computes the sensors and the body poses
            index = physics.index
            v.qpos.take(index.hand_qpos, out=proprio["joint_positions"][k])
            v.qvel.take(index.hand_dofs, out=proprio["joint_velocities"][k])
            mujoco.mj_step(m, d, 1)
            b = index.mount_body
            proprio["base_position"][k] = v.xpos[b]
            proprio["base_quaternion"][k] = v.xquat[b]
        else:
            mujoco.mj_step(m, d, n)
        block = v.sensordata.take(physics.index.tip_block, out=out)
        self._last_force = block[:, 1:4]

    def _object_in_hand(self, physics: GraspPhysics) -> np.ndarray:
        """Object centre relative to the mean pad point, hand-mount frame, m."""
        v = physics.views
        pads = self.fingers.pad_points(physics)
        return v.mount_rot_t @ (v.xpos[physics.index.object_body] - pads.mean(0))


class GraspEnvironment(control.Environment):
    """``control.Environment`` whose step runs the task's sensor-rate control period."""

    def step(self, action):
        if self._reset_next_step:
            self._reset_next_step = False
            return self.reset()
        self._task.before_step(action, self._physics)
        self._task.run_control_period(self._physics)
        self._task.after_step(self._physics)
        reward = self._task.get_reward(self._physics)
        observation = self._task.get_observation(self._physics)
        self._step_count += 1
        discount = self._task.get_termination(self._physics)
        if discount is not None:
            self._reset_next_step = True
            return dm_env.termination(reward, observation)
        if self._step_count >= self._step_limit:
            self._reset_next_step = True
            return dm_env.truncation(reward, observation)
        return dm_env.transition(reward, observation)


def make_environment(
    scene: SceneConfig | None = None,
    task: TaskConfig | None = None,
    controller: ControllerConfig | None = None,
    seed: int | None = None,
    taxels: TaxelConfig | None = None,
) -> GraspEnvironment:
    """Build the dm_control grasp environment (``taxels``: fingertip taxel arrays, see
    ``envs.shadow_hand.taxels``; None: the contact sensors alone)."""
    scene = scene or SceneConfig()
    task = task or TaskConfig()
    physics = GraspPhysics.from_xml_string(build_scene_xml(scene))
    physics.legacy_step = False
    grasp = GraspTask(physics, scene, task, controller, random=seed, taxels=taxels)
    env = GraspEnvironment(
        physics, grasp, time_limit=task.duration, control_timestep=1.0 / task.control_rate
    )
    return env
