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

``--tier dynamic`` runs the same comparison on the dynamic tier (``recipes/task/dyn_*.yaml``, 17
pairs) over 5 seeds into ``benchmarks/out/dynamic_comparison``: the four learning methods, the
Feedback-Ctrl gain that did best on the default tier (K = 20), the tier's best single fixed
force (``method=fixed_force_14n``, 14 N: the force of the 1 N grid that maximises the mean grasp
duration over the pairs in ``benchmarks/fixed_force.py --tier dynamic``) and Energy-Tactile with
the dissipated work in its state and cost (``method=energy_tactile_slip``, which runs on the taxel
env, ``env=sim_taxels``: the same physics, a sensor that also reports slip velocity). It runs
one ``torchrl-energy sweep`` per seed, in turn, over the pairs and methods that still have a run
to do (every pair and method of seed 0 first), the pairs with the largest least holding force
first, so a sweep stopped part-way leaves whole seeds and a rerun starts where it stopped. Per
pair and method it
reports the final grasp duration, the slip (privileged, evaluation only: the largest displacement
of the object in the hand per trial), the final force over the pair's least holding force, the
learned trials that lost the object and the interaction time to the first 25 s grasp.
``--quick``: seed 0, three pairs, Energy-Tactile and the fixed force, 4 trials.

The last line of output is one JSON object.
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

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))
from torchrl_energy.config import LEARNING_METHODS  # noqa: E402

METHODS = (
    "energy_tactile,energy_observed,object_observed,interaction_observed,fixed_force,"
    "feedback_ctrl_k0,feedback_ctrl_k5,feedback_ctrl_k10,feedback_ctrl_k20,feedback_ctrl_k40"
)
TASKS = {"z_lift": "zlift_900g", "xz_circle": "xzcircle_900g", "y_rotate": "yrotate_900g"}

# The dynamic tier: its 17 pairs, the largest least holding force first (fixed-force analysis).
DYN_TASKS = (
    "dyn_xzcircle_900g_mu05", "dyn_zlift_900g_mu05", "dyn_hammer_xzcircle", "dyn_xzcircle_900g",
    "dyn_mixed_900g", "dyn_xzcircle_500g_mu05", "dyn_zlift_500g_mu05", "dyn_zlift_900g",
    "dyn_xzcircle_500g", "dyn_prism_xzcircle", "dyn_prism_zlift", "dyn_zlift_500g",
    "dyn_hammer_zlift", "dyn_xzcircle_100g_mu05", "dyn_zlift_100g_mu05", "dyn_xzcircle_100g",
    "dyn_zlift_100g",
)  # fmt: skip
DYN_METHODS = (
    "energy_tactile,interaction_observed,energy_observed,object_observed,feedback_ctrl_k20,"
    "fixed_force_14n,energy_tactile_slip"
)
# the learning methods of the comparison: the paper's four and Energy-Tactile with the dissipated
# work (``method=energy_tactile_slip``, on the taxel env: the same physics, its sensor adds slip)
DYN_LEARNING = (*LEARNING_METHODS, "energy_tactile_slip")
DYN_SEEDS = "0,1,2,3,4"
DYN_OUT = "benchmarks/out/dynamic_comparison"
TARGET = 25.0
SLIP_TIE_FLOOR_MM = 1.0  # "one slips >= 2x another" counts only when the larger slip is >= this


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


def load_tier_runs(out: str, tasks, methods, seeds) -> dict[str, dict[str, list[list[dict]]]]:
    """``{method: {task: [rows of each seed's run]}}`` from ``<out>/<task>_<method>_seed<k>``."""
    runs: dict[str, dict[str, list[list[dict]]]] = {}
    for method in methods:
        for task in tasks:
            for seed in seeds:
                path = os.path.join(out, f"{task}_{method}_seed{seed}", "metrics.jsonl")
                if not os.path.exists(os.path.join(os.path.dirname(path), "done")):
                    continue  # unfinished: its rows are not a whole run yet
                rows = [json.loads(line) for line in open(path) if line.strip()]
                if rows:
                    runs.setdefault(method, {}).setdefault(task, []).append(rows)
    return runs


def pending(out: str, tasks, methods, seed) -> list[tuple[str, str]]:
    """The (task, method) runs of ``seed`` without a finished run in ``out`` (its ``done``)."""
    return [(t, m) for t in tasks for m in methods
            if not os.path.exists(os.path.join(out, f"{t}_{m}_seed{seed}", "done"))]  # fmt: skip


def _first_25s(rows: list[dict]) -> float:
    return next(
        (r["interaction_time"] for r in rows if r["grasp_duration"] >= TARGET - 1e-6), math.inf
    )


def _median_or_none(xs: list[float]) -> float | None:
    m = statistics.median(xs) if xs else math.inf
    return None if math.isinf(m) else round(m, 2)


def dynamic_summary(runs: dict, least_hold: dict[str, float | None]) -> dict:
    """Per pair and method of the dynamic tier, the comparison's measures (medians over seeds).

    ``final_grasp_duration``, ``final_slip_mm`` and ``final_force``: the mean of a run's last 3
    trials; ``force_over_least``: ``final_force`` / the pair's least holding force (fixed-force
    analysis); ``slip_per_trial``: per trial index, the median over seeds of the trial's largest
    slip (mm); ``learned_lost``: learned trials that ended before 25 s, summed over seeds, of how
    many; ``time_to_25s``: interaction time to the first 25 s grasp (a run without one counts as
    never; null when the median never got there) and ``reached``, the runs that got there.

    ``separated``: the pairs on which the paper's four learning methods do not all tie, i.e. one
    ends >= 1 s shorter than another (one below 25 s) or one slips >= 2x another (the larger
    >= 1 mm). The rule was fixed before the tier ran; Energy-Tactile+Slip is reported beside it.
    """
    pairs: dict[str, dict] = {}
    for method, by_task in runs.items():
        for task, rs in by_task.items():
            finals = [_final(r) for r in rs]
            slips = [
                _tail_mean(r, "max_slip_mm") for r in rs if r[-1].get("max_slip_mm") is not None
            ]
            forces = [_final_force(r) for r in rs]
            counts = [_learned_lost(r, TARGET) for r in rs]
            firsts = [_first_25s(r) for r in rs]
            n_trials = max(len(r) for r in rs)
            per_trial = []
            for k in range(n_trials):
                xs = [
                    r[k]["max_slip_mm"]
                    for r in rs
                    if len(r) > k and r[k].get("max_slip_mm") is not None
                ]
                per_trial.append(round(statistics.median(xs), 2) if xs else None)
            least = least_hold.get(task)
            force = statistics.median(forces)
            pairs.setdefault(task, {})[method] = {
                "seeds": len(rs),
                "final_grasp_duration": round(statistics.median(finals), 2),
                "final_slip_mm": round(statistics.median(slips), 2) if slips else None,
                "slip_per_trial": per_trial,
                "final_force": round(force, 2),
                "force_over_least": round(force / least, 2) if least else None,
                "learned_lost": [sum(c[1] for c in counts), sum(c[0] for c in counts)],
                "time_to_25s": _median_or_none(firsts),
                "reached": sum(not math.isinf(t) for t in firsts),
            }
    separated = []
    for task, by_method in pairs.items():
        learning = [v for m, v in by_method.items() if m in LEARNING_METHODS]
        if len(learning) < 2:
            continue
        d = [v["final_grasp_duration"] for v in learning]
        s = [v["final_slip_mm"] for v in learning if v["final_slip_mm"] is not None]
        if max(d) - min(d) >= 1.0 or (s and max(s) >= SLIP_TIE_FLOOR_MM and max(s) >= 2 * min(s)):
            separated.append(task)
    return {"pairs": pairs, "separated": sorted(separated)}


# the tactile learning methods, whose stored state is the energy state (with P^D for _slip)
LEAD_METHODS = ("energy_tactile", "energy_tactile_slip")


def run_signals(run_dir: str) -> list[dict] | None:
    """Per trial of a finished run, from its checkpoint: held, grasp duration, and per step the
    energy residual |e| (e = 1^T P^A - m_ref 1^T P~^R, m_ref the running mass reference before
    the step, 0 while there is none) and, where the state carries it, the dissipated work P^D:
    the trial records of ``fixed_force.lead_times``. None for a run whose state is not the
    energy state (the observed-state methods)."""
    from pathlib import Path

    import torch

    from torchrl_energy.loop import load_checkpoint
    from torchrl_energy.rl.distill import mass_reference
    from torchrl_energy.transforms import residual_vector

    ckpt = load_checkpoint(Path(run_dir) / "checkpoint.pt")
    data = None if ckpt is None else ckpt["data"]
    if data is None or ("next", "energy", "state") not in data.keys(True, True):
        return None
    period = float(ckpt["config"]["task"]["control_period"])
    trials, start = [], 0
    for row in ckpt["metrics"]:
        steps = int(round(row["duration"] / period))
        part = data[start : start + steps]
        start += steps
        state = part["next", "energy", "state"].double()
        ref = mass_reference(state, part["next", "energy", "valid"])
        e = (residual_vector(ref, state.shape[-1]) * state).sum(-1)
        has_ref = ref.squeeze(-1) > 0
        e = torch.where(has_ref, e, torch.zeros_like(e)).abs()
        # fixed_force.lead_times's convention: a lost trial lasted its steps (the loss happens
        # at the end of the last), where the loop's grasp_duration counts the steps before it
        held = bool(row["held"])
        trial = {"policy": row["policy"], "held": held, "force": row["mean_force"],
                 "grasp_duration": row["grasp_duration"] if held else steps * period,
                 "control_period": period, "residual": e.tolist(),
                 "has_reference": has_ref.long().tolist()}  # fmt: skip
        if state.shape[-1] == 11:
            trial["dissipation"] = state[:, 10].tolist()
        trials.append(trial)
    return trials


def dynamic_leads(out: str, tasks, seeds) -> dict:
    """Lead times before the losses of learned trials, per tactile method and signal, by the
    rule of ``fixed_force.lead_times`` applied to each run alone: the threshold is the 99th
    percentile of the signal over the run's held trials (what a deployed system has seen), a
    lead is counted for each learned trial lost after >= 5 s, ``false_alarms`` are the run's
    held trials with a step above it; ``*_after_warmup`` leaves the first 2 s of every trial
    out, ``*_fa10`` calibrates the threshold so that at most 10% of the run's held trials alarm.
    ``lead_share_0p5s``: the share of those lost trials warned >= 0.5 s ahead."""
    import fixed_force

    result: dict = {}
    for method in LEAD_METHODS:
        signals = ("residual", "dissipation") if method.endswith("_slip") else ("residual",)
        acc = {sig: {"lead_times": [], "lead_times_after_warmup": [], "lead_times_fa10": [],
                     "held_trials_with_alarm": [0, 0],
                     "held_trials_with_alarm_after_warmup": [0, 0],
                     "held_trials_with_alarm_fa10": [0, 0]}
               for sig in signals}  # fmt: skip
        runs = 0
        for task in tasks:
            for seed in seeds:
                run_dir = os.path.join(out, f"{task}_{method}_seed{seed}")
                trials = (run_signals(run_dir)
                          if os.path.exists(os.path.join(run_dir, "done")) else None)  # fmt: skip
                if not trials:
                    continue
                runs += 1
                # a lost random trial is no learned decision's outcome: left out
                trials = [t for t in trials if t["held"] or t["policy"] == "learned"]
                for sig in signals:
                    lead = fixed_force.lead_times(trials, sig)
                    for key, v in acc[sig].items():
                        if key.startswith("lead"):
                            v += lead[key]
                        else:
                            v[0] += lead[key][0]
                            v[1] += lead[key][1]
        result[method] = {"runs": runs}
        for sig, a in acc.items():

            def share(xs):
                return round(sum(x >= 0.5 for x in xs) / len(xs), 3) if xs else None

            result[method][sig] = {
                "lost_trials": len(a["lead_times"]),
                "lead_share_0p5s": share(a["lead_times"]),
                "lead_share_0p5s_after_warmup": share(a["lead_times_after_warmup"]),
                "lead_share_0p5s_fa10": share(a["lead_times_fa10"]),
                **a,
            }
    return result


def plot_dynamic(runs: dict, least_hold: dict, path: str, tasks=DYN_TASKS) -> None:
    """One panel per pair: F* of each trial (median over seeds) per method, the pair's least
    holding force (dashed), and a cross where a learned trial of some seed lost the object."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    tasks = [t for t in tasks if any(t in by for by in runs.values())]
    if not tasks:
        return
    cols = 5
    rows_n = math.ceil(len(tasks) / cols)
    fig, axes = plt.subplots(rows_n, cols, figsize=(3.2 * cols, 2.6 * rows_n), sharex=True,
                             squeeze=False)  # fmt: skip
    colours = dict(zip(DYN_METHODS.split(","), plt.rcParams["axes.prop_cycle"].by_key()["color"],
                       strict=False))  # fmt: skip
    for ax, task in zip(axes.flat, tasks, strict=False):
        for method, by_task in runs.items():
            if task not in by_task:
                continue
            rs = by_task[task]
            n = max(len(r) for r in rs)
            med = [statistics.median(r[k]["mean_force"] for r in rs if len(r) > k)
                   for k in range(n)]  # fmt: skip
            ax.plot(range(1, n + 1), med, marker=".", lw=1.2, color=colours.get(method),
                    label=method)  # fmt: skip
            lost = [(k + 1, r[k]["mean_force"]) for r in rs for k in range(len(r))
                    if r[k].get("policy") == "learned"
                    and r[k]["grasp_duration"] < TARGET - 1e-6]  # fmt: skip
            if lost and method in DYN_LEARNING:
                ax.plot(*zip(*lost, strict=True), "x", ms=5, color=colours.get(method))
        if least_hold.get(task):
            ax.axhline(least_hold[task], color="k", ls="--", lw=0.8)
        ax.set_title(task.removeprefix("dyn_"), fontsize=9)
        ax.set_ylim(0, 15.5)
        ax.grid(alpha=0.3)
    for ax in axes.flat[len(tasks) :]:
        ax.axis("off")
    for ax in axes[:, 0]:
        ax.set_ylabel("F* (N)")
    for ax in axes[-1]:
        ax.set_xlabel("trial")
    handles, labels = axes.flat[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower right", fontsize=8, ncol=2)
    fig.suptitle("Dynamic tier: grasp force per trial (median over seeds); x: a learned trial "
                 "that lost the object; dashed: the least force that holds 25 s")  # fmt: skip
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def least_holding_forces(path: str = "docs/data/fixed_force_dynamic.json") -> dict:
    """The fixed-force analysis's least holding force per pair (N; None: none up to 15 N)."""
    if not os.path.exists(path):
        return {}
    rec = json.loads(open(path).read())
    return {p["name"]: p["least_hold_force"] for p in rec.get("result", rec)["pairs"]}


def _dynamic(args) -> dict:
    """``--tier dynamic``: the sweep over the dynamic tier, then its per-pair summary."""
    tasks = DYN_TASKS[:3] if args.quick else DYN_TASKS
    methods = "energy_tactile,fixed_force_14n" if args.quick else DYN_METHODS
    seeds = "0" if args.quick else DYN_SEEDS
    trials = 4 if args.quick else 10
    out = args.out if args.out != DEFAULT_OUT else DYN_OUT
    if args.quick:  # a shorter budget never shares a directory with whole runs (skipped as done)
        out += "_quick"
    start = time.time()
    if not args.summarize_only:
        # one sweep per seed, in turn, over the pairs and methods with a run still to do: a
        # resumed sweep neither composes nor skips the finished seeds' runs
        for seed in seeds.split(","):
            todo = pending(out, tasks, methods.split(","), seed)
            if not todo:
                continue
            todo_tasks = [t for t in tasks if any(t == x for x, _ in todo)]
            todo_methods = [m for m in methods.split(",") if any(m == y for _, y in todo)]
            cmd = [sys.executable, "-m", "torchrl_energy.cli", "sweep", f"seed={seed}",
                   f"task={','.join(todo_tasks)}", f"method={','.join(todo_methods)}",
                   f"loop.trials={trials}", "loop.success_trials=0", f"out_dir={out}",
                   "log.rerun=false", "log.progress=false", "log.plot_every_s=1e9",
                   f"hydra.launcher.n_jobs={args.jobs}"]  # fmt: skip
            print(f"seed {seed}: {len(todo)} runs to do", flush=True)
            print(" ".join(cmd[2:]), flush=True)
            subprocess.run(cmd, check=True, env=dict(os.environ, MUJOCO_GL="disable"))
    runs = load_tier_runs(out, tasks, methods.split(","), seeds.split(","))
    summary = dynamic_summary(runs, least_holding_forces())
    done = sum(len(rs) for by in runs.values() for rs in by.values())
    summary.update(
        runs=done,
        planned=len(tasks) * len(methods.split(",")) * len(seeds.split(",")),
        wall_s=round(time.time() - start, 1),
    )
    print(json.dumps(summary))
    return summary


DEFAULT_OUT = "benchmarks/out/comparison"


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true")
    p.add_argument("--summarize-only", action="store_true")
    p.add_argument("--out", default=DEFAULT_OUT, help=f"default: {DEFAULT_OUT} ({DYN_OUT})")
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("--tier", choices=("default", "dynamic"), default="default")
    args = p.parse_args(argv)
    if args.tier == "dynamic":
        return _dynamic(args)
    seeds = "0" if args.quick else "0,1,2"
    trials = 6 if args.quick else 10
    if args.quick:  # a shorter budget never shares a directory with whole runs (skipped as done)
        args.out += "_quick"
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
