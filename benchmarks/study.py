"""The paper's simulation study (Fig. 5): 3 masses x 3 motions x N learn-from-scratch runs.

Runs ``torchrl-energy sweep task=<the 9 tasks> seed=0..N-1 method=energy_tactile`` (parallel over
``--jobs`` with joblib; a cluster with ``--launcher submitit_slurm``) into ``--out``, then
summarises every pair from the run directories: runs that reached a 25 s grasp, median interaction
time to the first one (a run that never got there counts as infinite), median final mass-estimate
error and final force. Finished runs are skipped: rerunning resumes the study, and ``--seeds``
can grow it. ``--summarize-only`` regenerates the table from existing run directories.

    python benchmarks/study.py [--seeds 20] [--quick] [--summarize-only]

Writes ``study.md``, ``study.json`` and ``study.png`` (the three Fig. 5 panels) to ``--out``; the
last output line is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

TASKS = [f"{m}_{g}g" for g in (100, 500, 900) for m in ("zlift", "xzcircle", "yrotate")]
TARGET = 25.0


def summarize_runs(out: str, seeds: int, method: str = "energy_tactile") -> list[dict]:
    """Per-pair summary of the run directories ``<out>/<task>_<method>_seed<k>``."""
    pairs = []
    for task in TASKS:
        times, errs, forces, found = [], [], [], 0
        for seed in range(seeds):
            path = os.path.join(out, f"{task}_{method}_seed{seed}", "metrics.jsonl")
            if not os.path.exists(path):
                continue
            rows = [json.loads(line) for line in open(path) if line.strip()]
            if not rows:
                continue
            found += 1
            first = next(
                (r["interaction_time"] for r in rows if r["grasp_duration"] >= TARGET - 1e-6),
                math.inf,
            )
            times.append(first)
            if rows[-1]["mass_rel_err"] is not None:
                errs.append(rows[-1]["mass_rel_err"])
            forces.append(rows[-1]["mean_force"])
        if not found:
            continue
        med = statistics.median(times)
        pairs.append(
            {
                "task": task,
                "runs": found,
                "reached_25s": sum(t < math.inf for t in times),
                "median_time_to_25s": None if math.isinf(med) else round(med, 1),
                "median_final_mass_rel_err": round(statistics.median(errs), 4) if errs else None,
                "median_final_force": round(statistics.median(forces), 2),
            }
        )
    return pairs


def plot_study(out: str, seeds: int, path: str, method: str = "energy_tactile") -> None:
    """The paper's Fig. 5 panels: per pair the median over seeds (and IQR) of grasp duration,
    mass estimate / true mass and force vs trial, against the median interaction time."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2))
    colors = {"100g": "tab:green", "500g": "tab:orange", "900g": "tab:red"}
    styles = {"zlift": "-", "xzcircle": "--", "yrotate": ":"}
    keys = (("grasp_duration", "grasp duration (s)"), ("mass_ratio", "mass estimate / true"),
            ("mean_force", "mean grasp force F* (N)"))  # fmt: skip
    for task in TASKS:
        runs = []
        for seed in range(seeds):
            path_m = os.path.join(out, f"{task}_{method}_seed{seed}", "metrics.jsonl")
            if os.path.exists(path_m):
                rows = [json.loads(line) for line in open(path_m) if line.strip()]
                if rows:
                    runs.append(rows)
        if not runs:
            continue
        n = max(len(r) for r in runs)

        # runs stop early once they hold: carry their last trial forward
        def value(r, i, key):
            x = r[min(i, len(r) - 1)]
            if key == "mass_ratio":
                return (
                    np.nan
                    if not x["mass_estimate_final"]
                    else x["mass_estimate_final"] / x["true_mass"]
                )
            return x[key]

        t = np.median([[value(r, i, "interaction_time") for i in range(n)] for r in runs], 0)
        motion, mass = task.split("_")
        for ax, (key, label) in zip(axes, keys, strict=True):
            v = np.array([[value(r, i, key) for i in range(n)] for r in runs], dtype=float)
            q1, med, q3 = np.nanpercentile(v, [25, 50, 75], axis=0)
            ax.plot(t, med, styles[motion], color=colors[mass], label=task)
            ax.fill_between(t, q1, q3, color=colors[mass], alpha=0.08)
            ax.set_xlabel("interaction time (s)")
            ax.set_ylabel(label)
            ax.grid(alpha=0.3)
    axes[0].axhline(TARGET, color="k", lw=0.8)
    axes[1].axhline(1.0, color="k", lw=0.8)
    axes[1].set_ylim(0.5, 1.5)
    axes[2].legend(fontsize=7, ncol=3)
    fig.suptitle(f"Learning from scratch, {seeds} runs per pair (median, IQR)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def table(pairs: list[dict]) -> str:
    lines = [
        "| pair | runs | reached 25 s | median time to 25 s (s) | final mass error "
        "| final force (N) |",
        "|---|---|---|---|---|---|",
    ]
    for p in pairs:
        t = "never" if p["median_time_to_25s"] is None else f"{p['median_time_to_25s']:.1f}"
        e = (
            "-"
            if p["median_final_mass_rel_err"] is None
            else f"{p['median_final_mass_rel_err']:.1%}"
        )
        lines.append(
            f"| {p['task']} | {p['runs']} | {p['reached_25s']} | {t} | {e} | "
            f"{p['median_final_force']:.2f} |"
        )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=None, help="runs per pair (default 20)")
    ap.add_argument("--quick", action="store_true", help="1 seed, 6 trials")
    ap.add_argument("--trials", type=int, default=None)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--launcher", default="joblib", help="hydra launcher: joblib, submitit_slurm")
    ap.add_argument("--out", default="benchmarks/out/study")
    ap.add_argument("--summarize-only", action="store_true")
    args = ap.parse_args(argv)
    seeds = args.seeds or (1 if args.quick else 20)
    trials = args.trials or (6 if args.quick else 10)
    start = time.time()
    if not args.summarize_only:
        cmd = [sys.executable, "-m", "torchrl_energy.cli", "sweep", f"task={','.join(TASKS)}",
               f"seed={','.join(str(s) for s in range(seeds))}", "method=energy_tactile",
               f"loop.trials={trials}", f"out_dir={args.out}", "log.rerun=false",
               "log.progress=false", f"hydra/launcher={args.launcher}"]  # fmt: skip
        if args.launcher == "joblib":
            cmd.append(f"hydra.launcher.n_jobs={args.jobs}")
        print(" ".join(cmd[2:]), flush=True)
        subprocess.run(cmd, check=True, env=dict(os.environ, MUJOCO_GL="disable"))
    pairs = summarize_runs(args.out, seeds)
    md = table(pairs)
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, "study.md"), "w") as fh:
        fh.write(md)
    plot_study(args.out, seeds, os.path.join(args.out, "study.png"))
    ok_time = sum(
        p["median_time_to_25s"] is not None and p["median_time_to_25s"] <= 120 for p in pairs
    )
    ok_mass = sum(
        p["median_final_mass_rel_err"] is not None and p["median_final_mass_rel_err"] <= 0.15
        for p in pairs
    )
    summary = {
        "pairs": pairs,
        "seeds": seeds,
        "pairs_within_120s": ok_time,
        "pairs_mass_within_15pct": ok_mass,
        "wall_s": round(time.time() - start, 1),
    }
    with open(os.path.join(args.out, "study.json"), "w") as fh:
        json.dump(summary, fh, indent=1)
    print(md)
    print(json.dumps(summary))
    return summary


if __name__ == "__main__":
    main()
