"""Tactile-only mass estimate in simulation, its link to slip (paper Fig. 3), and Feedback-Ctrl.

1. ``pairs``: for every mass x motion pair, one 25 s trial at a force that holds (``HOLD_FORCE``),
   ideal sensors and the realistic sensor model (`TactileSensorConfig.realistic`): relative error of
   the median of the valid per-step estimates m~ (``rel_err``, ``rel_err_noisy``) and of the
   episode's running least-squares reference at the end.
2. ``slip_error_rank_corr``: over a fixed-force sweep (all pairs, ``SWEEP_FORCES``), the Spearman
   rank correlation between a trial's mass-estimate error (median |m~ - m| / m over its valid
   steps; 1 when it has none) and its largest slip.
3. ``feedback``: Feedback-Ctrl (F0 = ``FEEDBACK_BASE`` N, five gains) on 0.9 kg for the three
   motions: grasp durations.

    python benchmarks/mass_estimate.py [--quick] [--workers 2] [--out benchmarks/out]

Writes ``mass_estimate.md``/``.json``/``.png`` to ``--out``; the last output line is one JSON
object.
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
HOLD_FORCE = {0.1: 3.0, 0.5: 6.0, 0.9: 8.0}  # well above the fixed-force holding thresholds
SWEEP_FORCES = (0.5, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 8.0)
QUICK_SWEEP_FORCES = (1.0, 3.0, 6.0)
FEEDBACK_BASE = 4.0  # the greatest fixed force that fails for 0.9 kg (it creeps, then drops)
FEEDBACK_GAINS = (0.0, 5.0, 10.0, 20.0, 40.0)


def _trial(args: tuple) -> dict:
    """One episode; returns the per-step estimates and the outcome."""
    import torch
    from tensordict.nn import TensorDictSequential
    from torchrl.envs import TransformedEnv

    from envs.shadow_hand.env import make_env
    from envs.shadow_hand.sensors import TactileSensorConfig
    from torchrl_energy.baselines import FeedbackCtrl
    from torchrl_energy.motion import MotionPolicy, NominalMotion
    from torchrl_energy.transforms import EnergyAbstraction

    torch.set_num_threads(1)
    mass, motion, force, duration, noisy, gain = args
    sensor = TactileSensorConfig.realistic() if noisy else None
    env = TransformedEnv(
        make_env(mass=mass, motion=motion, duration=duration, sensor=sensor, seed=0),
        EnergyAbstraction(),
    )
    policy = MotionPolicy(NominalMotion(motion), env.base_env.control_period, grasp_force=force)
    if gain is not None:
        policy = TensorDictSequential(policy, FeedbackCtrl(FEEDBACK_BASE, gain))
    steps = int(round(duration / env.base_env.control_period))
    r = env.rollout(steps, policy, break_when_any_done=True)
    nxt = r["next"]
    valid = nxt["energy", "valid"].squeeze(-1)
    m = nxt["energy", "mass"].squeeze(-1)[valid].double()
    err = (m - mass).abs() / mass
    return {
        "mass": mass,
        "motion": motion,
        "force": force,
        "noisy": noisy,
        "gain": gain,
        "grasp_duration": float(nxt["privileged", "grasp_duration"][-1]),
        "held": not bool(nxt["terminated"].any()),
        "max_slip_mm": float(nxt["privileged", "slip"].max()),
        "valid_steps": int(valid.sum()),
        "steps": int(r.shape[0]),
        "median_mass": float(m.median()) if len(m) else None,
        "reference_mass": float(nxt["energy", "mass_reference"][-1]),
        "median_err": float(err.median()) if len(err) else 1.0,
        "mean_force": float(r["action"][:, 6].mean()),
        "trace_mass": [
            float(x) if v else None
            for x, v in zip(nxt["energy", "mass"].squeeze(-1), valid, strict=True)
        ],
    }


def _spearman(x: list[float], y: list[float]) -> float:
    import torch

    def ranks(v):
        t = torch.tensor(v, dtype=torch.float64)
        order = t.argsort()
        r = torch.empty_like(t)
        r[order] = torch.arange(len(v), dtype=torch.float64)
        # average ranks of ties
        for val in t.unique():
            idx = (t == val).nonzero().squeeze(-1)
            r[idx] = r[idx].mean()
        return r

    rx, ry = ranks(x), ranks(y)
    rx, ry = rx - rx.mean(), ry - ry.mean()
    return float((rx * ry).sum() / (rx.norm() * ry.norm()))


def _plot(pairs: list[dict], sweep: list[dict], path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a0, a1) = plt.subplots(1, 2, figsize=(11, 4.2))
    colors = {"z_lift": "tab:blue", "xz_circle": "tab:orange", "y_rotate": "tab:green"}
    for p in pairs:
        tr = [(i * 0.1, v) for i, v in enumerate(p["ideal"]["trace_mass"]) if v is not None]
        if tr:
            t, v = zip(*tr, strict=True)
            a0.plot(t, [x / p["mass"] for x in v], ".", ms=2, color=colors[p["motion"]], alpha=0.5)
    a0.axhline(1.0, color="k", lw=0.8)
    a0.set_ylim(0, 2)
    a0.set_xlabel("time (s)")
    a0.set_ylabel("m~ / m (valid steps)")
    a0.set_title("Tactile mass estimate at a holding force (9 pairs)")
    for held, marker in ((True, "o"), (False, "x")):
        s = [t for t in sweep if t["held"] == held]
        a1.scatter([t["max_slip_mm"] for t in s], [t["median_err"] for t in s], marker=marker,
                   label="held 25 s" if held else "lost")  # fmt: skip
    a1.set_xscale("symlog", linthresh=1.0)
    a1.set_xlabel("max slip (mm)")
    a1.set_ylabel("median |m~ - m| / m")
    a1.set_title("Fixed-force sweep: estimate error vs slip")
    a1.legend()
    for ax in (a0, a1):
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="short trials, coarse sweep")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", default="benchmarks/out")
    args = parser.parse_args(argv)
    duration = 5.0 if args.quick else 25.0
    forces = QUICK_SWEEP_FORCES if args.quick else SWEEP_FORCES
    os.makedirs(args.out, exist_ok=True)
    start = time.time()

    pair_jobs = [
        (m, mo, HOLD_FORCE[m], duration, noisy, None)
        for m in MASSES
        for mo in MOTIONS
        for noisy in (False, True)
    ]
    sweep_jobs = [
        (m, mo, f, duration, False, None) for m in MASSES for mo in MOTIONS for f in forces
    ]
    fb_jobs = [(0.9, mo, 0.0, duration, False, g) for mo in MOTIONS for g in FEEDBACK_GAINS]
    with ProcessPoolExecutor(max_workers=args.workers) as pool:
        results = list(pool.map(_trial, pair_jobs + sweep_jobs + fb_jobs))
    n1, n2 = len(pair_jobs), len(pair_jobs) + len(sweep_jobs)
    pair_runs, sweep, feedback = results[:n1], results[n1:n2], results[n2:]

    pairs = []
    for m in MASSES:
        for mo in MOTIONS:
            ideal, noisy = (
                next(
                    r for r in pair_runs if r["mass"] == m and r["motion"] == mo and r["noisy"] == n
                )
                for n in (False, True)
            )

            def rel(r, key="median_mass", m=m):
                return None if r[key] is None else round(abs(r[key] - m) / m, 4)

            pairs.append(
                {
                    "mass": m,
                    "motion": mo,
                    "force": HOLD_FORCE[m],
                    "rel_err": rel(ideal),
                    "rel_err_noisy": rel(noisy),
                    "reference_rel_err": rel(ideal, "reference_mass"),
                    "reference_rel_err_noisy": rel(noisy, "reference_mass"),
                    "valid_fraction": round(ideal["valid_steps"] / ideal["steps"], 3),
                    "held": ideal["held"] and noisy["held"],
                    "ideal": ideal,
                }
            )
    corr = _spearman([t["median_err"] for t in sweep], [t["max_slip_mm"] for t in sweep])
    held_err = [t["median_err"] for t in sweep if t["held"]]
    lost_err = [t["median_err"] for t in sweep if not t["held"]]

    lines = [
        "| mass (kg) | motion | F* (N) | rel. err (ideal) | rel. err (noisy) | "
        "reference err (ideal / noisy) | valid steps |",
        "|---|---|---|---|---|---|---|",
    ]
    for p in pairs:
        lines.append(
            f"| {p['mass']:g} | {p['motion']} | {p['force']:g} | {p['rel_err']} | "
            f"{p['rel_err_noisy']} | {p['reference_rel_err']} / {p['reference_rel_err_noisy']} | "
            f"{p['valid_fraction']:.0%} |"
        )
    lines += ["", "| motion | " + " | ".join(f"K = {g:g}" for g in FEEDBACK_GAINS) + " |"]
    lines.append("|---|" + "---|" * len(FEEDBACK_GAINS))
    for mo in MOTIONS:
        row = [r for r in feedback if r["motion"] == mo]
        lines.append(
            f"| {mo} | "
            + " | ".join(f"{r['grasp_duration']:.1f} s ({r['mean_force']:.1f} N)" for r in row)
            + " |"
        )
    with open(os.path.join(args.out, "mass_estimate.md"), "w") as fh:
        fh.write("\n".join(lines) + "\n")
    for r in sweep + feedback + [r for r in pair_runs if r["noisy"]]:
        r.pop("trace_mass")  # per-step traces are kept for the ideal holding trials only
    with open(os.path.join(args.out, "mass_estimate.json"), "w") as fh:
        json.dump({"pairs": pairs, "sweep": sweep, "feedback": feedback}, fh, indent=1)
    _plot(pairs, sweep, os.path.join(args.out, "mass_estimate.png"))
    print("\n".join(lines))
    summary = {
        "pairs": [{k: p[k] for k in ("mass", "motion", "rel_err", "rel_err_noisy")} for p in pairs],
        "slip_error_rank_corr": round(corr, 3),
        "median_err_held": round(sorted(held_err)[len(held_err) // 2], 4) if held_err else None,
        "median_err_lost": round(sorted(lost_err)[len(lost_err) // 2], 4) if lost_err else None,
        "feedback": [
            {k: r[k] for k in ("motion", "gain", "grasp_duration", "mean_force")} for r in feedback
        ],
        "duration_s": duration,
        "wall_s": round(time.time() - start, 1),
    }
    print(json.dumps(summary))
    return summary


if __name__ == "__main__":
    main()
