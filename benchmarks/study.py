"""The paper's simulation study (Fig. 5): 3 masses x 3 motions x N learn-from-scratch runs.

Runs ``torchrl-energy sweep task=<the 9 tasks> seed=0..N-1 method=energy_tactile loop.trials=10
loop.success_trials=0`` (parallel over ``--jobs`` with joblib; a cluster with ``--launcher
submitit_slurm``) into ``--out``, then summarises every pair from the run directories: runs that
reached a 25 s grasp, median interaction time to the first one (a run that never got there counts
as infinite), median final mass-estimate error and final force. Every run uses its whole trial
budget: "final" is the end of the budget, not the first 3 successes in a row (the learned force
keeps settling after those). Finished runs are skipped: rerunning resumes the study, and
``--seeds`` can grow it. ``--summarize-only`` regenerates the table from existing run directories.
Recipe overrides after the options apply to every run (a study of another model setting, with its
own ``--out``).

    python benchmarks/study.py [--seeds 20] [--quick] [--summarize-only] [KEY=VALUE ...]

Writes ``study.md``, ``study.json`` and ``study.png`` (the three Fig. 5 panels) to ``--out``; the
last output line is one JSON object.
"""

from __future__ import annotations

import argparse
import glob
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


def load_runs(out: str, seeds: int, method: str = "energy_tactile") -> dict[str, list[list[dict]]]:
    """Per pair, the metrics rows of each run directory ``<out>/<task>_<method>_seed<k>``."""
    runs: dict[str, list[list[dict]]] = {}
    for task in TASKS:
        for seed in range(seeds):
            path = os.path.join(out, f"{task}_{method}_seed{seed}", "metrics.jsonl")
            if not os.path.exists(os.path.join(os.path.dirname(path), "done")):
                continue  # unfinished: its rows are not a whole run yet
            rows = [json.loads(line) for line in open(path) if line.strip()]
            if rows:
                runs.setdefault(task, []).append(rows)
    return runs


def planner_settings(out: str, method: str = "energy_tactile") -> dict | None:
    """The planner settings the study's runs under ``out`` ran with (from their saved configs;
    None if they differ or none is found)."""
    import yaml

    keys = ("method", "candidates", "elites", "iterations", "particles", "horizon")
    found = set()
    for task in TASKS:
        for path in sorted(glob.glob(os.path.join(out, f"{task}_{method}_seed*", "config.yaml"))):
            with open(path) as fh:
                planner = (yaml.safe_load(fh) or {}).get("planner") or {}
            found.add(tuple(planner.get(k) for k in keys))
    return dict(zip(keys, found.pop(), strict=True)) if len(found) == 1 else None


def first_target(rows: list[dict]) -> float:
    """Interaction time at the end of the first trial that held the target (inf: never)."""
    return next(
        (r["interaction_time"] for r in rows if r["grasp_duration"] >= TARGET - 1e-6), math.inf
    )


def summarize(runs: dict[str, list[list[dict]]]) -> list[dict]:
    """Per pair: runs, runs that reached a 25 s grasp, median interaction time to the first one
    (a run that never got there counts as infinite), median final mass error and force."""
    pairs = []
    for task in TASKS:
        if task not in runs:
            continue
        times = [first_target(rows) for rows in runs[task]]
        errs = [rows[-1]["mass_rel_err"] for rows in runs[task]
                if rows[-1]["mass_rel_err"] is not None]  # fmt: skip
        forces = [rows[-1]["mean_force"] for rows in runs[task]]
        med = statistics.median(times)
        pairs.append(
            {
                "task": task,
                "runs": len(times),
                "reached_25s": sum(t < math.inf for t in times),
                "median_time_to_25s": None if math.isinf(med) else round(med, 1),
                "median_final_mass_rel_err": round(statistics.median(errs), 4) if errs else None,
                "median_final_force": round(statistics.median(forces), 2),
                "final_force_iqr": [round(float(x), 2) for x in _quartiles(forces)],
            }
        )
    return pairs


def summarize_runs(out: str, seeds: int, method: str = "energy_tactile") -> list[dict]:
    """:func:`summarize` of the run directories under ``out``."""
    return summarize(load_runs(out, seeds, method))


def _quartiles(values: list[float]) -> tuple[float, float]:
    import numpy as np

    return tuple(np.percentile(values, [25, 75]))


def _curves(runs: list[list[dict]], key: str):
    """(median interaction time per trial, q1, median, q3 of ``key``) over runs; runs that
    stopped early (they held) carry their last trial forward."""
    import numpy as np

    n = max(len(r) for r in runs)

    def value(r, i, k):
        x = r[min(i, len(r) - 1)]
        if k == "mass_ratio":
            return np.nan if not x["mass_estimate_final"] else x["mass_estimate_final"] / x[
                "true_mass"]  # fmt: skip
        return x[k]

    t = np.median([[value(r, i, "interaction_time") for i in range(n)] for r in runs], 0)
    v = np.array([[value(r, i, key) for i in range(n)] for r in runs], dtype=float)
    q1, med, q3 = np.nanpercentile(v, [25, 50, 75], axis=0)
    return t, q1, med, q3


COLORS = {"100g": "tab:green", "500g": "tab:orange", "900g": "tab:red"}
STYLES = {"zlift": "-", "xzcircle": "--", "yrotate": ":"}


def plot_study(runs: dict[str, list[list[dict]]], path: str) -> None:
    """The paper's Fig. 5 panels: per pair the median over seeds (and IQR) of grasp duration,
    mass estimate / true mass and force vs trial, against the median interaction time."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2))
    keys = (("grasp_duration", "grasp duration (s)"), ("mass_ratio", "mass estimate / true"),
            ("mean_force", "mean grasp force F* (N)"))  # fmt: skip
    seeds = max((len(r) for r in runs.values()), default=0)
    for task, task_runs in runs.items():
        motion, mass = task.split("_")
        for ax, (key, label) in zip(axes, keys, strict=True):
            t, q1, med, q3 = _curves(task_runs, key)
            ax.plot(t, med, STYLES[motion], color=COLORS[mass], label=task)
            ax.fill_between(t, q1, q3, color=COLORS[mass], alpha=0.08)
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


def plot_pairs(runs: dict[str, list[list[dict]]], path: str) -> None:
    """One panel per pair (3 masses x 3 motions): grasp duration vs interaction time, median and
    IQR band over the runs, with every run's curve faint behind."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(3, 3, figsize=(13, 10), sharex=True, sharey=True)
    for i, mass in enumerate(("100g", "500g", "900g")):
        for j, motion in enumerate(("zlift", "xzcircle", "yrotate")):
            ax, task = axes[i, j], f"{motion}_{mass}"
            ax.set_title(task, fontsize=10)
            ax.axhline(TARGET, color="k", lw=0.8)
            ax.axvline(120, color="gray", lw=0.8, ls="--")
            ax.grid(alpha=0.3)
            if task not in runs:
                ax.text(0.5, 0.5, "no runs", transform=ax.transAxes, ha="center")
                continue
            for rows in runs[task]:
                ax.plot([r["interaction_time"] for r in rows],
                        [r["grasp_duration"] for r in rows], color=COLORS[mass], alpha=0.12,
                        lw=0.8)  # fmt: skip
            t, q1, med, q3 = _curves(runs[task], "grasp_duration")
            ax.plot(t, med, color=COLORS[mass], lw=2)
            ax.fill_between(t, q1, q3, color=COLORS[mass], alpha=0.25)
            if i == 2:
                ax.set_xlabel("interaction time (s)")
            if j == 0:
                ax.set_ylabel("grasp duration (s)")
    fig.suptitle("Grasp duration per trial vs interaction time (median, IQR; faint: each run; "
                 "dashed: 120 s)")  # fmt: skip
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def plot_forces(runs: dict[str, list[list[dict]]], path: str, least: dict | None = None) -> None:
    """Learned force by condition: per pair the final trial's mean F* over runs (box), with the
    least fixed force that holds the pair (``least``: task -> N, from fixed_force.py)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tasks = [t for t in TASKS if t in runs]
    fig, ax = plt.subplots(figsize=(10, 4))
    data = [[rows[-1]["mean_force"] for rows in runs[t]] for t in tasks]
    box = ax.boxplot(data, patch_artist=True)
    ax.set_xticks(range(1, len(tasks) + 1), tasks, rotation=30, fontsize=8)
    for patch, t in zip(box["boxes"], tasks, strict=True):
        patch.set_facecolor(COLORS[t.split("_")[1]])
        patch.set_alpha(0.5)
    if least:
        xs = [i + 1 for i, t in enumerate(tasks) if t in least]
        ax.scatter(xs, [least[t] for t in tasks if t in least], marker="_", s=400, color="k",
                   label="least fixed force that holds 25 s")  # fmt: skip
        ax.legend(fontsize=8)
    ax.set_ylabel("learned F*, final trial (N)")
    ax.grid(alpha=0.3, axis="y")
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
    ap.add_argument("overrides", nargs="*", metavar="KEY=VALUE",
                    help="recipe overrides for every run: model.num_features=512")  # fmt: skip
    args = ap.parse_args(argv)
    bad = [o for o in args.overrides if "=" not in o or o.startswith(("task=", "seed="))]
    if bad:
        ap.error(f"overrides must be KEY=VALUE and leave task and seed to the study, got {bad}")
    seeds = args.seeds or (1 if args.quick else 20)
    trials = args.trials or (6 if args.quick else 10)
    start = time.time()
    if not args.summarize_only:
        cmd = [sys.executable, "-m", "torchrl_energy.cli", "sweep", f"task={','.join(TASKS)}",
               f"seed={','.join(str(s) for s in range(seeds))}", "method=energy_tactile",
               f"loop.trials={trials}", "loop.success_trials=0", f"out_dir={args.out}",
               "log.rerun=false", "log.progress=false", f"hydra/launcher={args.launcher}",
               *args.overrides]  # fmt: skip
        if args.launcher == "joblib":
            cmd.append(f"hydra.launcher.n_jobs={args.jobs}")
        print(" ".join(cmd[2:]), flush=True)
        subprocess.run(cmd, check=True, env=dict(os.environ, MUJOCO_GL="disable"))
    runs = load_runs(args.out, seeds)
    pairs = summarize(runs)
    md = table(pairs)
    os.makedirs(args.out, exist_ok=True)
    with open(os.path.join(args.out, "study.md"), "w") as fh:
        fh.write(md)
    plot_study(runs, os.path.join(args.out, "study.png"))
    plot_pairs(runs, os.path.join(args.out, "study_pairs.png"))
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
