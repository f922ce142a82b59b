"""Learning from scratch (the paper's headline): grasp duration vs interaction time.

For 0.9 kg and the three motions, ``--seeds`` learn-from-scratch runs each (energy_tactile,
default recipes), run in parallel over ``--workers`` processes. Reports per motion the median
interaction time to the first 25 s grasp (null if a run never got there; the median then counts
it as infinite), the final mass-estimate error, the final learned force, and the wall time of a
whole run. Run directories go to ``--out``; ``torchrl-energy plot`` overlays them. ``--quick``
stops each run at its first 25 s grasp (the headline is unchanged; the final mass error and force
are then that trial's), so the 9 runs finish in about a minute on 2 cores.

``--whole-runs`` adds, per motion, ``--whole-seeds`` whole learning runs of 10 trials (no early
stop), each process pinned to one core (``--workers`` at once): ``whole_runs`` gives per motion
the median over seeds of the final grasp duration and force (means of a run's last 3 trials,
where the forces have settled), each seed's final force, and the learned trials that lost the
object; ``wall_s_whole_run`` is the median wall time of a run (target: under a minute on one
core).

``run_wall_s``, ``run_wall_s_before`` and ``speedup``: a whole run of this code beside the same
run of the code before the speed work, at the same time on two cores (``before_after.py``; 3-trial
runs and one repeat with ``--quick``, 10 trials and 3 repeats otherwise; ``--no-before`` skips).

    python benchmarks/learning.py [--quick] [--whole-runs] [--seeds 3] [--whole-seeds 3]
                                  [--trials 10] [--workers 2] [--no-before]

The last line of output is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import sys
import time
from concurrent.futures import ProcessPoolExecutor

os.environ.setdefault("MUJOCO_GL", "disable")
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

from comparison import _final, _final_force, _learned_lost  # noqa: E402

TASKS = {"z_lift": "zlift_900g", "xz_circle": "xzcircle_900g", "y_rotate": "yrotate_900g"}
if os.environ.get("LEARN_TASKS"):
    TASKS = {k: v for k, v in TASKS.items() if k in os.environ["LEARN_TASKS"].split(",")}


def _pin(cores) -> None:
    """Pool initialiser: this worker process runs on one core of its own."""
    os.sched_setaffinity(0, {cores.get()})


def _run(args: tuple) -> dict:
    from torchrl_energy.config import load_config
    from torchrl_energy.loop import summarize, train

    task, seed, trials, out, extra = args
    cfg = load_config(
        [f"task={task}", f"seed={seed}", f"loop.trials={trials}", f"out_dir={out}",
         "log.progress=false", *extra]
    )  # fmt: skip
    t0 = time.perf_counter()
    metrics = train(cfg, echo=lambda *a: None)
    s = summarize(metrics, cfg.task.duration)
    s.update(task=task, seed=seed, wall_s=time.perf_counter() - t0, run_dir=f"{out}/{cfg.run_name}")
    s["tail_duration"], s["tail_force"] = _final(metrics), _final_force(metrics)
    s["learned_trials"], s["lost_learned"] = _learned_lost(metrics, cfg.task.duration)
    return s


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--quick", action="store_true",
        help="3 seeds, 10 trials, each run stops at its first 25 s grasp (loop.success_trials=1)",
    )  # fmt: skip
    parser.add_argument(
        "--whole-runs", action="store_true",
        help="also one whole 10-trial run per motion, each on a core of its own",
    )  # fmt: skip
    parser.add_argument("--whole-seeds", type=int, default=3, help="whole runs per motion")
    parser.add_argument("--seeds", type=int, default=None)
    parser.add_argument("--trials", type=int, default=None)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", default="benchmarks/out/learning")
    parser.add_argument("--no-before", action="store_true", help="skip run_wall_s_before")
    parser.add_argument("overrides", nargs="*", help="recipe overrides for every run")
    args = parser.parse_args(argv)
    seeds = args.seeds or (3 if args.quick else 5)
    trials = args.trials or (10 if args.quick else 15)
    start = time.time()
    # --quick stops a run at its first 25 s grasp: the headline (interaction time to it) is the
    # same, the final figures are those of that trial rather than of three in a row
    extra = (["loop.success_trials=1"] if args.quick else []) + list(args.overrides)
    jobs = [(t, s, trials, args.out, extra) for t in TASKS.values() for s in range(seeds)]
    with ProcessPoolExecutor(max_workers=args.workers) as pool:
        runs = list(pool.map(_run, jobs))
    motions = []
    for motion, task in TASKS.items():
        rs = [r for r in runs if r["task"] == task]
        times = [
            r["time_to_target_s"] if r["time_to_target_s"] is not None else math.inf for r in rs
        ]
        med = statistics.median(times)
        errs = [r["final_mass_rel_err"] for r in rs if r["final_mass_rel_err"] is not None]
        motions.append(
            {
                "mass": 0.9,
                "motion": motion,
                "seeds": len(rs),
                "median_time_to_25s": None if math.isinf(med) else round(med, 1),
                "reached_25s": sum(t < math.inf for t in times),
                "final_mass_rel_err": round(statistics.median(errs), 4) if errs else None,
                "final_force": round(statistics.median(r["final_force"] for r in rs), 2),
                "median_force_learned": round(
                    statistics.median(r["median_force_learned"] or 0.0 for r in rs), 2
                ),
            }
        )
        print(json.dumps(motions[-1]))
    summary = {
        "motions": motions,
        "wall_s_per_run": round(statistics.median(r["wall_s"] for r in runs), 1),
        "trials": trials,
        "runs": [
            {k: r[k] for k in ("task", "seed", "time_to_target_s", "trials", "run_dir")}
            for r in runs
        ],
        "wall_s": round(time.time() - start, 1),
    }
    if args.whole_runs:
        summary.update(_whole_runs(args))
    if not args.no_before:
        from before_after import compare

        ba = compare(trials=3 if args.quick else 10, repeats=1 if args.quick else 3)
        summary.update({k: ba[k] for k in ("run_wall_s", "run_wall_s_before", "speedup",
                                           "run_trials", "before_commit")})  # fmt: skip
    print(json.dumps(summary))
    return summary


def _whole_runs(args) -> dict:
    """One whole fixed-budget run per motion, each worker process pinned to a core of its own."""
    import multiprocessing as mp

    workers = min(args.workers, len(os.sched_getaffinity(0)))
    cores = mp.get_context("spawn").Queue()
    for core in sorted(os.sched_getaffinity(0))[:workers]:
        cores.put(core)
    extra = ["loop.success_trials=0", *args.overrides]
    seeds = range(args.whole_seeds)
    jobs = [(t, s, 10, f"{args.out}/whole", extra) for t in TASKS.values() for s in seeds]
    with ProcessPoolExecutor(
        max_workers=workers, mp_context=mp.get_context("spawn"), initializer=_pin,
        initargs=(cores,),
    ) as pool:  # fmt: skip
        runs = list(pool.map(_run, jobs))
    rows = []
    for motion, task in TASKS.items():
        rs = [r for r in runs if r["task"] == task]
        rows.append(
            {
                "motion": motion,
                "seeds": len(rs),
                "trials": rs[0]["trials"],
                "final_duration": round(statistics.median(r["tail_duration"] for r in rs), 2),
                "final_force": round(statistics.median(r["tail_force"] for r in rs), 2),
                "final_force_per_seed": [round(r["tail_force"], 2) for r in rs],
                "lost_learned": sum(r["lost_learned"] for r in rs),
                "learned_trials": sum(r["learned_trials"] for r in rs),
                "wall_s": round(statistics.median(r["wall_s"] for r in rs), 1),
            }
        )
    for row in rows:
        print(json.dumps(row))
    return {
        "whole_runs": rows,
        "wall_s_whole_run": round(statistics.median(r["wall_s"] for r in runs), 1),
        "whole_run_workers": workers,
    }


if __name__ == "__main__":
    main()
