"""Method comparison on 0.9 kg (the paper's Fig. 4), from one ``torchrl-energy sweep`` command.

Runs (or, with ``--summarize-only``, just reads) the sweep

    torchrl-energy sweep task=zlift_900g,xzcircle_900g,yrotate_900g seed=0,1,2 \\
        method=energy_tactile,energy_observed,object_observed,interaction_observed,fixed_force,\\
feedback_ctrl_k0,feedback_ctrl_k5,feedback_ctrl_k10,feedback_ctrl_k20,feedback_ctrl_k40 \\
        loop.trials=10 loop.success_trials=0 out_dir=benchmarks/out/comparison

and tabulates per method and motion the final grasp duration (mean of each run's last 3 trials,
median over seeds) and the interaction time to the first 25 s grasp. Every run uses its whole
budget (``loop.success_trials=0``): stopping after 3 successes would make "final" mean "the first
3 successes in a row" for the methods that get there and hide what their controllers do next, so
all methods are compared at the same point, trials 8-10. Finished runs are skipped, so
rerunning resumes. ``--quick``: one seed, 6 trials.

The last line of output is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time

METHODS = (
    "energy_tactile,energy_observed,object_observed,interaction_observed,fixed_force,"
    "feedback_ctrl_k0,feedback_ctrl_k5,feedback_ctrl_k10,feedback_ctrl_k20,feedback_ctrl_k40"
)
TASKS = {"z_lift": "zlift_900g", "xz_circle": "xzcircle_900g", "y_rotate": "yrotate_900g"}


def _tail_mean(rows: list[dict], key: str) -> float:
    """Mean of ``key`` over a run's last 3 trials (its "final" value)."""
    tail = rows[-3:]
    return sum(r[key] for r in tail) / len(tail)


def _final(rows: list[dict]) -> float:
    return _tail_mean(rows, "grasp_duration")


def _final_force(rows: list[dict]) -> float:
    return _tail_mean(rows, "mean_force")


def _learned_lost(rows: list[dict], target: float) -> tuple[int, int]:
    """(learned trials, those that ended before ``target`` s: the object was lost)."""
    learned = [r for r in rows if r.get("policy") == "learned"]
    return len(learned), sum(r["grasp_duration"] < target - 1e-6 for r in learned)


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true")
    p.add_argument("--summarize-only", action="store_true")
    p.add_argument("--out", default="benchmarks/out/comparison")
    p.add_argument("--jobs", type=int, default=2)
    args = p.parse_args(argv)
    seeds = "0" if args.quick else "0,1,2"
    trials = 6 if args.quick else 10
    start = time.time()
    if not args.summarize_only:
        cmd = [sys.executable, "-m", "torchrl_energy.cli", "sweep",
               f"task={','.join(TASKS.values())}", f"method={METHODS}", f"seed={seeds}",
               f"loop.trials={trials}", "loop.success_trials=0", f"out_dir={args.out}",
               "log.rerun=false",
               "log.progress=false", f"hydra.launcher.n_jobs={args.jobs}"]  # fmt: skip
        print(" ".join(cmd[2:]), flush=True)
        env = dict(os.environ, MUJOCO_GL="disable")
        subprocess.run(cmd, check=True, env=env)
    table = {}
    for motion, task in TASKS.items():
        for method in METHODS.split(","):
            finals, firsts, forces = [], [], []
            for seed in seeds.split(","):
                path = os.path.join(args.out, f"{task}_{method}_seed{seed}", "metrics.jsonl")
                if not os.path.exists(path):
                    continue
                rows = [json.loads(line) for line in open(path) if line.strip()]
                finals.append(_final(rows))
                forces.append(_final_force(rows))
                first = next(
                    (r["interaction_time"] for r in rows if r["grasp_duration"] >= 25.0 - 1e-6),
                    None,
                )
                firsts.append(first)
            if finals:
                table.setdefault(method, {})[motion] = {
                    "final_grasp_duration": round(statistics.median(finals), 2),
                    "final_force": round(statistics.median(forces), 2),
                    "first_25s": [f for f in firsts],
                    "seeds": len(finals),
                }
    lines = ["| method | " + " | ".join(TASKS) + " |", "|---|" + "---|" * len(TASKS)]
    for method, row in table.items():
        cells = [f"{row[m]['final_grasp_duration']:.1f} s" if m in row else "-" for m in TASKS]
        lines.append(f"| {method} | " + " | ".join(cells) + " |")
    print("\n".join(lines))
    ours = table.get("energy_tactile", {})
    upper = table.get("interaction_observed", {})
    fb = [table[k] for k in table if k.startswith("feedback_ctrl")]
    checks = {}
    for m in TASKS:
        if m in ours and m in upper:
            best_fb = max((f[m]["final_grasp_duration"] for f in fb if m in f), default=0.0)
            obj = table.get("object_observed", {}).get(m, {}).get("final_grasp_duration", 0.0)
            o = ours[m]["final_grasp_duration"]
            checks[m] = {
                "vs_interaction_observed": round(
                    o / max(upper[m]["final_grasp_duration"], 1e-9), 3
                ),
                "beats_best_feedback": o > best_fb,
                "beats_object_observed": o > obj,
            }
    summary = {"table": table, "checks": checks, "wall_s": round(time.time() - start, 1)}
    with open(os.path.join(args.out, "comparison.md"), "w") as fh:
        fh.write("\n".join(lines) + "\n")
    print(json.dumps(summary))
    return summary


if __name__ == "__main__":
    main()
