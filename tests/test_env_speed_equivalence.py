"""The sensor-rate loop's fast paths against the straightforward code they replaced, bit for bit.

The controller, the window recording, the base command and the observation were rewritten for
speed (batched numpy calls, buffers written in place, fewer wrapper lookups) under the rule that
every result stays bit-identical. The reference implementations below are that original code,
kept slow and obvious on purpose (a loop over fingers, one sample at a time, ``np.linalg.solve``,
``np.cross``, one ``torch.as_tensor`` per key); each test runs both on the same states and
compares bytes (``tobytes``/``torch.equal`` with dtypes), not tolerances.
"""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
import torch
from tensordict import TensorDict

from envs.shadow_hand.controller import DISTAL_COUPLING, BaseDriver
from envs.shadow_hand.env import make_env, quat_rotate
from envs.shadow_hand.task import TaskConfig


def same_bits(a, b) -> bool:
    a, b = np.asarray(a), np.asarray(b)
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


def action(k: int) -> np.ndarray:
    """A varied command: F* between 2 and 12 N, nonzero linear and angular velocities."""
    u = np.zeros(7)
    u[:3] = 0.03 * np.array([np.sin(0.7 * k), np.cos(0.5 * k), np.sin(0.3 * k + 1)])
    u[3:6] = 0.1 * np.array([np.cos(0.4 * k), np.sin(0.6 * k), np.cos(0.9 * k + 2)])
    u[6] = 7.0 + 5.0 * np.sin(0.8 * k)
    return u


# --- reference implementations: the code before the speed-up, verbatim in substance ---
class ReferenceFingerController:
    """``FingerForceController`` as first written: per-finger loop, zero-padded Jacobian batch."""

    def __init__(self, physics, targets, cfg):
        self.cfg, self.targets = cfg, targets
        self.fingers = physics.index.fingers
        axis = targets.push[0] / np.linalg.norm(targets.push[0])
        self.common = targets.push @ axis
        self.common /= np.linalg.norm(self.common)
        self.jacp = np.zeros((3, physics.model.nv))
        n, width = len(self.fingers), max(len(fi.dofs) for fi in self.fingers)
        self.jac_batch, self.points = np.zeros((n, 3, width)), np.zeros((n, 3))
        self.pad_mask, self.bias_mask = np.zeros((n, width)), np.zeros((n, width))
        self.qpos_pad = np.zeros((n, width), dtype=int)
        self.posture_pad, self.lo, self.hi = (np.zeros((n, width)) for _ in range(3))
        ctrlrange = physics.model.actuator_ctrlrange
        for i, fi in enumerate(self.fingers):
            k = len(fi.dofs)
            self.pad_mask[i, :k] = 1.0
            self.bias_mask[i, :k] = 1.0 if k > 3 else 0.0
            self.qpos_pad[i, :k] = fi.qpos
            self.posture_pad[i, :k] = targets.posture[i]
            self.lo[i, :k], self.hi[i, :k] = ctrlrange[fi.actuators, 0], ctrlrange[fi.actuators, 1]
        self.act_flat = np.concatenate([fi.actuators for fi in self.fingers])
        self.active = self.pad_mask.astype(bool)
        self.damping = cfg.ik_damping * np.eye(3)
        self.depth, self.desired = np.zeros(n), np.zeros(n)

    def apply(self, physics, dt, force):
        m, d = physics.model.ptr, physics.data.ptr
        cfg = self.cfg
        mb = physics.index.mount_body
        rot = physics.data.xmat[mb].reshape(3, 3)
        normal = np.einsum("ij,ij->i", force, self.targets.push @ rot.T)
        depth = self.depth + cfg.force_gain * dt * (self.desired - normal)
        depth -= (depth @ self.common) * self.common
        self.depth = np.clip(depth, *cfg.depth_limits)
        rot = d.xmat[mb].reshape(3, 3)
        goal = d.xpos[mb] + (self.targets.contact + self.depth[:, None] * self.targets.push) @ rot.T
        jac = self.jac_batch
        jac[:] = 0.0
        for i, fi in enumerate(self.fingers):
            body = fi.body
            self.points[i] = d.xpos[body] + d.xmat[body].reshape(3, 3) @ self.targets.pad_local[i]
            mujoco.mj_jac(m, d, self.jacp, None, self.points[i], body)
            jac[i, :, : len(fi.dofs)] = self.jacp[:, fi.dofs]
            if fi.distal_dof >= 0:
                jac[i, :, len(fi.dofs) - 1] += DISTAL_COUPLING * self.jacp[:, fi.distal_dof]
        q = d.qpos[self.qpos_pad] * self.pad_mask
        err = goal - self.points
        bias = cfg.posture_gain * (self.posture_pad - q) * self.bias_mask
        jb = np.einsum("fij,fj->fi", jac, bias)
        lhs = np.einsum("fij,fkj->fik", jac, jac) + self.damping
        sol = np.linalg.solve(lhs, np.stack([err, jb], axis=-1))
        jt = jac.transpose(0, 2, 1)
        dq = np.einsum("fji,fi->fj", jt, sol[..., 0] - sol[..., 1]) + bias
        target = np.clip(q + dq, self.lo, self.hi)
        d.ctrl[self.act_flat] = target[self.active]


def reference_base_apply(base, physics, t_mid):
    """``BaseDriver.apply`` as first written (``planned`` plus the PD law)."""
    q_des, v_des = base.planned(t_mid)
    d = physics.data.ptr
    err_q = q_des - d.qpos[base._qadr]
    err_v = v_des - d.qvel[base._dadr]
    d.ctrl[base._act] = base._armature * base.acc + base._kp * err_q + base._kd * err_v


def reference_joint_velocity(base, q, v, u, period):
    """``BaseDriver._joint_velocity`` as first written (``np.cross``, numpy scalars)."""
    v_c, w = u[:3], u[3:]
    a, b = q[3], q[4]
    ca, sa, cb, sb = np.cos(a), np.sin(a), np.cos(b), np.sin(b)
    e = np.array([[1.0, 0.0, sb], [0.0, ca, -sa * cb], [0.0, sa, ca * cb]])
    rates = np.linalg.solve(e, w)
    angles = q[3:] + 0.5 * (v[3:] + rates) * period
    a, b, c = angles
    ca, sa, cb, sb, cc, sc = np.cos(a), np.sin(a), np.cos(b), np.sin(b), np.cos(c), np.sin(c)
    rx = np.array([[1, 0, 0], [0, ca, -sa], [0, sa, ca]])
    ry = np.array([[cb, 0, sb], [0, 1, 0], [-sb, 0, cb]])
    rz = np.array([[cc, -sc, 0], [sc, cc, 0], [0, 0, 1]])
    lever = (rx @ ry @ rz) @ (-base._pivot0)
    return np.concatenate([v_c - np.cross(w, lever), rates])


def reference_window(task, physics, fingers, state):
    """``GraspTask._record_window`` + ``_substep`` as first written: one sample at a time, every
    key written per sample. ``state["contacts"]`` carries the latest sensor sample."""
    cfg = task.cfg
    w, f = cfg.samples_per_step, len(task.targets.push)
    nj = len(physics.index.hand_qpos)
    win = {
        "tactile_force": np.zeros((w, f, 3)),
        "tactile_position": np.zeros((w, f, 3)),
        "tactile_location": np.zeros((w, f, 3)),
        "pad_position": np.zeros((w, f, 3)),
        "pad_rotation": np.zeros((w, f, 3, 3)),
        "tactile_contact": np.zeros((w, f), dtype=bool),
        "tactile_time": np.zeros(w),
        "object_position": np.zeros((w, 3)),
        "joint_positions": np.zeros((w, nj)),
        "joint_velocities": np.zeros((w, nj)),
        "base_position": np.zeros((w, 3)),
        "base_quaternion": np.zeros((w, 4)),
    }
    for k in range(w):
        d = physics.data.ptr
        dt = task._sample_dt
        fingers.apply(physics, dt, state["contacts"][1])
        reference_base_apply(task.base, physics, d.time + 0.5 * dt)
        n = task.physics_steps_per_sample
        if cfg.record_proprio:
            if n > 1:
                mujoco.mj_step(physics.model.ptr, d, n - 1)
            index = physics.index
            joints = (d.qpos[index.hand_qpos].copy(), d.qvel[index.hand_dofs].copy())
            mujoco.mj_step(physics.model.ptr, d, 1)
        else:
            mujoco.mj_step(physics.model.ptr, d, n)
        block = physics.data.ptr.sensordata[physics.index.tip_block]
        state["contacts"] = contact, force, pos = block[:, 0] > 0, block[:, 1:4], block[:, 4:7]
        b = physics.index.tip_bodies
        pad_x, pad_r = physics.data.xpos[b].copy(), physics.data.xmat[b].reshape(-1, 3, 3).copy()
        win["tactile_force"][k] = force
        win["tactile_position"][k] = pos
        win["tactile_location"][k] = np.einsum("fji,fj->fi", pad_r, pos - pad_x)
        win["pad_position"][k] = pad_x
        win["pad_rotation"][k] = pad_r
        win["tactile_contact"][k] = contact
        win["object_position"][k] = physics.data.xpos[physics.index.object_body].copy()
        if cfg.record_proprio:
            mb = physics.index.mount_body
            win["joint_positions"][k], win["joint_velocities"][k] = joints
            win["base_position"][k] = d.xpos[mb]
            win["base_quaternion"][k] = d.xquat[mb]
        win["tactile_time"][k] = physics.data.time - physics.model.opt.timestep - task._t0
    return win


def reference_object_in_hand(task, physics):
    rot = physics.data.xmat[physics.index.mount_body].reshape(3, 3).copy()
    d = physics.data
    pads = np.stack(
        [
            d.xpos[fi.body] + d.xmat[fi.body].reshape(3, 3) @ p
            for fi, p in zip(physics.index.fingers, task.targets.pad_local, strict=True)
        ]
    )
    return rot.T @ (physics.data.xpos[physics.index.object_body].copy() - pads.mean(0))


def reference_sensor_read(sensor, window, rng):
    """``TactileSensorModel.read`` (``measure`` composed with the fingertip frames) as first
    written (``np.einsum``, ``np.linalg.norm``)."""
    cfg = sensor.cfg
    rot, found = window["pad_rotation"], window["tactile_contact"]
    f_local = np.einsum("wfji,wfj->wfi", rot, window["tactile_force"])
    loc = window["tactile_location"]
    if not cfg.ideal:
        if cfg.force_noise > 0:
            f_local = f_local + rng.normal(0.0, cfg.force_noise, f_local.shape)
        f_local = f_local + sensor._bias
        if cfg.force_resolution > 0:
            f_local = np.round(f_local / cfg.force_resolution) * cfg.force_resolution
        if cfg.location_noise > 0:
            loc = loc + rng.normal(0.0, cfg.location_noise, loc.shape)
        if cfg.location_resolution > 0:
            loc = np.round(loc / cfg.location_resolution) * cfg.location_resolution
    contact = found & (np.linalg.norm(f_local, axis=-1) > cfg.contact_threshold)
    loc = np.where(contact[..., None], loc, sensor.pad_centre)
    rot, pad = window["pad_rotation"], window["pad_position"]
    force = np.einsum("wfij,wfj->wfi", rot, f_local)
    position = pad + np.einsum("wfij,wfj->wfi", rot, loc)
    return force, position, contact


def reference_observation(env, obs, rng):
    """``ShadowHandGraspEnv._observation`` as first written (one ``torch.as_tensor`` per key)."""
    force, position, contact = reference_sensor_read(env._sensor, obs, rng)
    q, vel = obs["object_quaternion"], obs["object_velocity"]
    w, u = q[0], q[1:]
    v = vel[3:]
    angular_world = v + 2 * np.cross(u, np.cross(u, v) + w * v)

    def t(x):
        return torch.as_tensor(np.asarray(x), dtype=env.dtype, device=env.device)

    return TensorDict(
        {
            "tactile": {
                "force": t(force),
                "position": t(position),
                "contact": torch.as_tensor(contact, device=env.device),
                "time": t(obs["tactile_time"]),
            },
            "proprio": {"qpos": t(obs["qpos"])},
            "privileged": {
                "object_position": t(obs["object_position"]),
                "object_orientation": t(q),
                "object_linear_velocity": t(vel[:3]),
                "object_angular_velocity": t(angular_world),
                "object_trajectory": t(obs["object_position_window"]),
                "contact_position": t(obs["tactile_position"]),
                "mass": t([env.scene.mass]),
                "slip": t(obs["slip"]),
                "grasp_duration": t([env._held_time]),
            },
        },
        batch_size=(),
        device=env.device,
    )


# --- tests ---
def test_controller_step_equals_the_per_finger_reference_on_varied_states():
    env = make_env(mass=0.9, seed=0)
    env.reset_task()
    task, physics = env._task, env.physics
    m, d = physics.model.ptr, physics.data.ptr
    ref = ReferenceFingerController(physics, task.targets, task.controller_cfg)
    rng = np.random.default_rng(1)
    hand = physics.index.hand_qpos
    checked = 0
    for k in range(24):
        if k % 3 == 0:  # a state the task reaches: run a period under a varied command
            task.before_step(action(k), physics)
            task.run_control_period(physics)
        else:  # a perturbed pose (the thumb's redundancy, the base rotation) and random inputs
            d.qpos[hand] += rng.normal(0.0, 0.05, len(hand))
            d.qpos[3:6] += rng.normal(0.0, 0.1, 3)
            mujoco.mj_forward(m, d)
        block = np.zeros((len(task.targets.push), 7))  # forces as the task passes them
        block[:, 1:4] = task._last_force if k % 3 == 0 else rng.normal(0.0, 3.0, (3, 3))
        if k % 4 == 1:
            block[rng.integers(3)] = 0.0  # a fingertip out of contact
        force = block[:, 1:4]
        depth = rng.uniform(-0.012, 0.022, 3) if k % 3 else task.fingers.depth.copy()
        desired = rng.uniform(0.0, 15.0, 3) if k % 3 else task.fingers.desired.copy()
        ctrl0 = d.ctrl.copy()
        ref.depth, ref.desired = depth.copy(), desired.copy()
        ref.apply(physics, task._sample_dt, force)
        expect = d.ctrl.copy()
        d.ctrl[:] = ctrl0
        task.fingers.depth, task.fingers.desired = depth.copy(), desired.copy()
        task.fingers.apply(physics, task._sample_dt, force)
        assert same_bits(task.fingers.depth, ref.depth), k
        assert same_bits(d.ctrl, expect), k
        assert not same_bits(expect, ctrl0)  # the step did something
        checked += 1
    assert checked == 24


@pytest.mark.parametrize(
    "kwargs",
    [
        {"mass": 0.9, "seed": 0},
        {"mass": 0.3, "seed": 2, "shape": "prism", "sensor_rate": 50.0},
        {"mass": 0.9, "seed": 4, "task": TaskConfig(record_proprio=True)},
    ],
    ids=["default", "prism_50hz", "proprio"],
)
def test_windows_equal_the_sample_by_sample_reference(kwargs):
    """Two identical envs from one seed: one runs the task's windows, the other the reference
    loop (reference controller and base drive included); every key, every step, every bit."""
    env, twin = make_env(**kwargs), make_env(**kwargs)
    env.reset_task()
    twin.reset_task()
    task, physics = env._task, env.physics
    twin_task, twin_physics = twin._task, twin.physics
    fingers = ReferenceFingerController(twin_physics, twin_task.targets, twin_task.controller_cfg)
    fingers.depth = twin_task.fingers.depth.copy()
    for key, value in twin_task._window.items():  # both acquired their grasp with the task
        assert same_bits(task._window[key], value), key
    # the latest sample is the acquisition window's last (reset's forward pass came after it),
    # passed as the task passes forces: a view of the sensor block
    block = np.zeros((len(task.targets.push), 7))
    block[:, 1:4] = twin_task._window["tactile_force"][-1]
    state = {"contacts": (None, block[:, 1:4], None)}
    for k in range(8):
        task.before_step(action(k), physics)
        twin_task.before_step(action(k), twin_physics)
        fingers.desired = twin_task.fingers.desired.copy()
        win = task._record_window(physics)
        expect = reference_window(twin_task, twin_physics, fingers, state)
        assert list(win) == list(expect)
        for key in expect:
            assert same_bits(win[key], expect[key]), (k, key)
        assert same_bits(task.fingers.depth, fingers.depth)
        assert same_bits(
            task._object_in_hand(physics), reference_object_in_hand(twin_task, twin_physics)
        )
    for name in ("qpos", "qvel", "ctrl", "sensordata"):
        assert same_bits(getattr(physics.data, name), getattr(twin_physics.data, name)), name
    assert np.abs(physics.data.qvel).max() > 0  # the hand moved


def test_base_command_equals_the_reference_on_random_inputs():
    env = make_env(mass=0.9, seed=0)
    base: BaseDriver = env._task.base
    rng = np.random.default_rng(2)
    for _ in range(300):
        q, v, u = rng.normal(0.0, 0.5, 6), rng.normal(0.0, 1.0, 6), rng.normal(0.0, 1.0, 6)
        period = float(rng.uniform(0.01, 0.2))
        assert same_bits(
            base._joint_velocity(q, v, u, period), reference_joint_velocity(base, q, v, u, period)
        )


def test_quat_rotate_equals_the_cross_product_formula():
    rng = np.random.default_rng(3)
    for _ in range(2000):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        v = rng.normal(size=3) * 10.0 ** rng.integers(-6, 4)
        w, u = q[0], q[1:]
        assert same_bits(quat_rotate(q, v), v + 2 * np.cross(u, np.cross(u, v) + w * v))
    q32 = np.array([1.0, 0.0, 0.0, 0.0], dtype=np.float32)  # other dtypes: numpy's own formula
    assert quat_rotate(q32, np.ones(3, dtype=np.float32)).dtype == np.float32


@pytest.mark.parametrize(
    "dtype, sensor", [(torch.float32, "realistic"), (torch.float64, "realistic"),
                      (torch.float32, "ideal")]
)  # fmt: skip
def test_observation_equals_the_reference(dtype, sensor):
    env = make_env(mass=0.5, seed=5, sensor=sensor, dtype=dtype)
    env.reset()
    for k in range(3):
        env.command(action(k)[:6], grasp_force=action(k)[6])
        obs = env.run_period()
        env._held_time = 0.1 * (k + 1)
        state = env._rng.bit_generator.state
        got = env._observation(obs)
        env._rng.bit_generator.state = state
        expect = reference_observation(env, obs, env._rng)
        assert list(got.keys(True, True)) == list(expect.keys(True, True))
        for key in expect.keys(True, True):
            a, b = got[key], expect[key]
            assert a.dtype == b.dtype and a.shape == b.shape and torch.equal(a, b), key


def test_numpy_float32_cast_rounds_as_torch_does():
    """The observation casts with numpy: on awkward values (subnormal, overflow, ties, -0) it
    rounds exactly as torch's cast."""
    rng = np.random.default_rng(6)
    x = np.concatenate(
        [
            [1e-310, -1e-40, 3.4e38, 3.5e38, -np.inf, 1 + 2**-24, 1 + 3 * 2**-24, -0.0, np.pi],
            rng.normal(size=1000) * 10.0 ** rng.integers(-45, 39, 1000),
        ]
    )
    with np.errstate(over="ignore"):
        ours = torch.from_numpy(x.astype(np.float32))
    theirs = torch.as_tensor(x, dtype=torch.float32)
    assert ours.numpy().tobytes() == theirs.numpy().tobytes()


def test_an_episode_with_a_reset_is_reproducible():
    def run():
        env = make_env(mass=0.9, seed=7, sensor="realistic")
        out = [env.reset()]
        for k in range(6):
            td = TensorDict({"action": torch.as_tensor(action(k), dtype=torch.float32)}, [])
            out.append(env.step(td)["next"])
            if k == 2:
                out.append(env.reset())
        return out

    a, b = run(), run()
    for x, y in zip(a, b, strict=True):
        for key in x.keys(True, True):
            assert torch.equal(x[key], y[key]), key
