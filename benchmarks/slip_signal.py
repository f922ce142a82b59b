"""Fingertip taxel arrays (``env.kwargs.taxels``): their readings against MuJoCo's contact sensor,
their slip velocity against the object's motion, and what they cost.

1. ``static``: static holds of the 0.9 kg box (no motion) at F* = 6 and 10 N (neither is a
   calibration force): per fingertip and sample, the taxels' total force against the contact
   sensor's (``taxel_force_rel_err``: the largest |F_taxels - F_sensor| / |F_sensor|), their
   load centroid against the sensor's contact point (``taxel_position_err_mm``: the largest
   distance), and the slip velocity they report (``static_slip_mm_s``: mean and largest speed).
2. ``dynamic``: the ``dyn_zlift_900g`` task (2 cm Z-lift at 0.3 s, 7.3 m/s^2) at F* = 5 N, below
   its least holding force 5.5 N: the box slides in the hand until it is lost. Reference: the
   object's material point under each fingertip's contact, followed in the fingertip frame
   (object and fingertip poses at every sample), differenced centrally over +-1 sample, its
   part tangential to the pad. ``slip_speed_corr``: Pearson correlation over the trial (every
   fingertip and sample in contact) between that speed and the taxel slip speed averaged over
   the same two sample intervals (trapezoid of the three samples: the difference's own
   bandwidth); ``slip_speed_corr_instant``: against the taxel slip at the sample alone.
3. ``realtime``: one 25 s ``zlift_900g`` trial at F* = 8 N through the TorchRL env, with and
   without taxels, alternating in one process; ``taxel_realtime_ratio``: the median real-time
   factor with taxels over the median without (``--repeats``, at least 3).
4. ``--calibrate``: the taxel ``gain`` that makes the arrays agree with the contact sensor on
   average (least squares over static holds at F* = 4, 8 and 14 N; ``TaxelConfig.gain``).
5. ``builtin``: why not MuJoCo's built-in ``tactile`` sensor (``envs/shadow_hand/taxels.py``):
   an 8 x 6 ``plate`` mesh on each pad in the same static holds (F* = 8 and 14 N): taxels with a
   nonzero depth and their summed depth beside the contact sensor's force; and a box sliding on
   a flat pad at a known velocity: the sensor's two tangential channels against that velocity.

    python benchmarks/slip_signal.py [--quick] [--repeats 3] [--calibrate] [--out benchmarks/out]

``--quick`` runs a 5 s trial for the real-time factor and one static hold. Writes
``slip_signal.json`` to ``--out``; the last output line is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

os.environ.setdefault("MUJOCO_GL", "disable")
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import numpy as np  # noqa: E402

MASS = 0.9
STATIC_FORCES = (6.0, 10.0)
CALIBRATION_FORCES = (4.0, 8.0, 14.0)
DYNAMIC_FORCE = 5.0  # N, below dyn_zlift_900g's least holding force (5.5 N)
TRIAL_FORCE = 8.0  # N, holds zlift_900g for the whole trial


def _window_in_world(obs: dict) -> dict[str, np.ndarray]:
    """The taxel arrays' fingertip readings of a raw window in world frame (what the ideal
    sensor model emits), beside MuJoCo's contact sensor."""
    rot, pad = obs["pad_rotation"], obs["pad_position"]
    return {
        "taxel_force": np.einsum("wfij,wfj->wfi", rot, obs["taxel_total"]),
        "taxel_position": pad + np.einsum("wfij,wfj->wfi", rot, obs["taxel_location"]),
        "taxel_contact": obs["taxel_contact"],
        "slip": np.einsum("wfij,wfj->wfi", rot, obs["tactile_slip"]),
        "sensor_force": obs["tactile_force"],
        "sensor_position": obs["tactile_position"],
        "sensor_contact": obs["tactile_contact"],
    }


def static_hold(force: float, seconds: float = 1.0, seed: int = 0, taxels=True) -> dict:
    """Hold the box without motion at F* = ``force`` for ``seconds``; the last half second's
    samples compared (after the force loops settled). Returns the errors (see the module
    docstring) and the raw comparison arrays."""
    from envs.shadow_hand.env import make_env

    env = make_env(mass=MASS, seed=seed, taxels=taxels)
    env.reset_task()
    env.command(np.zeros(6), force)
    steps = int(round(seconds / env.control_period))
    windows = []
    for k in range(steps):
        obs = env.run_period()
        if k >= steps // 2:
            windows.append(_window_in_world(obs))
    cat = {key: np.concatenate([w[key] for w in windows]) for key in windows[0]}
    ft, fs = cat["taxel_force"], cat["sensor_force"]
    both = cat["taxel_contact"] & cat["sensor_contact"]
    rel = np.linalg.norm(ft - fs, axis=-1) / np.maximum(np.linalg.norm(fs, axis=-1), 1e-9)
    pos = np.linalg.norm(cat["taxel_position"] - cat["sensor_position"], axis=-1)
    speed = np.linalg.norm(cat["slip"], axis=-1)
    return {
        "force": force,
        "all_in_contact": bool(both.all()),
        "contact_agrees": bool((cat["taxel_contact"] == cat["sensor_contact"]).all()),
        "force_rel_err": float(rel[both].max()),
        "force_ratio": np.round(
            np.linalg.norm(ft, axis=-1).sum(0) / np.linalg.norm(fs, axis=-1).sum(0), 4
        ).tolist(),
        "position_err_mm": float(pos[both].max() * 1000),
        "slip_mean_mm_s": float(speed[both].mean() * 1000),
        "slip_max_mm_s": float(speed[both].max() * 1000),
        "arrays": cat,
    }


def calibrate(forces=CALIBRATION_FORCES, seed: int = 0) -> dict:
    """The gain that fits the taxels' total force to the contact sensor's (least squares over
    every fingertip and sample of static holds at ``forces``), from unit-gain arrays."""
    num = den = 0.0
    for force in forces:
        cat = static_hold(force, seed=seed, taxels={"gain": 1.0})["arrays"]
        both = cat["taxel_contact"] & cat["sensor_contact"]
        t = np.linalg.norm(cat["taxel_force"], axis=-1)[both]
        s = np.linalg.norm(cat["sensor_force"], axis=-1)[both]
        num, den = num + float(t @ s), den + float(t @ t)
    return {"forces": list(forces), "gain": round(num / den, 4)}


def dynamic_slip(force: float = DYNAMIC_FORCE, seed: int = 0, max_steps: int = 250) -> dict:
    """The ``dyn_zlift_900g`` trial at a force too weak to hold: taxel slip velocity against the
    object's motion in each fingertip's frame (see the module docstring)."""
    import torch

    from envs.shadow_hand.env import make_env
    from torchrl_energy.motion import NominalMotion

    motion = NominalMotion("z_lift", period=0.3, amplitude=0.02, ramp=0.8)  # dyn_zlift_900g
    env = make_env(mass=MASS, motion=motion, seed=seed, taxels=True)
    physics = env.physics
    grid, index = env._task.taxels, physics.index
    poses: list[tuple] = []
    record = grid.record

    def spy(data, k):  # the poses at each sample's instant, beside the taxels' own record
        record(data, k)
        poses.append((data.xpos[index.object_body].copy(),
                      data.xmat[index.object_body].reshape(3, 3).copy(),
                      data.xpos[index.tip_bodies].copy(),
                      data.xmat[index.tip_bodies].reshape(-1, 3, 3).copy()))  # fmt: skip

    grid.record = spy
    env.reset_task()
    poses.clear()
    times = torch.arange(1, max_steps + 1, dtype=torch.float64) * env.control_period
    commands = motion.command(times).numpy()
    slips, locations, contacts = [], [], []
    steps, lost_at = 0, None
    for k in range(max_steps):
        env.command(commands[k], force)
        obs = env.run_period()
        steps += 1
        slips.append(obs["tactile_slip"])
        locations.append(obs["taxel_location"])
        contacts.append(obs["taxel_contact"])
        if obs["lost"][0]:
            lost_at = round((k + 1) * env.control_period, 3)
            break
    slip, loc, contact = (np.concatenate(x) for x in (slips, locations, contacts))
    c_obj, r_obj, x_tip, r_tip = (np.array([p[i] for p in poses]) for i in range(4))
    dt = 1.0 / env.task_cfg.sensor_rate
    half = [float(physics.model.geom_size[fi.geom][1]) for fi in index.fingers]
    ref, smooth = [], []
    for j in range(1, len(slip) - 1):
        for f in range(env.n_fingers):
            if not contact[j - 1 : j + 2, f].all():
                continue
            point = x_tip[j, f] + r_tip[j, f] @ loc[j, f]  # the contact, world
            q = r_obj[j].T @ (point - c_obj[j])  # its material point on the object
            r = [r_tip[i, f].T @ (c_obj[i] + r_obj[i] @ q - x_tip[i, f]) for i in (j - 1, j + 1)]
            v = (r[1] - r[0]) / (2 * dt)
            p = loc[j, f]  # the pad normal there: capsule axis (z, from 0 to 2 half) outwards
            n = p - np.array([0.0, 0.0, np.clip(p[2], 0.0, 2 * half[f])])
            n /= np.linalg.norm(n)
            ref.append(v - (v @ n) * n)
            smooth.append(0.25 * slip[j - 1, f] + 0.5 * slip[j, f] + 0.25 * slip[j + 1, f])
    ref, smooth = np.array(ref), np.array(smooth)
    inst = np.array(
        [
            slip[j, f]
            for j in range(1, len(slip) - 1)
            for f in range(env.n_fingers)
            if contact[j - 1 : j + 2, f].all()
        ]
    )
    a, b, c = (np.linalg.norm(x, axis=-1) for x in (smooth, ref, inst))
    return {
        "force": force,
        "steps": steps,
        "lost_at_s": lost_at,
        "samples": int(len(ref)),
        "slip_speed_corr": float(np.corrcoef(a, b)[0, 1]),
        "slip_speed_corr_instant": float(np.corrcoef(c, b)[0, 1]),
        "slip_component_corr": [
            float(np.corrcoef(smooth[:, i], ref[:, i])[0, 1]) for i in range(3)
        ],
        "mean_speed_mm_s": {"taxels": float(a.mean() * 1000), "reference": float(b.mean() * 1000)},
        "max_speed_mm_s": {"taxels": float(a.max() * 1000), "reference": float(b.max() * 1000)},
    }


def builtin_tactile(forces=(8.0, 14.0), rows: int = 8, cols: int = 6) -> dict:
    """MuJoCo's built-in ``tactile`` sensor on this scene (see the module docstring, item 5)."""
    import xml.etree.ElementTree as ET

    import mujoco

    from envs.shadow_hand.grasp_pose import PAD_LOCAL, PAD_NORMAL_LOCAL
    from envs.shadow_hand.physics import GraspPhysics
    from envs.shadow_hand.scene import SceneConfig, build_scene_xml
    from envs.shadow_hand.task import GraspEnvironment, GraspTask, TaskConfig

    scene = SceneConfig(mass=MASS)
    root = ET.fromstring(build_scene_xml(scene))
    # a flat plate of rows x cols vertices over 16 x 12 mm on each pad, tangent at its pad point
    half = 0.0005  # the plate sits at -half along its geom's z
    ET.SubElement(root.find("asset"), "mesh", name="plate", builtin="plate",
                  params=f"{rows} {cols}", scale=f"0.008 0.006 {half}")  # fmt: skip
    fingers = ("th", "ff", "mf")
    for f in fingers:
        body = next(b for b in root.iter("body") if b.get("name") == f"robot0:{f}distal")
        inward = -PAD_NORMAL_LOCAL[f]
        x = np.array([0.0, 0.0, 1.0])  # along the finger
        rot = np.stack([x, np.cross(inward, x), inward], 1)  # geom z into the finger
        quat = np.zeros(4)
        mujoco.mju_mat2Quat(quat, rot.reshape(-1))
        pos = PAD_LOCAL[f] + half * inward
        ET.SubElement(body, "geom", name=f"plate_{f}", type="mesh", mesh="plate", contype="0",
                      conaffinity="0", mass="0", group="4", pos=" ".join(map(str, pos)),
                      quat=" ".join(map(str, quat)))  # fmt: skip
        ET.SubElement(root.find("sensor"), "tactile", name=f"plate_{f}", geom=f"plate_{f}",
                      mesh="plate")  # fmt: skip
    xml = ET.tostring(root, encoding="unicode")
    n = rows * cols
    hold = {}
    for force in forces:
        physics = GraspPhysics.from_xml_string(xml)
        physics.legacy_step = False
        task = GraspTask(physics, scene, TaskConfig(), random=0)
        env = GraspEnvironment(physics, task, time_limit=25.0, control_timestep=0.1)
        env.reset()
        for _ in range(10):
            ts = env.step(np.array([0.0] * 6 + [force]))
        m, d = physics.model.ptr, physics.data.ptr
        depth = []
        for f in fingers:
            adr = m.sensor_adr[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SENSOR, f"plate_{f}")]
            depth.append(d.sensordata[adr : adr + n].copy())
        depth = np.array(depth)
        hold[f"{force:g}"] = {
            "contact_force_N": np.round(
                np.linalg.norm(ts.observation["tactile_force"][-1], axis=-1), 2
            ).tolist(),
            "taxels_with_depth": (depth > 0).sum(-1).tolist(),
            "depth_sum_um": np.round(depth.sum(-1) * 1e6, 0).tolist(),
            "depth_max_um": np.round(depth.max(-1) * 1e6, 0).tolist(),
        }
    return {"static_hold": hold, "sliding": _builtin_sliding()}


def _builtin_sliding() -> dict:
    """A 2 x 2 cm box pressed on a flat pad carrying a 5 x 5 ``plate`` sensor, pushed along the
    pad: its velocity in the pad frame against the sensor's two tangential channels (mean over
    the taxels in contact)."""
    import mujoco

    xml = """<mujoco><option timestep="0.002" cone="elliptic" gravity="0 0 0"/>
      <asset><mesh name="plate" builtin="plate" params="5 5" scale="0.03 0.03 0.002"/></asset>
      <worldbody>
        <body name="pad"><geom type="box" size="0.03 0.03 0.002" friction="0.05"/>
          <geom name="surface" type="mesh" mesh="plate" contype="0" conaffinity="0"
                pos="0 0 0.004" mass="0"/></body>
        <body name="box" pos="0.01 0 0.0069"><freejoint/>
          <geom type="box" size="0.01 0.01 0.005" mass="0.1" friction="0.05"/></body>
      </worldbody>
      <sensor><tactile geom="surface" mesh="plate"/></sensor></mujoco>"""
    m = mujoco.MjModel.from_xml_string(xml)
    d = mujoco.MjData(m)
    for _ in range(100):
        d.xfrc_applied[2, :3] = [0.1, 0.05, -2.0]  # pressed down, pushed along x and y
        mujoco.mj_step(m, d)
    n = m.mesh_vertnum[0]
    depth, t1, t2 = d.sensordata[:n], d.sensordata[n : 2 * n], d.sensordata[2 * n : 3 * n]
    on = depth > 0
    vel = np.zeros(6)
    mujoco.mj_objectVelocity(m, d, mujoco.mjtObj.mjOBJ_BODY, 2, vel, 0)
    return {
        "box_velocity_mm_s": np.round(vel[3:] * 1000, 2).tolist(),
        "channels_mm_s": [
            round(float(t1[on].mean()) * 1000, 2),
            round(float(t2[on].mean()) * 1000, 2),
        ],  # fmt: skip
        "taxels_in_contact": int(on.sum()),
    }


def _trial_rtf(taxels: bool, duration: float) -> tuple[float, bool]:
    """Real-time factor of one ``zlift_900g`` trial at F* = TRIAL_FORCE through the TorchRL env
    (simulated time over wall time), and whether it held."""
    import torch

    from envs.shadow_hand.env import make_env
    from torchrl_energy.motion import MotionPolicy, NominalMotion

    torch.set_num_threads(1)
    env = make_env(mass=MASS, motion="z_lift", duration=duration, seed=0, taxels=taxels)
    policy = MotionPolicy(NominalMotion("z_lift"), env.control_period, grasp_force=TRIAL_FORCE)
    steps = int(round(duration / env.control_period))
    first = env.reset()  # the grasp acquisition: not part of the trial's time
    start = time.perf_counter()
    r = env.rollout(steps, policy, break_when_any_done=True, auto_reset=False, tensordict=first)
    wall = time.perf_counter() - start
    held = not bool(r["next", "terminated"].any())
    return r.shape[0] * env.control_period / wall, held


def realtime(duration: float = 25.0, repeats: int = 3) -> dict:
    """Real-time factors with and without taxels, the same trial alternating (see the module
    docstring)."""
    runs = {"taxels": [], "contact_sensor": []}
    held = True
    for _ in range(repeats):
        for name, flag in (("contact_sensor", False), ("taxels", True)):
            rtf, ok = _trial_rtf(flag, duration)
            runs[name].append(round(rtf, 3))
            held &= ok
    med = {k: float(np.median(v)) for k, v in runs.items()}
    return {
        "trial_s": duration,
        "repeats": repeats,
        "all_held": held,
        "realtime_factor_runs": runs,
        "realtime_factor": {k: round(v, 3) for k, v in med.items()},
        "taxel_realtime_ratio": round(med["taxels"] / med["contact_sensor"], 3),
    }


def _lead_shares(out: str) -> dict:
    """The lead-time shares of ``fixed_force.py --tier slip`` (its trials take ~5 min on 2 cores,
    so they are run there and reported here when present)."""
    path = os.path.join(out, "fixed_force_slip.json")
    if not os.path.exists(path):
        return {}
    with open(path) as fh:
        r = json.load(fh)
    return {k: r[k] for k in ("lead_share_0p5s_energy", "lead_share_0p5s_dissipation",
                              "lead_share_0p5s_energy_after_warmup",
                              "lead_share_0p5s_dissipation_after_warmup",
                              "lead_share_0p5s_energy_fa10",
                              "lead_share_0p5s_dissipation_fa10") if k in r}  # fmt: skip


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="5 s trials, one static hold")
    parser.add_argument("--repeats", type=int, default=3, help="real-time factor repeats (>= 3)")
    parser.add_argument("--calibrate", action="store_true", help="also fit TaxelConfig.gain")
    parser.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "out"))
    args = parser.parse_args(argv)
    if args.repeats < 3:
        parser.error("--repeats must be at least 3 (the real-time factor is a median)")
    start = time.time()
    os.makedirs(args.out, exist_ok=True)
    static = [static_hold(f) for f in (STATIC_FORCES[:1] if args.quick else STATIC_FORCES)]
    for s in static:
        s.pop("arrays")
    dynamic = dynamic_slip()
    rt = realtime(5.0 if args.quick else 25.0, args.repeats)
    builtin = builtin_tactile()
    result = {"static": static, "dynamic": dynamic, "realtime": rt, "builtin": builtin}
    if args.calibrate:
        result["calibration"] = calibrate()
    name = "slip_signal_quick.json" if args.quick else "slip_signal.json"
    with open(os.path.join(args.out, name), "w") as fh:
        json.dump(result, fh, indent=1)
    for s in static:
        print(f"static hold F* = {s['force']:g} N: force rel. err <= {s['force_rel_err']:.4f}, "
              f"position err <= {s['position_err_mm']:.3f} mm, slip mean "
              f"{s['slip_mean_mm_s']:.3f} / max {s['slip_max_mm_s']:.3f} mm/s")  # fmt: skip
    print(f"dynamic (dyn_zlift_900g, F* = {dynamic['force']:g} N, lost at "
          f"{dynamic['lost_at_s']} s): slip speed corr {dynamic['slip_speed_corr']:.3f} "
          f"(instant {dynamic['slip_speed_corr_instant']:.3f}) over {dynamic['samples']} "
          f"samples")  # fmt: skip
    print(f"real-time factor: {rt['realtime_factor']} -> ratio {rt['taxel_realtime_ratio']}")
    for force, h in builtin["static_hold"].items():
        print(f"built-in tactile sensor, hold at F* = {force} N: taxels with depth "
              f"{h['taxels_with_depth']} of 48 (thumb, first, middle), summed depth "
              f"{h['depth_sum_um']} um at {h['contact_force_N']} N")  # fmt: skip
    sl = builtin["sliding"]
    print(f"built-in tactile sensor, sliding at {sl['box_velocity_mm_s']} mm/s: tangential "
          f"channels {sl['channels_mm_s']} mm/s")  # fmt: skip
    summary = {
        "taxel_force_rel_err": round(max(s["force_rel_err"] for s in static), 4),
        "taxel_position_err_mm": round(max(s["position_err_mm"] for s in static), 3),
        "static_slip_mm_s": round(max(s["slip_max_mm_s"] for s in static), 3),
        "slip_speed_corr": round(dynamic["slip_speed_corr"], 3),
        "slip_speed_corr_instant": round(dynamic["slip_speed_corr_instant"], 3),
        "taxel_realtime_ratio": rt["taxel_realtime_ratio"],
        "realtime_factor": rt["realtime_factor"],
        **({"gain": result["calibration"]["gain"]} if args.calibrate else {}),
        **_lead_shares(args.out),
        "quick": args.quick,
        "wall_s": round(time.time() - start, 1),
    }
    print(json.dumps(summary))
    return summary


if __name__ == "__main__":
    main()
