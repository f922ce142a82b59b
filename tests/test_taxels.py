"""Fingertip taxel arrays (``env.kwargs.taxels``): the physics they read, not just the plumbing.

Static holds of the 0.9 kg box: the arrays' total force and load centroid against MuJoCo's
contact sensor, no slip. A grip too weak for the dynamic Z-lift: the slip velocity against the
object's own motion in each fingertip's frame. Then the sensor model's slip noise, the keys and
specs, and the recipe option. The measurement code is ``benchmarks/slip_signal.py``'s, which
reports the same figures.
"""

from __future__ import annotations

import os
import sys

import mujoco
import numpy as np
import pytest
import torch

from envs.shadow_hand.env import make_env
from envs.shadow_hand.grasp_pose import PAD_NORMAL_LOCAL
from envs.shadow_hand.sensors import TactileSensorConfig, TactileSensorModel
from envs.shadow_hand.taxels import TaxelConfig

sys.path.insert(0, os.path.join(os.path.dirname(os.path.dirname(__file__)), "benchmarks"))
import slip_signal  # noqa: E402

SLIP = ("tactile", "slip_velocity")


@pytest.fixture(scope="module")
def hold():
    """A static hold at F* = 6 N (not one of the calibration forces)."""
    return slip_signal.static_hold(6.0)


def test_static_hold_taxel_force_and_position_match_the_contact_sensor(hold):
    assert hold["all_in_contact"] and hold["contact_agrees"]
    # the total force vector of each fingertip's 48 taxels, every sample of the last 0.5 s
    assert hold["force_rel_err"] < 0.05, hold["force_rel_err"]
    assert hold["position_err_mm"] < 1.0, hold["position_err_mm"]


def test_static_hold_taxel_images_spread_the_load_and_sum_to_it():
    env = make_env(mass=0.9, seed=0, taxels=True)
    env.reset_task()
    env.command(np.zeros(6), 8.0)
    obs = env.run_period()
    grid = env._task.taxels
    n = TaxelConfig().count
    assert obs["taxel_force"].shape == (env.window, env.n_fingers, n, 3)
    loaded = (obs["taxel_pressure"][-1] > 0).sum(-1)
    assert (loaded >= 4).all(), loaded  # patches of 2-4 mm radius over 3-3.6 mm taxels
    assert (obs["taxel_pressure"][-1].max(-1) < 1e6).all()  # < 1 MPa: a skin, not a point
    # the fingertip reading is the sum of its loaded taxels
    total = obs["taxel_force"].sum(-2)
    np.testing.assert_allclose(obs["taxel_total"], total, rtol=1e-12, atol=1e-12)
    assert grid.truncated == 0


def test_taxels_change_nothing_in_the_simulation():
    """The force loops close on the contact sensor either way: the same trajectory, bit for
    bit, and the default env's keys without the slip velocity."""
    plain, tax = make_env(mass=0.9, seed=3), make_env(mass=0.9, seed=3, taxels=True)
    a, b = plain.reset_task(), tax.reset_task()
    for env in (plain, tax):
        env.command(np.array([0.0, 0.0, 0.1, 0.0, 0.2, 0.0]), 7.0)
    for _ in range(3):
        a, b = plain.run_period(), tax.run_period()
    for key in ("tactile_force", "tactile_position", "object_position", "qpos"):
        assert a[key].tobytes() == b[key].tobytes(), key
    assert SLIP not in plain.observation_spec.keys(True, True)
    assert tax.observation_spec[SLIP].shape == (tax.window, tax.n_fingers, 3)
    assert "taxel_force" not in a


def test_slip_velocity_is_zero_in_a_static_hold(hold):
    assert hold["slip_mean_mm_s"] < 0.2, hold["slip_mean_mm_s"]
    assert hold["slip_max_mm_s"] < 1.0, hold["slip_max_mm_s"]


def test_slip_velocity_follows_the_object_sliding_in_the_hand():
    """dyn_zlift_900g at F* = 5 N, below its least holding force: the box slides down in the
    hand for seconds until it is lost. The taxel slip speed against the object's material point
    followed in the fingertip frame (differenced over +-1 sample, the taxel slip averaged over
    the same interval)."""
    out = slip_signal.dynamic_slip(5.0)
    assert out["lost_at_s"] is not None and out["lost_at_s"] > 2.0, out  # slid, then lost
    assert out["samples"] > 1000
    assert out["slip_speed_corr"] >= 0.9, out
    assert min(out["slip_component_corr"]) > 0.7, out  # the direction too, axis by axis
    mean = out["mean_speed_mm_s"]
    assert mean["taxels"] == pytest.approx(mean["reference"], rel=0.2), mean
    assert out["max_speed_mm_s"]["taxels"] > 10.0  # it did slide: bursts of cm/s


def test_env_emits_the_slip_velocity_in_world_frame_through_the_fingertip_frames():
    env = make_env(mass=0.9, seed=0, taxels=True, duration=1.0)
    td = env.reset()
    assert td[SLIP].shape == (env.window, env.n_fingers, 3) and td[SLIP].dtype == torch.float32
    obs = env.run_period()
    out = env._observation(obs)
    world = np.einsum("wfij,wfj->wfi", obs["pad_rotation"], obs["tactile_slip"])
    np.testing.assert_allclose(out[SLIP].numpy(), world, rtol=1e-5, atol=1e-9)
    # the tactile keys are the arrays' (ideal sensor model): force, contact point, contact
    force = np.einsum("wfij,wfj->wfi", obs["pad_rotation"], obs["taxel_total"])
    np.testing.assert_allclose(out["tactile", "force"].numpy(), force, rtol=1e-5, atol=1e-6)
    assert torch.equal(out["tactile", "contact"], torch.as_tensor(obs["taxel_contact"]))


def test_slip_noise_bias_and_resolution():
    rng = np.random.default_rng(0)
    w, f = 4000, 3
    window = {
        "pad_rotation": np.broadcast_to(np.eye(3), (w, f, 3, 3)).copy(),
        "pad_position": np.zeros((w, f, 3)),
        "taxel_total": np.broadcast_to([0.0, 0.0, 2.0], (w, f, 3)).copy(),
        "taxel_location": np.zeros((w, f, 3)),
        "taxel_normal": np.broadcast_to([0.0, 0.0, 1.0], (w, f, 3)).copy(),
        "taxel_contact": np.ones((w, f), dtype=bool),
        "tactile_slip": np.broadcast_to([0.004, -0.002, 0.0], (w, f, 3)).copy(),
    }
    window["taxel_contact"][:, 2] = False  # the third fingertip touches nothing
    cfg = TactileSensorConfig(slip_noise=0.002, slip_bias=0.003, slip_resolution=0.0001)
    model = TactileSensorModel(cfg, np.zeros((f, 3)), taxels=True)
    model.reset(rng)
    _, _, contact = model.measure(window, rng)
    slip = model.read_slip(window, contact, rng)
    err = slip[:, :2] - window["tactile_slip"][:, :2]
    assert err[..., :2].std(0).mean() == pytest.approx(0.002, rel=0.1)  # white noise
    assert np.abs(err[..., :2].mean(0)).max() > 0.001  # a per-episode bias of std 3 mm/s
    np.testing.assert_allclose(slip / 1e-4, np.round(slip / 1e-4), atol=1e-6)  # quantised
    assert (err[..., 2] == 0).all()  # in the pad's tangent plane: nothing along its normal
    assert (slip[:, 2] == 0).all()  # no contact, no slip
    # a tilted pad: the noise and the bias stay in its own tangent plane (up to quantisation)
    tilt = np.array([0.6, 0.0, 0.8])
    window["taxel_normal"] = np.broadcast_to(tilt, (w, f, 3)).copy()
    window["tactile_slip"] = np.broadcast_to([0.004, -0.002, -0.003], (w, f, 3)).copy()
    measured = model.measure_slip(window, contact, rng)
    along = (measured[:, :2] - window["tactile_slip"][:, :2]) @ tilt
    assert np.abs(along).max() <= 1e-4 * np.sqrt(3) / 2 + 1e-12
    tangential = measured[:, :2] - window["tactile_slip"][:, :2] - along[..., None] * tilt
    assert tangential.std(0).mean() == pytest.approx(0.002 * np.sqrt(2 / 3), rel=0.1)
    ideal = TactileSensorModel(TactileSensorConfig(), np.zeros((f, 3)), taxels=True)
    exact = ideal.read_slip(window, window["taxel_contact"], rng)
    assert np.array_equal(exact[:, :2], window["tactile_slip"][:, :2])
    real = TactileSensorConfig.realistic()
    assert real.slip_noise > 0 and real.slip_bias > 0 and real.slip_resolution > 0
    assert TactileSensorConfig().ideal_slip and not real.ideal_slip
    with pytest.raises(ValueError, match="sensor.slip_noise"):
        TactileSensorConfig(slip_noise=-1.0)
    with pytest.raises(ValueError, match="no taxels.*taxels=True"):
        TactileSensorModel(cfg, np.zeros((f, 3))).measure_slip(window, contact, rng)


def test_slip_only_noise_leaves_force_and_location_bit_for_bit_ideal():
    """TactileSensorConfig.ideal covers the slip fields too: a config that sets only those
    must measure force and location exactly as the ideal sensor does (-0.0 included), and the
    env still reads as ideal for force."""
    w, f = 5, 3
    rng = np.random.default_rng(1)
    window = {
        "pad_rotation": np.broadcast_to(np.eye(3), (w, f, 3, 3)).copy(),
        "taxel_total": np.full((w, f, 3), -0.0),
        "taxel_location": np.full((w, f, 3), -0.0),
        "taxel_contact": np.ones((w, f), dtype=bool),
    }
    window["taxel_total"][..., 2] = 2.0
    slip_only = TactileSensorConfig(slip_noise=0.002, slip_bias=0.0005)
    assert not slip_only.ideal and slip_only.ideal_force and not slip_only.ideal_slip
    centre = np.zeros((f, 3))
    ideal = TactileSensorModel(TactileSensorConfig(), centre, taxels=True).measure(window, rng)
    noisy = TactileSensorModel(slip_only, centre, taxels=True)
    noisy.reset(rng)
    got = noisy.measure(window, rng)
    for a, b in zip(got, ideal, strict=True):
        assert a.tobytes() == b.tobytes()
    env = make_env(mass=0.9, seed=0, taxels=True, sensor={"slip_noise": 0.002})
    assert "sensor=ideal force and location (slip_noise=0.002)" in repr(env)
    assert "sensor=ideal)" in repr(make_env(mass=0.9, seed=0))


def test_the_env_takes_a_dict_of_taxel_fields_directly():
    from envs.shadow_hand.env import ShadowHandGraspEnv

    env = ShadowHandGraspEnv(mass=0.9, seed=0, taxels={"pitch": 0.0028})
    assert env.taxel_cfg == TaxelConfig(pitch=0.0028) and env.has_taxels
    assert env._task.taxels.pitch[1] == 0.0028


def test_taxel_config_errors_name_the_field_and_the_fix():
    bad_fields = [
        ({"gain": True}, "taxels.gain must be a number"),
        ({"threshold": "0.1"}, "taxels.threshold must be a number"),
        ({"pitch": None}, "taxels.pitch must be a number"),
        ({"rows": 8.0}, "taxels.rows must be an integer"),
        ({"threshold": -1.0}, r"taxels.threshold must be in \[0, inf\]"),
    ]
    for bad, match in bad_fields:
        with pytest.raises(ValueError, match=match):
            TaxelConfig(**bad)
    assert TaxelConfig(rows=np.int64(6)).count == 36  # numpy integers are integers
    off = r"taxels.rows x taxels.thumb_pitch: .*run off the th fingertip.*fewer taxels.rows"
    with pytest.raises(ValueError, match=off + " or a smaller taxels.thumb_pitch"):
        make_env(mass=0.9, taxels={"rows": 32})
    with pytest.raises(ValueError, match=r"taxels.rows x taxels.pitch: .*run off the ff"):
        make_env(mass=0.9, taxels={"rows": 14, "pitch": 0.0028, "thumb_pitch": 0.001})
    wrap = r"taxels.cols x taxels.thumb_pitch: 20 columns .*wrap past the th fingertip's"
    with pytest.raises(ValueError, match=wrap + " circumference"):
        make_env(mass=0.9, taxels={"cols": 20})


def test_more_contacts_than_the_buffer_warns_once_naming_the_constant():
    import types
    import warnings

    from envs.shadow_hand import taxels as taxels_module

    env = make_env(mass=0.9, seed=0, taxels=True)
    grid = env._task.taxels
    n, nbody = taxels_module._MAX_CONTACTS + 6, env.physics.model.nbody
    contact = types.SimpleNamespace(
        geom=np.zeros((n, 2), int), pos=np.zeros((n, 3)), frame=np.zeros((n, 9)),
        efc_address=np.full(n, -1), dim=np.full(n, 3),
    )  # fmt: skip
    data = types.SimpleNamespace(
        cvel=np.zeros((nbody, 6)), subtree_com=np.zeros((nbody, 3)), ncon=n, contact=contact,
        nefc=0, efc_force=np.zeros(0),
    )  # fmt: skip
    with pytest.warns(RuntimeWarning, match=r"taxels._MAX_CONTACTS = 24"):
        grid.record(data, 0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        grid.record(data, 1)  # once
    assert grid.truncated == 2 and grid._ncon[0] == taxels_module._MAX_CONTACTS


def _synthetic_contact_totals(grid, model, index, finger, load, axis, points=13):
    """One contact of normal load ``load`` (N) on fingertip ``finger``'s pad, moved across a
    taxel pitch from the grid's centre along the finger (``axis`` 0) or around it (1): the
    arrays' total normal force per N at each position."""
    from envs.shadow_hand.taxels import PAD_CENTRE_S, _capsule_point

    fi = index.fingers[finger]
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, model.geom_quat[fi.geom])
    rot, pos = rot.reshape(3, 3), model.geom_pos[fi.geom]  # fingertip body <- capsule
    r, length = model.geom_size[fi.geom][0], 2 * model.geom_size[fi.geom][1]
    pitch = grid.pitch[finger]
    normal = rot.T @ PAD_NORMAL_LOCAL[fi.name]
    s0, phi0 = PAD_CENTRE_S[fi.name], np.arctan2(normal[1], normal[0])
    obj = int(np.flatnonzero(model.geom_bodyid == index.object_body)[0])
    w, f = grid.window, grid.n_fingers
    pad_x, pad_r = np.zeros((w, f, 3)), np.broadcast_to(np.eye(3), (w, f, 3, 3)).copy()
    totals = []
    for d in np.linspace(0.0, pitch, points):
        s, phi = s0 + (d if axis == 0 else 0.0), phi0 + (d / r if axis == 1 else 0.0)
        point, nrm, _ = _capsule_point(s, phi, r, length)
        n_body = rot @ nrm
        t1 = np.cross(n_body, [1.0, 0.0, 0.0])
        t1 /= np.linalg.norm(t1)
        grid._ncon[:] = 0
        grid._ncon[0] = 1
        grid._geom[0, 0] = (fi.geom, obj)  # the fingertip is geom1: the normal points out of it
        grid._pos[0, 0] = rot @ point + pos
        grid._frame[0, 0] = np.concatenate([n_body, t1, np.cross(n_body, t1)])
        grid._efc[0, 0] = (load, 0.0, 0.0)
        grid._active[0, 0] = True
        out = grid.read(pad_x, pad_r)
        totals.append(np.linalg.norm(out["taxel_total"][0, finger]) / load)
    return np.array(totals)


@pytest.mark.parametrize("load", [0.5, 1.5])
def test_a_light_contacts_total_does_not_depend_on_where_it_falls_on_the_grid(load):
    """Below ~0.64 N the patch has its 1.5 mm floor radius, at 1.5 N (F* = 2 N on a finger)
    2 mm: a handful of integration points. Each contact's patch is normalised on its own
    lattice, so the arrays' total is the load (times the gain) wherever it lies on the pad."""
    env = make_env(mass=0.9, seed=0, taxels=True)
    grid, model, index = env._task.taxels, env.physics.model.ptr, env.physics.index
    for finger in range(grid.n_fingers):
        for axis in (0, 1):
            totals = _synthetic_contact_totals(grid, model, index, finger, load, axis)
            assert np.abs(totals / grid.cfg.gain - 1.0).max() < 0.02, (finger, axis, totals)


def test_realistic_taxel_env_is_seeded_and_noisy():
    def run(seed):
        env = make_env(mass=0.9, seed=seed, taxels=True, sensor="realistic", duration=0.5)
        return env.rollout(3, lambda td: td.set("action", torch.tensor([0.0] * 6 + [8.0])))

    a, b, c = run(1), run(1), run(2)
    assert torch.equal(a["next", *SLIP], b["next", *SLIP])
    assert not torch.equal(a["next", *SLIP], c["next", *SLIP])


def test_taxel_option_from_the_recipes_and_its_errors():
    from torchrl_energy.config import load_config
    from torchrl_energy.errors import ConfigError
    from torchrl_energy.loop import make_base_env

    cfg = load_config(["env=sim_taxels", "task.duration=1.0", "task.control_period=0.1"])
    assert cfg.env.kwargs["taxels"] is True
    env = make_base_env(cfg, seed=0)
    assert env.has_taxels and SLIP in env.observation_spec.keys(True, True)
    cfg = load_config(["env=sim", "+env.kwargs.taxels={pitch: 0.0028}"])
    assert make_base_env(cfg, seed=0).taxel_cfg.pitch == 0.0028
    for bad, match in (("maybe", "env.kwargs.taxels must be true, false or a map"),
                       ("{rows: 0}", "taxels.rows"),
                       ("{spacing: 1}", "unknown fields")):  # fmt: skip
        cfg = load_config(["env=sim", f"+env.kwargs.taxels={bad}"])
        with pytest.raises(ConfigError, match="env.kwargs") as info:
            make_base_env(cfg, seed=0)
        assert match in str(info.value) and "\n" not in str(info.value)


@pytest.mark.skipif(
    not mujoco.__version__.startswith("4.1"),
    reason="measures MuJoCo 4.1's built-in tactile sensor (the taxels docstring's numbers)",
)
def test_the_builtin_tactile_sensor_is_what_the_taxels_docstring_says():
    """Why the arrays are built from contacts (``envs/shadow_hand/taxels.py``): MuJoCo's own
    ``tactile`` sensor on flat plates at the pads reads the plates' tilt, not the load, and its
    tangential channels are unsigned and miss one slip axis."""
    out = slip_signal.builtin_tactile()
    hold = out["static_hold"]["8"]
    assert hold["taxels_with_depth"][2] == 0  # the middle finger holds 6.8 N and reads nothing
    assert hold["taxels_with_depth"][1] <= 2 and hold["depth_max_um"][1] > 500  # tilt, not load
    force = np.array(out["static_hold"]["14"]["contact_force_N"]) / hold["contact_force_N"]
    depth = np.array(out["static_hold"]["14"]["depth_sum_um"][:2]) / hold["depth_sum_um"][:2]
    assert (np.abs(depth - force[:2]) > 0.2).all()  # summed depth does not follow the force
    sliding = out["sliding"]
    v, channels = np.array(sliding["box_velocity_mm_s"]), np.array(sliding["channels_mm_s"])
    assert v[0] > 15 and np.allclose(channels, np.abs(v[1:]), atol=0.5)  # x slip: not read
