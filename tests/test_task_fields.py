"""Tasks and objects as data: task.motion.* and task.object.* fields, the objects they build, the
mixed motion, run names and eval overrides."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
import torch
from omegaconf import OmegaConf

from envs.shadow_hand.scene import (
    DEFAULT_SIZE,
    SceneConfig,
    asset_dir,
    build_scene_xml,
    object_inertial,
)
from torchrl_energy.config import ConfigError, load_config, load_eval_config
from torchrl_energy.loop import make_base_env
from torchrl_energy.motion import MOTIONS, MotionSegment, NominalMotion


# --- validation ---
@pytest.mark.parametrize(
    "overrides, field",
    [
        (["task.motion.kind=spin"], "task.motion.kind"),
        (["task.motion.period=0"], "task.motion.period"),
        (["task.motion.period=-0.5"], "task.motion.period"),
        (["task.motion.amplitude=-0.01"], "task.motion.amplitude"),
        (["task.motion.amplitude=0.5"], "task.motion.amplitude"),  # 50 cm: metres, not cm
        (["task=yrotate_900g", "task.motion.amplitude=25"], "task.motion.amplitude"),  # degrees
        (["task.motion.ramp=-1"], "task.motion.ramp"),
        (["task.motion.schedule=[{kind:z_lift}]"], "task.motion.schedule"),  # not mixed
        (["task.motion.kind=mixed", "task.motion.period=0.5"], "task.motion.period"),
        (["task.motion.kind=mixed", "task.motion.ramp=0"], "task.motion.ramp"),
        (["task.motion.kind=mixed", "task.motion.speed_range=[2,1]"], "task.motion.speed_range"),
        (["task.motion.kind=mixed", "task.motion.segment=0"], "task.motion.segment"),
        (["task.motion.kind=mixed", "task.motion.schedule=[{kind:spin}]"],
         r"task.motion.schedule\[0\].kind"),
        (["task.motion.kind=mixed", "task.motion.schedule=[{kind:z_lift,cycles:0}]"],
         r"task.motion.schedule\[0\].cycles"),
        (["task.motion.kind=mixed", "task.motion.schedule=[{kind:z_lift,period:0.3,cycles:1}]"],
         r"task.motion.schedule\[0\].cycles"),  # shorter than the ramps
        (["task.object.shape=sphere"], "task.object.shape"),
        (["task.object.mass=0"], "task.object.mass"),
        (["task.object.friction=0"], "task.object.friction"),
        (["task.object.friction=-1"], "task.object.friction"),
        (["task.object.size=[0.04,0.07]"], "task.object.size"),  # a box takes 3
        (["task.object.shape=prism", "task.object.size=[0.04,0.07,0.03]"], "task.object.size"),
        (["task.object.size=[0.04,0.07,-0.02]"], "task.object.size"),
        (["task.object.com_offset=[0,0]"], "task.object.com_offset"),
        (["task.object.com_offset=[0,0,1]"], "task.object.com_offset"),
        (["task.mass=0.5"], "task.mass"),  # an earlier version's field: says where it went
        (["task.motion=z_lift"], "task.motion"),
    ],
)  # fmt: skip
def test_bad_task_fields_fail_at_start_naming_the_field(overrides, field):
    escaped = field.replace(".", r"\.")
    with pytest.raises(ConfigError, match=f"config field '{escaped}"):
        load_config(overrides)


def test_errors_say_the_fix():
    with pytest.raises(ConfigError, match=r"task\.object\.mass=0\.5"):
        load_config(["task.mass=0.5"])
    with pytest.raises(ConfigError, match="radians, not degrees"):
        load_config(["task=yrotate_900g", "task.motion.amplitude=25"])
    with pytest.raises(ConfigError, match=r"\[bottom width x, length y, height z, top width x\]"):
        load_config(["task.object.shape=prism", "task.object.size=[0.04,0.07,0.03]"])


def test_fields_reach_the_env_and_the_motion():
    cfg = load_config(["task=xzcircle_500g", "task.motion.period=0.385",
                       "task.object.friction=0.5", "task.object.shape=prism"])  # fmt: skip
    env = make_base_env(cfg, seed=0)
    assert env.motion.kind == "xz_circle" and env.motion.period == pytest.approx(0.385)
    assert env.scene.shape == "prism" and env.scene.size == DEFAULT_SIZE["prism"]
    m = env.physics.model.ptr
    b = env.physics.index.object_body
    assert m.body_mass[b] == pytest.approx(0.5)
    for g in [env.physics.index.object_geom] + [fi.geom for fi in env.physics.index.fingers]:
        assert m.geom_friction[g][0] == pytest.approx(0.5)  # object AND fingertips (NOTES.md)


# --- the default condition is unchanged ---
# the cuboid of the release before task.object existed (0.9 kg, 4 x 7 x 2.5 cm, mu 1)
OLD_BOX = {
    "mass": 0.9,
    "inertia": [0.00041437500000000003, 0.00016687500000000003, 0.0004875000000000001],
    "half_size": [0.02, 0.035, 0.0125],
    "friction": [1.0, 0.005, 0.0001],
    "solref": [0.004, 2.0],
    "solimp": [0.95, 0.99, 0.001, 0.5, 2.0],
}


def test_default_recipe_builds_the_old_scene():
    env = make_base_env(load_config([]), seed=0)
    m, idx = env.physics.model.ptr, env.physics.index
    b, g = idx.object_body, idx.object_geom
    assert m.body_mass[b] == OLD_BOX["mass"]
    assert m.body_inertia[b].tolist() == OLD_BOX["inertia"]  # bit for bit
    assert m.body_ipos[b].tolist() == [0.0, 0.0, 0.0]
    assert m.geom_size[g].tolist() == OLD_BOX["half_size"]
    assert m.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX
    for geom in [g] + [fi.geom for fi in idx.fingers]:
        assert m.geom_friction[geom].tolist() == OLD_BOX["friction"]
        assert m.geom_solref[geom].tolist() == OLD_BOX["solref"]
        assert m.geom_solimp[geom].tolist() == OLD_BOX["solimp"]
    assert [m.body_geomnum[b], m.nbody, m.ngeom] == [1, 29, 46]  # one geom, nothing added
    # the motion is the one NominalMotion("z_lift") always was
    assert env.motion == NominalMotion("z_lift")
    # and the MJCF text is that of a scene built from the bare SceneConfig(mass=0.9)
    assert build_scene_xml(env.scene) == build_scene_xml(SceneConfig(mass=0.9))


# --- run names ---
def test_run_name_reflects_overridden_task_fields():
    assert load_config([]).run_name == "zlift_900g_energy_tactile_seed0"
    # trial settings are not the condition
    assert load_config(["task.duration=5"]).run_name == "zlift_900g_energy_tactile_seed0"
    name = load_config(["task.object.friction=0.5", "task.motion.period=0.44"]).run_name
    assert name == "zlift_900g_T0.44s_mu0.5_energy_tactile_seed0"  # a fixed order
    name = load_config(["task=xzcircle_500g", "task.object.shape=hammer",
                        "task.object.mass=0.35", "seed=2"]).run_name  # fmt: skip
    assert name == "xzcircle_500g_hammer_350g_energy_tactile_seed2"
    name = load_config(["task.object.com_offset=[0,0,-0.06]"]).run_name
    assert name == "zlift_900g_com0x0x-60mm_energy_tactile_seed0"
    assert load_config(["run_name=mine", "task.object.mass=0.5"]).run_name == "mine"


# --- eval overrides ---
def test_eval_takes_task_overrides_and_upgrades_old_run_configs(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    OmegaConf.save(OmegaConf.structured(load_config([])), run / "config.yaml")
    cfg = load_eval_config(run, ["task.object.mass=0.5", "task.object.friction=0.5"])
    assert (cfg.task.object.mass, cfg.task.object.friction) == (0.5, 0.5)
    assert cfg.method.name == "energy_tactile"
    with pytest.raises(ConfigError, match=r"'method\.name'.*task\.\* and env\.\*"):
        load_eval_config(run, ["method.name=fixed_force"])
    with pytest.raises(ConfigError, match=r"'task\.object\.friction'"):
        load_eval_config(run, ["task.object.friction=-1"])
    # a run directory written before task.object / task.motion.* existed
    old = tmp_path / "old"
    old.mkdir()
    raw = OmegaConf.to_container(OmegaConf.structured(load_config([])))
    raw["task"] = {"name": "xzcircle_500g", "mass": 0.5, "motion": "xz_circle",
                   "duration": 25.0, "control_period": 0.1}  # fmt: skip
    OmegaConf.save(OmegaConf.create(raw), old / "config.yaml")
    cfg = load_eval_config(old)
    assert cfg.task.object.mass == 0.5 and cfg.task.motion.kind == "xz_circle"


# --- the objects ---
def _model(cfg: SceneConfig) -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_string(build_scene_xml(cfg))


def _object_after_forward(cfg: SceneConfig):
    m = _model(cfg)
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    b = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "object")
    return m, d, b


@pytest.mark.parametrize("com_offset", [None, (0.01, -0.005, -0.06)])
def test_hammer_centre_of_mass_sits_where_the_recipe_says(com_offset):
    extra = [] if com_offset is None else [f"task.object.com_offset={list(com_offset)}"]
    cfg = load_config(["task.object.shape=hammer", "task.object.mass=0.35", *extra])
    ob = cfg.task.object
    scene = SceneConfig(shape=ob.shape, mass=ob.mass, com_offset=ob.com_offset)
    m, d, b = _object_after_forward(scene)
    # the hammer's own: 70 % of 350 g in a head across the lower end of a 12 cm handle gripped
    # 1.5 cm below its top: z = 0.3 (1.5 - 6) + 0.7 (1.5 - 12 + 1.3) cm = -7.79 cm
    expected = np.array([0.0, 0.0, -0.0779]) if com_offset is None else np.array(com_offset)
    np.testing.assert_allclose(m.body_ipos[b], expected, atol=1e-12)
    # MuJoCo's centre of mass after forward, relative to the object frame (the grasp centre)
    rel = d.xmat[b].reshape(3, 3).T @ (d.xipos[b] - d.xpos[b])
    np.testing.assert_allclose(rel, expected, atol=1e-12)
    assert np.linalg.norm(rel) >= 0.05  # the issue's >= 5 cm from the grasp centroid
    assert m.body_mass[b] == pytest.approx(0.35, abs=1e-12)
    # moving the centre of mass keeps the hammer's inertia about it (a rigidly moved mass)
    np.testing.assert_allclose(m.body_inertia[b], object_inertial(scene)[1], rtol=1e-9)
    np.testing.assert_allclose(m.body_iquat[b], [1, 0, 0, 0], atol=1e-12)


def _standalone(body: str) -> mujoco.MjModel:
    xml = f"<mujoco><worldbody><body name='o'><freejoint/>{body}</body></worldbody></mujoco>"
    return mujoco.MjModel.from_xml_string(xml)


def test_explicit_inertia_equals_what_mujoco_computes_from_the_shape():
    # prism: MuJoCo's own inertia of the same convex mesh with the mass on the geom
    prism = SceneConfig(shape="prism", mass=0.32)
    com, inertia = object_inertial(prism)
    b_, length, h, a = prism.size
    verts = [(sx * w / 2, sy * length / 2, z) for z, w in ((-h / 2, b_), (h / 2, a))
             for sx in (-1, 1) for sy in (-1, 1)]  # fmt: skip
    vertex = " ".join(f"{x:.9g}" for v in verts for x in v)
    xml = (f"<mujoco><asset><mesh name='p' vertex='{vertex}'/></asset><worldbody>"
           "<body name='o'><freejoint/><geom type='mesh' mesh='p' mass='0.32'/></body>"
           "</worldbody></mujoco>")  # fmt: skip
    m = mujoco.MjModel.from_xml_string(xml)
    # MuJoCo may order the principal axes otherwise: compare the inertia tensors
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, m.body_iquat[1])
    rot = rot.reshape(3, 3)
    tensor = rot @ np.diag(m.body_inertia[1]) @ rot.T
    np.testing.assert_allclose(tensor, np.diag(inertia), atol=1e-9)
    np.testing.assert_allclose(m.body_ipos[1], com, atol=1e-9)
    assert com[2] < 0  # wider at the bottom: the centroid sits below mid-height
    # hammer: the two parts as geoms with their masses
    hammer = SceneConfig(shape="hammer", mass=0.35)
    com, inertia = object_inertial(hammer)
    hx, hy, hl, head_y, side = hammer.size
    m = _standalone(
        f"<geom type='box' size='{hx / 2} {hy / 2} {hl / 2}' pos='0 0 {0.015 - hl / 2}' "
        f"mass='{0.3 * 0.35}'/><geom type='box' size='{side / 2} {head_y / 2} {side / 2}' "
        f"pos='0 0 {0.015 - hl + side / 2}' mass='{0.7 * 0.35}'/>"
    )
    np.testing.assert_allclose(m.body_ipos[1], com, atol=1e-12)
    np.testing.assert_allclose(np.sort(m.body_inertia[1]), np.sort(inertia), rtol=1e-9)


@pytest.mark.parametrize("shape", ["prism", "hammer"])
def test_object_friction_is_set_on_every_object_geom_and_the_fingertips(shape):
    m = _model(SceneConfig(shape=shape, mass=0.3, friction=0.5))
    b = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "object")
    geoms = [g for g in range(m.ngeom) if m.geom_bodyid[g] == b]
    geoms += [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, f"robot0:C_{f}distal")
              for f in ("th", "ff", "mf")]  # fmt: skip
    for g in geoms:
        assert m.geom_friction[g][0] == 0.5 and m.geom_condim[g] == 4
    assert asset_dir() in build_scene_xml(SceneConfig(shape=shape))


# --- the mixed motion ---
MIXED = [
    NominalMotion("mixed"),
    NominalMotion("mixed", seed=1, speed_range=(1.2, 2.0), segment=3.0),
    NominalMotion("mixed", ramp=0.4, schedule=(MotionSegment("y_rotate", 0.9, 0.3, 3),
                                               {"kind": "xz_circle", "period": 0.45, "cycles": 7},
                                               MotionSegment("z_lift", 0.5, 0.05, 5))),
]  # fmt: skip


@pytest.mark.parametrize("motion", MIXED)
def test_mixed_motion_is_continuous_in_position_and_velocity_at_its_switches(motion):
    switches = motion.switch_times
    assert len(switches) >= 3
    # the schedule repeats: its end (and each repetition's switches) are switches too
    s = torch.cat([switches, switches + switches[-1]])
    for eps in (1e-6, 1e-9):
        before, after = motion.state(s - eps), motion.state(s + eps)
        for field, tol in (("position", 1e-12), ("rotation", 1e-12), ("velocity", 1e-9),
                           ("angular_velocity", 1e-9), ("acceleration", 1e-4)):  # fmt: skip
            jump = (getattr(after, field) - getattr(before, field)).abs().max()
            assert jump < tol, (field, eps, float(jump))
    # each segment ends where it began, at rest: position and velocity 0 at every switch
    at = motion.state(s)
    assert at.position.abs().max() < 1e-12 and at.velocity.abs().max() < 1e-12
    assert at.rotation.abs().max() < 1e-12 and at.angular_velocity.abs().max() < 1e-12
    # and nowhere else does anything jump: velocity and acceleration are the derivatives
    t = torch.linspace(1e-3, float(switches[-1]) * 1.5, 20_001, dtype=torch.float64)
    h = 1e-6
    lo, mid, hi = motion.state(t - h), motion.state(t), motion.state(t + h)
    torch.testing.assert_close((hi.position - lo.position) / (2 * h), mid.velocity,
                               atol=1e-7, rtol=0)  # fmt: skip
    torch.testing.assert_close((hi.rotation - lo.rotation) / (2 * h), mid.angular_velocity,
                               atol=1e-7, rtol=0)  # fmt: skip
    torch.testing.assert_close((hi.velocity - lo.velocity) / (2 * h), mid.acceleration,
                               atol=1e-4, rtol=0)  # fmt: skip


def test_mixed_motion_runs_the_three_motions_in_turn_at_varying_speeds_reproducibly():
    a, b, c = NominalMotion("mixed"), NominalMotion("mixed"), NominalMotion("mixed", seed=1)
    assert a.schedule == b.schedule and a.schedule != c.schedule
    t = torch.linspace(0, 30, 3001, dtype=torch.float64)
    assert torch.equal(a.command(t), b.command(t))
    kinds = [s.kind for s in a.schedule]
    assert kinds[:6] == [*MOTIONS, *MOTIONS]
    assert float(a.switch_times[-1]) >= 60.0  # a whole trial plus the planner's horizon
    lengths = torch.diff(a.switch_times, prepend=torch.zeros(1, dtype=torch.float64))
    assert 3.0 <= float(lengths.min()) and float(lengths.max()) <= 5.0  # every few seconds
    for kind in MOTIONS:  # speeds vary within each kind
        periods = {round(s.period, 6) for s in a.schedule if s.kind == kind}
        assert len(periods) > 1
    # within a segment, after its ramp, the mixed motion is that segment's periodic motion
    seg = a.schedule[1]
    start = float(a.switch_times[0])
    pure = NominalMotion(seg.kind, amplitude=seg.amplitude, period=seg.period, ramp=a.ramp)
    tau = torch.linspace(a.ramp, seg.cycles * seg.period, 50, dtype=torch.float64)
    torch.testing.assert_close(a.state(start + tau).position, pure.state(tau).position,
                               atol=1e-12, rtol=0)  # fmt: skip
    # an explicit schedule from the recipe
    cfg = load_config(["task.motion.kind=mixed",
                       "task.motion.schedule=[{kind:z_lift,period:0.5,cycles:6},"
                       "{kind:y_rotate,cycles:3}]"])  # fmt: skip
    built = cfg.task.motion.build()
    assert built.schedule == (
        MotionSegment("z_lift", 0.5, None, 6),
        MotionSegment("y_rotate", None, None, 3),
    )
    assert cfg.run_name.startswith("zlift_900g_mixed_sched")


def test_eval_command_tries_a_run_on_another_object(tmp_path, capsys):
    import json

    from torchrl_energy.cli import main
    from torchrl_energy.loop import train

    cfg = load_config(["method=fixed_force", "task.duration=1.0", "loop.trials=1",
                       "log.rerun=false", "log.plots=false", f"out_dir={tmp_path}",
                       "run_name=ff"])  # fmt: skip
    train(cfg, echo=lambda *a: None)
    capsys.readouterr()
    run = str(tmp_path / "ff")
    assert main(["eval", run, "--trials", "1", "task.object.mass=0.5",
                 "task.object.friction=0.5"]) == 0  # fmt: skip
    rows = [json.loads(x) for x in capsys.readouterr().out.splitlines() if x.startswith("{")]
    assert len(rows) == 1 and rows[0]["true_mass"] == pytest.approx(0.5)
    assert main(["eval", run, "method.name=feedback_ctrl"]) == 2
    assert "task.* and env.*" in capsys.readouterr().err
