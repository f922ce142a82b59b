"""The Shadow Hand grasp scene: acquisition, holding, dropping, force tracking, base motion."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from envs.shadow_hand.scene import SceneConfig, asset_dir, build_scene_xml
from envs.shadow_hand.task import TaskConfig, make_environment
from envs.shadow_hand.trials import run_fixed_force_trial
from torchrl_energy.motion import NominalMotion

MASSES = (0.1, 0.5, 0.9)


def test_scene_loads_the_installed_assets_and_copies_none():
    xml = build_scene_xml(SceneConfig())
    assert asset_dir() in xml  # meshes are referenced from the installed package
    env = make_environment(seed=0)
    assert env.physics.model.nu == 20 - 2 + 6  # hand servos without the wrist, plus the base


@pytest.mark.parametrize("mass", MASSES)
def test_grasp_acquisition_succeeds_for_every_mass(mass):
    env = make_environment(SceneConfig(mass=mass), seed=0)
    ts = env.reset()
    contact, force, _ = env.physics.tip_contacts()
    assert contact.all(), "thumb and both fingers touch the object"
    assert ts.observation["slip"][0] == 0.0
    # the grasp holds the object: a second still, at the acquisition force
    action = np.zeros(7)
    action[6] = env.task.cfg.acquisition_force
    for _ in range(10):
        ts = env.step(action)
    assert not ts.observation["lost"][0]
    assert ts.observation["slip"][0] < 2.0
    # the object is supported by the fingertips alone: their forces balance its weight
    total = env.physics.tip_contacts()[1].sum(0)
    np.testing.assert_allclose(total, [0.0, 0.0, mass * 9.81], atol=0.05 * mass * 9.81)


def test_acquisition_is_deterministic():
    # without reset jitter every episode starts from the same state, whatever the seed
    a = make_environment(task=TaskConfig(reset_jitter=0.0), seed=1)
    b = make_environment(task=TaskConfig(reset_jitter=0.0), seed=2)
    a.reset()
    b.reset()
    np.testing.assert_array_equal(a.physics.data.qpos, b.physics.data.qpos)
    # with it, the seed decides the start
    c, d, e = (make_environment(seed=s) for s in (7, 7, 8))
    for env in (c, d, e):
        env.reset()
    np.testing.assert_array_equal(c.physics.data.qpos, d.physics.data.qpos)
    assert not np.array_equal(c.physics.data.qpos, e.physics.data.qpos)


@pytest.mark.parametrize("grasp_force", [3.0, 5.0, 9.0])
def test_realized_squeeze_tracks_the_commanded_grasp_force(grasp_force):
    env = make_environment(SceneConfig(mass=0.5), TaskConfig(duration=3.0), seed=0)
    result = run_fixed_force_trial(env, None, grasp_force)
    assert result.held
    # mean over fingertips and over the trial of the realized normal force (a static hold)
    # measured: within 1.1% at 3-10 N (docs/RESULTS.md); 2% leaves room for solver round-off
    assert abs(result.mean_normal.mean() - grasp_force) <= 0.02 * grasp_force


def test_high_force_holds_for_25_s_with_little_slip():
    env = make_environment(SceneConfig(mass=0.9), seed=0)
    result = run_fixed_force_trial(env, NominalMotion("z_lift"), 9.0)
    assert result.held and result.grasp_duration == pytest.approx(25.0)
    assert result.max_slip < 3.0


def test_zero_force_drops_the_heavy_object():
    env = make_environment(SceneConfig(mass=0.9), seed=0)
    result = run_fixed_force_trial(env, NominalMotion("z_lift"), 0.0)
    assert not result.held
    assert result.grasp_duration < 5.0


@pytest.mark.parametrize("kind", ["z_lift", "xz_circle", "y_rotate"])
def test_base_moves_the_grasp_centroid_along_the_nominal_motion(kind):
    env = make_environment(SceneConfig(mass=0.1), seed=0)
    env.reset()
    motion = NominalMotion(kind)
    action = np.zeros(7)
    action[6] = 6.0
    errors = []
    start = env.physics.object_position()
    for k in range(1, 31):
        t = torch.tensor([k * 0.1], dtype=torch.float64)
        action[:6] = motion.command(t)[0].numpy()
        env.step(action)
        # the grasp is fixed in the hand: the object follows the centroid
        expected = motion.state(t).position[0].numpy()
        errors.append(np.linalg.norm(env.physics.object_position() - start - expected))
    peak = float(motion.state(torch.linspace(0, 3, 300)).position.norm(dim=-1).max())
    assert peak > 0.02
    # first-order hold over the 0.1 s period: the centroid lags the plan by at most ~v T / 2
    assert max(errors) < 0.25 * peak


def test_bad_scene_parameters_name_the_field():
    with pytest.raises(ValueError, match="scene.mass"):
        SceneConfig(mass=-0.5)
    with pytest.raises(ValueError, match="task.sensor_rate"):
        TaskConfig(sensor_rate=15.0)


@pytest.mark.parametrize(
    "shape, mass, friction",
    [("box", 0.9, 1.0), ("prism", 0.32, 1.0), ("hammer", 0.35, 1.0), ("box", 0.9, 0.5)],
)
def test_every_object_is_acquired_and_held_by_a_fixed_8_n_grip_through_a_z_lift(
    shape, mass, friction
):
    env = make_environment(
        SceneConfig(shape=shape, mass=mass, friction=friction), TaskConfig(duration=3.0), seed=0
    )
    env.reset()
    contact = env.physics.tip_contacts()[0]
    assert contact.all(), "thumb and both fingers touch the object after acquisition"
    # a second still at 8 N: the fingertips alone carry the weight
    action = np.zeros(7)
    action[6] = 8.0
    for _ in range(10):
        ts = env.step(action)
    assert not ts.observation["lost"][0]
    total = env.physics.tip_contacts()[1].sum(0)
    np.testing.assert_allclose(total, [0.0, 0.0, mass * 9.81], atol=0.05 * mass * 9.81)
    result = run_fixed_force_trial(env, NominalMotion("z_lift"), 8.0)
    assert result.held and result.grasp_duration == pytest.approx(3.0)
    assert result.max_slip < 3.0
