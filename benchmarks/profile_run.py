"""Where a whole learning run's time goes: a cProfile of one run, grouped by layer, for this code
and (``--before``) an earlier commit's, each in its own process on one core.

Groups (time spent inside each, entered from outside it; shares of the profiled run):
``planner`` (``torchrl_energy/planners``, the model's calls from it included), ``model_fit``
(``torchrl_energy/models`` entered from outside the planner: the refit after each trial),
``env`` (``envs/``: the simulation's control periods and resets) with its parts ``physics``
(MuJoCo's ``mj_step``) and ``controller`` (``envs/shadow_hand/controller.py``), ``transforms``
(``torchrl_energy/transforms``, entered from outside the planner), ``logging`` (the rerun
recording), ``plots``, ``checkpoint``, and ``other``: the rest (the collector, TensorDict and
torchrl plumbing between them). cProfile adds a cost per Python call, so Python-heavy groups
read larger than in an unprofiled run; compare versions by the same measure.

    python benchmarks/profile_run.py [--quick] [--before REF] [--trials 10]

The last line of output is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

GROUPS = ("planner", "model_fit", "env", "transforms", "logging", "plots", "checkpoint")


def _entry_time(stats: dict, inside, outside_ok=lambda key: True) -> float:
    """Cumulative time of calls into functions matching ``inside`` from callers that do not
    (and that ``outside_ok`` accepts): the time spent in that layer, nested calls counted once."""
    total = 0.0
    for key, (_, _, _, _, callers) in stats.items():
        if not inside(key):
            continue
        for caller, (_, _, _, ct) in callers.items():
            if not inside(caller) and outside_ok(caller):
                total += ct
    return total


def breakdown(stats: dict, total: float, root: str) -> dict:
    """Seconds per group of a run's pstats ``stats`` of the code at ``root`` (see the module
    docstring)."""
    root = os.path.realpath(root)

    def _in(part: str):
        prefix = os.path.join(root, part)
        return lambda key: os.path.realpath(key[0]).startswith(prefix) if key[0] != "~" else False

    planner = _in("torchrl_energy/planners/")
    not_planner = lambda k: not planner(k)  # noqa: E731
    out = {
        "planner": _entry_time(stats, planner),
        "model_fit": _entry_time(stats, _in("torchrl_energy/models/"), not_planner),
        # dm_control calls back into the task from inside the env's reset, and imports run
        # module code: neither is a fresh entry
        "env": _entry_time(stats, _in("envs/"), lambda k: k[0] != "~" and "dm_control" not in k[0]),
        "transforms": _entry_time(stats, _in("torchrl_energy/transforms/"), not_planner),
        "logging": _entry_time(stats, _in("torchrl_energy/logging.py")),
        "plots": _entry_time(stats, _in("torchrl_energy/plots.py")),
        "checkpoint": sum(
            v[3] for k, v in stats.items() if k[2] == "checkpoint" and "loop.py" in k[0]
        ),
    }
    out["physics"] = sum(v[2] for k, v in stats.items() if "mj_step" in k[2])
    out["controller"] = _entry_time(stats, _in("envs/shadow_hand/controller.py"))
    out["other"] = total - sum(out[g] for g in GROUPS)
    out["total"] = total
    return out


_CHILD = r"""
import cProfile, json, os, pstats, sys, time
root, out, trials = sys.argv[1], sys.argv[2], int(sys.argv[3])
sys.path.insert(0, root)
os.environ["MUJOCO_GL"] = "disable"
import torch
torch.set_num_threads(1)
from torchrl_energy.config import load_config
from torchrl_energy.loop import train
cfg = load_config([f"out_dir={out}", "log.progress=false", "task=zlift_900g", "seed=0",
                   f"loop.trials={trials}", "loop.success_trials=0"])
prof = cProfile.Profile()
t0 = time.perf_counter()
prof.enable()
train(cfg, echo=lambda *a: None)
prof.disable()
wall = time.perf_counter() - t0
path = os.path.join(out, "profile.pstats")
prof.dump_stats(path)
print(json.dumps({"pstats": path, "wall_s": wall}))
"""


def profile(root: str, trials: int, core: int | None = None) -> dict:
    """Profile one whole run of the code at ``root``; returns seconds and shares per group."""
    import pstats

    out = tempfile.mkdtemp(prefix="profile_run_")
    cmd = [sys.executable, "-c", _CHILD, root, out, str(trials)]
    if core is not None:
        cmd = ["taskset", "-c", str(core), *cmd]
    env = dict(os.environ, MUJOCO_GL="disable")
    env.pop("TORCHRL_ENERGY_RECIPES", None)
    res = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=root)
    if res.returncode != 0:
        raise RuntimeError(f"profiled run failed in {root}:\n{res.stderr[-3000:]}")
    info = json.loads(res.stdout.strip().splitlines()[-1])
    stats = pstats.Stats(info["pstats"]).stats
    total = max(v[3] for k, v in stats.items() if k[2] == "train")
    secs = breakdown(stats, total, root)
    return {
        "profiled_s": round(total, 1),
        "seconds": {k: round(v, 2) for k, v in secs.items()},
        "share": {k: round(v / total, 3) for k, v in secs.items() if k != "total"},
    }


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="2-trial runs")
    p.add_argument("--before", default=None, help="also profile this earlier commit or ref")
    p.add_argument("--trials", type=int, default=None)
    args = p.parse_args(argv)
    trials = args.trials or (2 if args.quick else 10)
    start = time.time()
    summary = {"trials": trials, "this": None}
    if args.before:
        # the two versions at once, each on a core of its own (the same machine load)
        from concurrent.futures import ThreadPoolExecutor

        from before_after import worktree

        cores = sorted(os.sched_getaffinity(0))
        with ThreadPoolExecutor(2) as pool:
            this = pool.submit(profile, ROOT, trials, cores[0])
            old = pool.submit(profile, worktree(args.before), trials, cores[-1])
            summary["this"], summary["before"] = this.result(), old.result()
        summary["before_commit"] = args.before
    else:
        summary["this"] = profile(ROOT, trials)
    for name in ("this", "before"):
        if summary.get(name):
            shares = ", ".join(f"{k} {v:.0%}" for k, v in summary[name]["share"].items())
            print(f"{name}: {summary[name]['profiled_s']} s profiled: {shares}")
    summary["wall_s"] = round(time.time() - start, 1)
    print(json.dumps(summary))
    return summary


if __name__ == "__main__":
    main()
