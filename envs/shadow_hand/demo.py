"""A short simulated grasp: the 0.9 kg cuboid through a Z-lift at three fixed grasp forces.

Prints what happened (grasp duration, slip, realized force) and writes, under ``--out``:
``demo.png`` (slip and realized squeeze vs time) and ``demo.rrd`` (a rerun recording with the
time series and the 3D fingertip contacts with force arrows; open with ``rerun demo.rrd``).
This is the README's main job until the learning loop lands.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from envs.shadow_hand.scene import SceneConfig
from envs.shadow_hand.task import TaskConfig, make_environment
from envs.shadow_hand.trials import TrialResult, run_fixed_force_trial
from torchrl_energy.motion import NominalMotion


def _plot(results: dict[float, TrialResult], path: str, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax0, ax1) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for force, r in results.items():
        tr = r.trace
        ax0.plot(tr["time"], tr["slip"], label=f"F* = {force:g} N")
        ax1.plot(tr["time"], tr["normal"].mean(1), label=f"F* = {force:g} N")
    ax0.set_ylabel("slip in hand (mm)")
    ax0.set_yscale("symlog", linthresh=1.0)
    ax1.set_ylabel("realized mean normal force (N)")
    ax1.set_xlabel("time (s)")
    for ax in (ax0, ax1):
        ax.grid(alpha=0.3)
        ax.legend()
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _record(results: dict[float, TrialResult], path: str) -> None:
    import rerun as rr

    rec = rr.RecordingStream("torchrl-energy-demo")
    rec.save(path)
    for force, r in results.items():
        tr = r.trace
        base = f"trial/F={force:g}N"
        for i, t in enumerate(tr["time"]):
            rec.set_time("time", duration=float(t))
            rec.log(f"{base}/slip_mm", rr.Scalars([tr["slip"][i]]))
            rec.log(f"{base}/mean_normal_N", rr.Scalars([tr["normal"][i].mean()]))
            rec.log(f"{base}/object", rr.Points3D([tr["object_position"][i]], radii=0.01))
            rec.log(
                f"{base}/contacts",
                rr.Arrows3D(
                    origins=tr["contact_position"][i], vectors=0.005 * tr["contact_force"][i]
                ),
            )


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mass", type=float, default=0.9, help="object mass, kg")
    parser.add_argument("--motion", default="z_lift", help="z_lift | xz_circle | y_rotate")
    parser.add_argument("--forces", default="1,4,8", help="comma-separated grasp forces, N")
    parser.add_argument("--duration", type=float, default=10.0, help="trial length, s")
    parser.add_argument("--out", default="runs/demo", help="output directory")
    args = parser.parse_args(argv)
    forces = [float(f) for f in args.forces.split(",")]
    os.makedirs(args.out, exist_ok=True)
    env = make_environment(SceneConfig(mass=args.mass), TaskConfig(duration=args.duration), seed=0)
    motion = NominalMotion(args.motion)
    print(
        f"Shadow Hand holding a {args.mass:g} kg cuboid through {args.motion} "
        f"(peak acceleration {motion.peak_acceleration():.1f} m/s^2), {args.duration:g} s trials"
    )
    results = {}
    for force in forces:
        t0 = time.perf_counter()
        r = run_fixed_force_trial(env, motion, force, record=True)
        results[force] = r
        outcome = "held" if r.held else f"LOST at {r.grasp_duration:.1f} s"
        realized = np.mean(r.trace["normal"].mean(1))
        print(
            f"  F* = {force:5.2f} N: {outcome:<14} max slip {r.max_slip:6.2f} mm, realized mean "
            f"normal {realized:5.2f} N  ({time.perf_counter() - t0:.1f} s wall)",
            flush=True,
        )
    _plot(results, os.path.join(args.out, "demo.png"), f"{args.mass:g} kg, {args.motion}")
    _record(results, os.path.join(args.out, "demo.rrd"))
    print(f"wrote {args.out}/demo.png and {args.out}/demo.rrd")


if __name__ == "__main__":
    main()
