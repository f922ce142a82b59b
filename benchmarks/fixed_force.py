"""Fixed-force analysis (the paper's Fig. 3): slip and grasp duration vs commanded grasp force.

For every mass x motion pair, 25 s trials at a grid of constant F*; reports the least F* that held
the whole trial and the greatest F* that failed before it, the slippage (object displacement
relative to the grasp centroid, mm), and the force tracking of a static hold (realized mean
fingertip normal force vs F*). Writes a markdown table and a PNG in the paper's layout (one column
per mass, one line per motion) to ``--out``; the last line of output is one JSON object.

    python benchmarks/fixed_force.py            # full grid, ~2 min on 2 cores
    python benchmarks/fixed_force.py --quick    # coarse grid, 6 s trials, < 1 min
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor

os.environ.setdefault("MUJOCO_GL", "disable")
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

MASSES = (0.1, 0.5, 0.9)
MOTIONS = ("z_lift", "xz_circle", "y_rotate")
FORCES = (0.0, 0.25, 0.5, 0.75, 1.0, 1.5, 2.0, 2.5, 3.0, 4.0, 5.0, 6.0, 8.0, 10.0)
QUICK_FORCES = (0.0, 0.5, 1.0, 2.0, 3.0, 5.0, 8.0)
TRACKING_FORCES = (3.0, 4.0, 6.0, 8.0, 10.0)


def _sweep_pair(args: tuple[float, str, tuple[float, ...], float]) -> dict:
    from envs.shadow_hand.scene import SceneConfig
    from envs.shadow_hand.task import TaskConfig, make_environment
    from envs.shadow_hand.trials import run_fixed_force_trial
    from torchrl_energy.motion import NominalMotion

    mass, motion, forces, duration = args
    env = make_environment(SceneConfig(mass=mass), TaskConfig(duration=duration), seed=0)
    trials = []
    for f in forces:
        r = run_fixed_force_trial(env, NominalMotion(motion), f)
        trials.append(
            {
                "force": f,
                "grasp_duration": r.grasp_duration,
                "held": r.held,
                "max_slip_mm": r.max_slip,
            }
        )
    held = [t["force"] for t in trials if t["held"]]
    hold_force = min(held) if held else None
    failed = [t["force"] for t in trials if not t["held"]]
    drop_force = max([f for f in failed if hold_force is None or f < hold_force], default=None)
    return {
        "mass": mass,
        "motion": motion,
        "hold_force": hold_force,
        "drop_force": drop_force,
        "failed_above_hold": [f for f in failed if hold_force is not None and f > hold_force],
        "trials": trials,
    }


def _tracking(args: tuple[float, tuple[float, ...], float]) -> list[dict]:
    from envs.shadow_hand.scene import SceneConfig
    from envs.shadow_hand.task import TaskConfig, make_environment
    from envs.shadow_hand.trials import run_fixed_force_trial

    mass, forces, duration = args
    env = make_environment(SceneConfig(mass=mass), TaskConfig(duration=duration), seed=0)
    rows = []
    for f in forces:
        r = run_fixed_force_trial(env, None, f)
        realized = float(r.mean_normal.mean())
        rows.append(
            {
                "mass": mass,
                "force": f,
                "held": r.held,
                "realized": realized,
                "rel_err": abs(realized - f) / f,
            }
        )
    return rows


def _plot(pairs: list[dict], path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, len(MASSES), figsize=(4 * len(MASSES), 6.5), sharex=True)
    colors = {"z_lift": "tab:blue", "xz_circle": "tab:orange", "y_rotate": "tab:green"}
    for j, mass in enumerate(MASSES):
        for p in (p for p in pairs if p["mass"] == mass):
            f = [t["force"] for t in p["trials"]]
            axes[0, j].plot(f, [t["max_slip_mm"] for t in p["trials"]], "o-",
                            color=colors[p["motion"]], label=p["motion"])  # fmt: skip
            axes[1, j].plot(f, [t["grasp_duration"] for t in p["trials"]], "o-",
                            color=colors[p["motion"]], label=p["motion"])  # fmt: skip
        axes[0, j].set_title(f"{mass:g} kg")
        axes[0, j].set_yscale("symlog", linthresh=1.0)
        axes[0, j].set_ylabel("max slip (mm)")
        axes[1, j].set_ylabel("grasp duration (s)")
        axes[1, j].set_xlabel("commanded grasp force F* (N)")
        for ax in axes[:, j]:
            ax.grid(alpha=0.3)
    axes[0, 0].legend()
    fig.suptitle("Fixed-force trials: slippage and grasp duration vs grasp force")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _table(pairs: list[dict], tracking: list[dict]) -> str:
    lines = [
        "| mass (kg) | motion | drop force (N) | hold force (N) | fails above hold |",
        "|---|---|---|---|---|",
    ]
    for p in pairs:
        lines.append(
            f"| {p['mass']:g} | {p['motion']} | {p['drop_force']} | {p['hold_force']} | "
            f"{p['failed_above_hold'] or '-'} |"
        )
    lines += [
        "",
        "| mass (kg) | F* (N) | realized mean normal (N) | rel. error |",
        "|---|---|---|---|",
    ]
    for r in tracking:
        lines.append(
            f"| {r['mass']:g} | {r['force']:g} | {r['realized']:.3f} | {r['rel_err']:.3f} |"
        )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="coarse grid, short trials")
    parser.add_argument("--duration", type=float, default=None, help="trial length, s")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", default="benchmarks/out")
    args = parser.parse_args(argv)
    duration = args.duration or (6.0 if args.quick else 25.0)
    forces = QUICK_FORCES if args.quick else FORCES
    os.makedirs(args.out, exist_ok=True)

    start = time.time()
    jobs = [(m, mo, forces, duration) for m in MASSES for mo in MOTIONS]
    with ProcessPoolExecutor(max_workers=args.workers) as pool:
        tracking_future = pool.submit(_tracking, (0.5, TRACKING_FORCES, 3.0))
        pairs = []
        for p in pool.map(_sweep_pair, jobs):
            pairs.append(p)
            print(
                f"{p['mass']:g} kg {p['motion']:<9}: drop {p['drop_force']} N, "
                f"hold {p['hold_force']} N",
                flush=True,
            )
        tracking = tracking_future.result()
    held_tracking = [r for r in tracking if r["held"]]
    tracking_error = max((r["rel_err"] for r in held_tracking), default=None)

    with open(os.path.join(args.out, "fixed_force.md"), "w") as fh:
        fh.write(_table(pairs, tracking))
    with open(os.path.join(args.out, "fixed_force.json"), "w") as fh:
        json.dump({"pairs": pairs, "tracking": tracking, "duration": duration}, fh, indent=1)
    _plot(pairs, os.path.join(args.out, "fixed_force.png"))
    summary = {
        "pairs": [{k: p[k] for k in ("mass", "motion", "hold_force", "drop_force")} for p in pairs],
        "force_tracking_error": tracking_error,
        "duration_s": duration,
        "wall_s": round(time.time() - start, 1),
    }
    print(json.dumps(summary))
    return summary


if __name__ == "__main__":
    main()
