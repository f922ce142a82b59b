"""Whole learning runs of this code against an earlier commit's, side by side on the same seeds.

The earlier code is checked out into a git worktree (``--before``, a commit or ref; default
``BEFORE``, the last commit before the speed work) and imported from there in its own process,
with its own recipes. Pairs of runs (same task, seed and overrides; one process per code version)
run at the same time, each pinned to a core of its own, and swap cores on the next repeat, so both
versions see the same machine load. Reported: median wall time of a run per version over the
repeats, their ratio (``speedup`` = before / this), and the two versions' trial-by-trial grasp
durations and forces (the figures the speed work must keep).

    python benchmarks/before_after.py [--quick] [--before REF] [--trials 10] [--repeats 3]
    python benchmarks/before_after.py --study [--quick]

``--study``: one run of each of the study's 9 pairs (3 masses x 3 motions, seed 0, the whole
budget), the two versions side by side pair by pair (cores swapped from one pair to the next):
``study_wall_s`` and ``study_wall_s_before`` are the sums over the pairs, ``study_speedup`` their
ratio (the study sweep's speed-up, measured under one load), ``study_pair_speedups`` each pair's.
``--quick`` takes 2 of the pairs (Z-lift at 0.1 and 0.9 kg), 2 trials each.

Used by ``benchmarks/learning.py`` (keys ``run_wall_s``, ``run_wall_s_before``, ``speedup``). The
last line of output is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
BEFORE = "a60c2e1"  # main before the speed work

_RUNNER = r"""
import json, os, sys, time
root, core, out = sys.argv[1], int(sys.argv[2]), sys.argv[3]
sys.path.insert(0, root)
os.environ["MUJOCO_GL"] = "disable"
os.sched_setaffinity(0, {core})
import torch
torch.set_num_threads(1)
import torchrl_energy
assert os.path.dirname(torchrl_energy.__file__).startswith(root), torchrl_energy.__file__
from torchrl_energy.config import load_config
from torchrl_energy.loop import train
cfg = load_config([f"out_dir={out}", "log.progress=false", *sys.argv[4:]])
t0 = time.perf_counter()
rows = train(cfg, echo=lambda *a: None)
wall = time.perf_counter() - t0
print(json.dumps({
    "wall_s": wall,
    "durations": [round(r["grasp_duration"], 2) for r in rows],
    "forces": [round(r["mean_force"], 3) for r in rows],
}))
"""


def worktree(ref: str) -> str:
    """A checkout of ``ref`` (cached under the system's temp dir, keyed by the commit)."""
    sha = subprocess.run(
        ["git", "-C", ROOT, "rev-parse", "--verify", f"{ref}^{{commit}}"],
        check=True, capture_output=True, text=True,
    ).stdout.strip()  # fmt: skip
    path = os.path.join(tempfile.gettempdir(), f"torchrl_energy_{sha[:12]}")
    if not os.path.isdir(os.path.join(path, "torchrl_energy")):
        subprocess.run(["git", "-C", ROOT, "worktree", "prune"], check=True)
        subprocess.run(
            ["git", "-C", ROOT, "worktree", "add", "--detach", "--force", path, sha],
            check=True, capture_output=True,
        )  # fmt: skip
    return path


def _launch(root: str, core: int, out: str, overrides: list[str]) -> subprocess.Popen:
    env = dict(os.environ, MUJOCO_GL="disable")
    env.pop("TORCHRL_ENERGY_RECIPES", None)  # each version reads its own recipes
    return subprocess.Popen(
        [sys.executable, "-c", _RUNNER, root, str(core), out, *overrides],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=root,
    )  # fmt: skip


def _result(proc: subprocess.Popen, what: str) -> dict:
    out, err = proc.communicate()
    if proc.returncode != 0:
        raise RuntimeError(f"{what} run failed (exit {proc.returncode}):\n{err[-3000:]}")
    return json.loads(out.strip().splitlines()[-1])


def compare(
    before: str = BEFORE,
    trials: int = 10,
    repeats: int = 3,
    seeds: tuple[int, ...] = (0,),
    task: str = "zlift_900g",
    out: str | None = None,
    echo=print,
    swap: bool = False,
) -> dict:
    """Run both versions side by side (see the module docstring); returns the summary dict."""
    old_root = worktree(before)
    cores = sorted(os.sched_getaffinity(0))
    if len(cores) < 2:
        raise RuntimeError("before_after needs two cores: the versions run at the same time")
    out = out or tempfile.mkdtemp(prefix="before_after_")
    walls = {"this": [], "before": []}
    figures: dict[str, dict] = {}
    for rep in range(repeats):
        for seed in seeds:
            overrides = [f"task={task}", f"seed={seed}", f"loop.trials={trials}",
                         "loop.success_trials=0"]  # fmt: skip
            pair = [("this", ROOT), ("before", old_root)]
            if (rep + swap) % 2:
                pair.reverse()  # swap cores
            procs = {}
            for core, (name, root) in zip(cores[:2], pair, strict=True):
                run_out = os.path.join(out, f"{name}_r{rep}")
                procs[name] = _launch(root, core, run_out, overrides)
            for name, proc in procs.items():
                res = _result(proc, name)
                walls[name].append(res["wall_s"])
                figures.setdefault(name, {})[seed] = res
            echo(
                f"repeat {rep} seed {seed}: this {walls['this'][-1]:.1f} s, "
                f"before {walls['before'][-1]:.1f} s"
            )
    this, old = statistics.median(walls["this"]), statistics.median(walls["before"])
    return {
        "run_wall_s": round(this, 1),
        "run_wall_s_before": round(old, 1),
        "speedup": round(old / this, 2),
        "speedup_runs": [
            round(b / a, 2) for a, b in zip(walls["this"], walls["before"], strict=True)
        ],
        "before_commit": before,
        "run_trials": trials,
        "run_task": task,
        "figures": {
            name: {
                str(s): {"durations": r["durations"], "forces": r["forces"]}
                for s, r in by_seed.items()
            }
            for name, by_seed in figures.items()
        },  # fmt: skip
    }


def study_compare(before: str = BEFORE, quick: bool = False, trials: int | None = None,
                  echo=print) -> dict:  # fmt: skip
    """One run per study pair of both versions side by side (``--study``; module docstring)."""
    from study import TASKS

    tasks = TASKS[::6] if quick else TASKS  # --quick: Z-lift at 0.1 and 0.9 kg
    trials = trials or (2 if quick else 10)
    pairs = {}
    for k, task in enumerate(tasks):
        res = compare(before, trials=trials, repeats=1, task=task, echo=echo, swap=bool(k % 2))
        pairs[task] = {"this": res["run_wall_s"], "before": res["run_wall_s_before"],
                       "figures": res["figures"]}  # fmt: skip
    this = sum(p["this"] for p in pairs.values())
    old = sum(p["before"] for p in pairs.values())
    return {
        "study_wall_s": round(this, 1),
        "study_wall_s_before": round(old, 1),
        "study_speedup": round(old / this, 2),
        "study_pair_speedups": {t: round(p["before"] / p["this"], 2) for t, p in pairs.items()},
        "before_commit": before,
        "run_trials": trials,
        "figures": {t: p["figures"] for t, p in pairs.items()},
    }


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="3-trial runs, one repeat")
    p.add_argument("--before", default=BEFORE, help="the earlier commit or ref")
    p.add_argument("--trials", type=int, default=None)
    p.add_argument("--repeats", type=int, default=None)
    p.add_argument("--seeds", type=int, default=1)
    p.add_argument("--task", default="zlift_900g")
    p.add_argument("--study", action="store_true", help="one run per study pair, summed")
    args = p.parse_args(argv)
    start = time.time()
    if args.study:
        summary = study_compare(args.before, quick=args.quick, trials=args.trials)
        summary["wall_s"] = round(time.time() - start, 1)
        print(json.dumps(summary))
        return summary
    summary = compare(
        args.before,
        trials=args.trials or (3 if args.quick else 10),
        repeats=args.repeats or (1 if args.quick else 3),
        seeds=tuple(range(args.seeds)),
        task=args.task,
    )
    summary["wall_s"] = round(time.time() - start, 1)
    print(json.dumps(summary))
    return summary


if __name__ == "__main__":
    main()
