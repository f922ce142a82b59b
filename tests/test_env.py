"""The TorchRL Shadow Hand env: specs, tactile physics, determinism, batching, collectors."""

from __future__ import annotations

import functools
import os

import mujoco
import numpy as np
import pytest
import torch
from tensordict.nn import TensorDictModule
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs import SerialEnv
from torchrl.envs.utils import check_env_specs

from envs.shadow_hand.env import ShadowHandGraspEnv, make_env
from envs.shadow_hand.sensors import TactileSensorConfig, TactileSensorModel
from torchrl_energy.parallel import SleepingParallelEnv

G = 9.81


class ConstantForce(torch.nn.Module):
    """Policy: no motion, constant F*."""

    def __init__(self, force: float):
        super().__init__()
        self.force = force

    def forward(self, time: torch.Tensor) -> torch.Tensor:
        action = torch.zeros(*time.shape[:-1], 7, dtype=time.dtype)
        action[..., 6] = self.force
        return action


def constant_force(force: float) -> TensorDictModule:
    return TensorDictModule(ConstantForce(force), [("tactile", "time")], ["action"])


def mujoco_contact_points(env: ShadowHandGraspEnv) -> np.ndarray:
    """Force-weighted contact point per grasping fingertip, from a loop over ``d.contact``."""
    m, d = env.physics.model.ptr, env.physics.data.ptr
    obj = env.physics.index.object_geom
    out = np.full((env.n_fingers, 3), np.nan)
    f6 = np.zeros(6)
    for i, fi in enumerate(env.physics.index.fingers):
        pts, weights = [], []
        for c in range(d.ncon):
            con = d.contact[c]
            if {con.geom1, con.geom2} == {fi.geom, obj}:
                mujoco.mj_contactForce(m, d, c, f6)
                pts.append(con.pos.copy())
                weights.append(abs(f6[0]))
        if pts:
            out[i] = np.average(pts, axis=0, weights=weights)
    return out


def test_check_env_specs_single_env():
    check_env_specs(make_env(mass=0.5, duration=1.0, seed=0))


def test_check_env_specs_and_partial_reset_in_a_parallel_env_of_two_masses():
    penv = SleepingParallelEnv(
        2,
        [
            functools.partial(make_env, mass=0.1, duration=1.0, seed=0),
            functools.partial(make_env, mass=0.9, duration=1.0, seed=1),
        ],
    )
    try:
        check_env_specs(penv)
        if hasattr(os, "SCHED_BATCH"):  # workers give up wake-up preemption (parallel.py)
            assert [os.sched_getscheduler(w.pid) for w in penv._workers] == [os.SCHED_BATCH] * 2
        td = penv.reset()
        assert td["privileged", "mass"].squeeze(-1).tolist() == pytest.approx([0.1, 0.9])
        rollout = penv.rollout(4, constant_force(6.0))
        assert rollout.batch_size == torch.Size([2, 4])
        # reset only the first env: its clock restarts, the second keeps running
        td = rollout[:, -1]["next"].clone()
        td.set("_reset", torch.tensor([[True], [False]]))
        out = penv.reset(td)
        assert out["tactile", "time"][:, -1].tolist() == pytest.approx([0.0, 0.4])
    finally:
        penv.close()


def test_same_seed_is_bit_identical_and_different_seeds_differ():
    noisy = TactileSensorConfig(force_noise=0.05, force_bias=0.02, location_noise=0.0005)

    def run(seed):
        env = make_env(mass=0.5, duration=1.0, sensor=noisy, seed=seed)
        return env.rollout(8, constant_force(5.0))

    a, b, c = run(3), run(3), run(4)
    for key in a.keys(True, True):
        assert torch.equal(a[key], b[key]), key
    assert not torch.equal(a["tactile", "force"], c["tactile", "force"])
    assert not torch.equal(a["privileged", "object_position"], c["privileged", "object_position"])


@pytest.mark.parametrize("mass", [0.1, 0.5, 0.9])
def test_static_hold_tactile_forces_balance_weight_and_points_match_mujoco(mass):
    env = make_env(mass=mass, duration=1.0, seed=0)
    rollout = env.rollout(10, constant_force(6.0))
    last = rollout[-1]["next"]
    force = last["tactile", "force"].double()  # [W, F, 3], ON the object
    assert last["tactile", "contact"].all()
    total = force.sum(-2).mean(0)  # over fingers, then over the window
    # at rest the fingertips carry the weight: sum of forces on the object = +m g (up)
    assert total[2].item() == pytest.approx(mass * G, rel=0.05)
    assert total[:2].norm().item() < 0.05 * mass * G
    # contact points from fingertip kinematics + pad location vs MuJoCo's contacts
    truth = mujoco_contact_points(env)
    points = last["tactile", "position"][-1].double().numpy()
    assert np.linalg.norm(points - truth, axis=-1).max() < 0.005
    assert not np.isnan(truth).any()


def test_tactile_points_with_noise_stay_near_the_true_contacts():
    sensor = TactileSensorConfig(location_noise=0.001, location_resolution=0.0005)
    env = make_env(mass=0.5, duration=1.0, sensor=sensor, seed=0)
    rollout = env.rollout(5, constant_force(6.0))
    err = rollout["next", "tactile", "position"] - rollout["next", "privileged", "contact_position"]
    err = err.norm(dim=-1)
    assert 0.0005 < err.mean().item() < 0.003
    assert err.max().item() < 0.005


def test_sensor_model_noise_bias_quantisation_and_threshold():
    rng = np.random.default_rng(0)
    w, f = 2000, 3
    rot = np.broadcast_to(np.eye(3), (w, f, 3, 3)).copy()
    window = {
        "tactile_force": np.broadcast_to([0.0, 0.0, 2.0], (w, f, 3)).copy(),
        "tactile_location": np.zeros((w, f, 3)),
        "tactile_contact": np.ones((w, f), dtype=bool),
        "pad_position": np.zeros((w, f, 3)),
        "pad_rotation": rot,
    }
    window["tactile_force"][:, 2] = 0.01  # the third fingertip barely touches
    cfg = TactileSensorConfig(
        force_noise=0.1, force_bias=0.3, force_resolution=0.01, contact_threshold=0.2
    )
    model = TactileSensorModel(cfg, np.zeros((f, 3)))
    model.reset(rng)
    force, _, contact = model.read(window, rng)
    err = force[:, :2] - window["tactile_force"][:, :2]
    # white noise std, a constant bias per fingertip and axis, values on the quantisation grid
    assert err.std(0).mean() == pytest.approx(0.1, rel=0.1)
    assert np.abs(err.mean(0)).max() > 0.05  # bias draws of std 0.3 (2 x 3 of them)
    np.testing.assert_allclose(force / 0.01, np.round(force / 0.01), atol=1e-6)
    assert contact[:, :2].mean() > 0.99
    assert contact[:, 2].mean() < 0.5 or np.abs(model._bias[2]).max() > 0.1
    with pytest.raises(ValueError, match="sensor.force_noise"):
        TactileSensorConfig(force_noise=-1.0)


def test_zero_force_terminates_and_freezes_grasp_duration():
    env = make_env(mass=0.9, seed=0)
    rollout = env.rollout(250, constant_force(0.0), break_when_any_done=True)
    nxt = rollout["next"]
    assert nxt["terminated"][-1].item() and not nxt["truncated"][-1].item()
    duration = nxt["privileged", "grasp_duration"][-1].item()
    assert duration < 5.0
    assert rollout.shape[0] * 0.1 == pytest.approx(duration + 0.1)


def test_high_force_truncates_at_the_duration():
    env = make_env(mass=0.5, duration=2.0, seed=0)
    rollout = env.rollout(100, constant_force(6.0), break_when_any_done=True)
    nxt = rollout["next"]
    assert rollout.shape[0] == 20
    assert nxt["truncated"][-1].item() and not nxt["terminated"].any().item()
    assert nxt["privileged", "grasp_duration"][-1].item() == pytest.approx(2.0)
    assert nxt["privileged", "slip"].max().item() < 2.0


def test_action_nan_is_rejected_and_out_of_bounds_is_clipped():
    env = make_env(mass=0.5, duration=1.0, seed=0)
    td = env.reset()
    td["action"] = torch.tensor([0, 0, 0, 0, 0, 0, float("nan")])
    with pytest.raises(ValueError, match="action"):
        env.step(td)
    # a command far out of bounds is the command at its bounds: the same physics, bit for bit
    high = env.action_spec.space.high
    sign = torch.tensor([1.0, -1.0, 1.0, 1.0, -1.0, 1.0, 1.0])
    far = sign * torch.tensor([9.0, 9.0, 9.0, 99.0, 99.0, 99.0, 1e6])
    at_bound = sign * high
    below = at_bound.clone()
    below[6] -= 5.0  # an in-bounds force gives other forces: the comparison can tell
    outs = []
    for action in (far, at_bound, below):
        env.set_seed(3)
        td = env.reset()
        td["action"] = action.to(high.dtype)
        outs.append(env.step(td)["next"])
    for key in (("tactile", "force"), ("tactile", "position"), ("proprio", "qpos")):
        assert torch.equal(outs[0][key], outs[1][key]), key
    assert not torch.equal(outs[1]["tactile", "force"], outs[2]["tactile", "force"])


def test_collector_one_trajectory_per_batch_into_a_replay_buffer():
    env = make_env(mass=0.5, duration=1.0, seed=0)
    collector = Collector(
        env,
        constant_force(6.0),
        frames_per_batch=10,
        total_frames=-1,
        trajs_per_batch=1,
        traj_format="cat",
    )
    rb = TensorDictReplayBuffer(storage=LazyTensorStorage(100))
    try:
        for i, batch in enumerate(collector):
            assert batch.batch_size == torch.Size([10])  # one whole 1 s episode
            assert batch["next", "truncated"][-1].item()
            assert batch["next", "done"].sum().item() == 1
            rb.extend(batch)
            if i == 1:
                break
    finally:
        collector.shutdown()
    assert len(rb) == 20
    sample = rb.sample(4)
    assert sample["tactile", "force"].shape == torch.Size([4, 10, 3, 3])


def test_serial_env_of_two_matches_single_envs():
    single = make_env(mass=0.1, duration=1.0, seed=5).rollout(3, constant_force(4.0))
    serial = SerialEnv(
        2,
        [
            functools.partial(make_env, mass=0.1, duration=1.0, seed=5),
            functools.partial(make_env, mass=0.9, duration=1.0, seed=6),
        ],
    )
    try:
        both = serial.rollout(3, constant_force(4.0))
    finally:
        serial.close()
    assert torch.equal(both[0]["next", "tactile", "force"], single["next", "tactile", "force"])


@pytest.mark.parametrize("shape, boxes", [("box", 1), ("prism", 1), ("hammer", 2)])
def test_object_boxes_enclose_the_object_geoms(shape, boxes):
    """The shape the rerun recording draws: a box geom exactly, others by their bounding box."""
    env = make_env(mass=0.3, shape=shape, duration=1.0, seed=0)
    b = env.object_boxes()
    assert b["centers"].shape == b["half_sizes"].shape == (boxes, 3)
    assert b["quaternions"].shape == (boxes, 4)
    if shape == "box":
        np.testing.assert_allclose(2 * b["half_sizes"][0], env.scene.size, atol=1e-12)
        np.testing.assert_allclose(b["centers"][0], 0.0, atol=1e-12)
    # no box is larger than its geom: its half-diagonal lies within the geom's bounding sphere
    # (equal for a box geom, whose bounding box is itself)
    model = env.physics.model
    for g, half in zip(np.flatnonzero(model.geom_bodyid == env.physics.index.object_body),
                       b["half_sizes"], strict=True):  # fmt: skip
        rbound = model.geom_rbound[g]
        assert np.linalg.norm(half) <= rbound + 1e-9  # the box fits in the geom's bounding sphere
