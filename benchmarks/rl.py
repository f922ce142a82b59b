"""The energy reward for model-free RL, and the distilled policy: PPO and SAC against MBRL.

For 0.9 kg and the three motions (zlift_900g, xzcircle_900g, yrotate_900g), ``--seeds`` runs of
each algorithm on the same recipe (energy_tactile, its cost as the model-free reward):

* MBRL: the learning loop, ``--mbrl-trials`` trials each (whole budget, no early stop);
* PPO: ``torchrl-energy train algo=ppo algo.budget_s=--ppo-budget``;
* SAC: ``torchrl-energy train algo=sac algo.budget_s=--sac-budget`` (``--algos`` picks the
  model-free algorithms, both by default).

Both budgets default to 2500 s (100 trials of 25 s, the ``algo`` recipes' own ``budget_s``):
about 8x the 317 s of interaction after which a 750 s PPO run on 0.9 kg Z-lift held its F*
within 10% of its final value (the ``*_force_settled_s`` rule below). That figure tells where
each run plateaued; a run that settles near the end of its budget had not, and needs more.

Their learning curves (grasp duration and mean F* against simulated interaction time, median
and IQR over seeds) share axes in ``learning_curves.png``. ``*_time_to_25s`` is the interaction
time to a run's first trial held for the whole trial (median over seeds; null if the median run
never got there); ``*_final_*`` the mean of a run's last 3 trials (median over seeds);
``ppo_force_settled_s`` (``sac_...``) the interaction time after which the algorithm's mean F*
stays within 10% of its final value (where it plateaus); ``mbrl_advantage_<algo>`` its time to
the first 25 s grasp over MBRL's (the model's sample-efficiency ratio; null where either never
got there). Where every algorithm holds its first trial (the default tier, at the starting
force), that time says nothing, so each row also has ``*_time_to_efficient``: the interaction time
to the first trial held for the whole trial at a mean F* of at most ``EFFICIENT`` (1.5) x the pair's
least holding force (``least_hold_N``, from the fixed-force analysis's records in ``docs/data``),
and ``mbrl_advantage_efficient_<algo>`` its ratio (null where either never got there).

``--tier dynamic`` runs the same benchmark on three pairs of the dynamic tier (``DYN_TASKS``: per
motion, the 0.9 kg pair with the largest least holding force, Z-lift and XZ-circle at friction 0.5
and the mixed schedule: 10, 13.5 and 7 N, the first two above the 7-10 N that a model-free
run's first trials apply) in ``benchmarks/out/rl_dynamic``; ``--no-distill`` stops after the
learning curves (no distillation, evaluation or latency).

Each MBRL run is then distilled (``torchrl-energy distill``, ``--dagger`` rounds) and the
distilled policy and the planner it came from run ``--eval-trials`` deterministic trials each in
the same force-control env (same bounds, floor and starting force), at 10 Hz and at 100 Hz
(``task.control_period=0.01``: ``env=hardware_sim``, the same simulated hand behind the hardware
protocol, with 500 Hz fingertip sensors, since the energy abstraction needs >= 3 samples per
window; rate limits kept in N per second). Both were learned at 10 Hz: the planner's model
predicts 0.1 s steps, the distilled policy reads energy per second. Latency: a single-sample
forward of each on one core, in one process, on the run's own states (p50, p99); the distilled
policy as deployed (``distilled.npz`` through ``DeployedPolicy``: numpy, the decision including
the rate-limit projection) and as the ``TensorDictModule`` the env rollouts run
(``distilled_*``: the same function; ``deployed_*`` the numpy form).

    python benchmarks/rl.py [--quick] [--seeds 3] [--algos ppo,sac] [--ppo-budget 2500]
                            [--sac-budget 2500] [--mbrl-trials 10] [--dagger 3]
                            [--eval-trials 3] [--workers 2] [--no-100hz]
                            [--tier default|dynamic] [--no-distill]

Resumable: a finished run (its ``done`` file) is reused, an interrupted one resumed. Each
finished PPO and SAC run is also written to ``--store`` (``docs/data/rl_runs.json``: its
per-trial metrics, the overrides it ran with, the commit), and a run found there with the same
algorithm, task, seed and overrides is not run again: the model-free runs, most of the
benchmark's time, accumulate across machines that keep no ``benchmarks/out`` (commit the file).
The MBRL runs are always run here (minutes), since the distillation needs their run
directories; they are written to the store too (each replacing its earlier entry), so that it
holds every learning curve of the benchmark (``results.py`` draws them from it). ``--store ''``
keeps nothing. ``--model-free-only`` runs the PPO and SAC runs that the store lacks and stops
(they do not depend on the world model, so they can run before the MBRL recipe is final).
``--quick`` (Z-lift only, one seed, 3 s trials: "25 s" reads "the whole 3 s trial", MBRL 2
trials, PPO and SAC 6 s each (SAC with minibatches of 16 steps), one DAgger round, one
evaluation trial, 1 s at 100 Hz) runs in ``benchmarks/out/rl_quick``. The last line of output
is one JSON object.
"""

from __future__ import annotations

import argparse
import fcntl
import json
import math
import os
import statistics
import subprocess
import sys
import time
import warnings
from concurrent.futures import ProcessPoolExecutor, as_completed

os.environ.setdefault("MUJOCO_GL", "disable")
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

TASKS = {"z_lift": "zlift_900g", "xz_circle": "xzcircle_900g", "y_rotate": "yrotate_900g"}
# The dynamic tier (``benchmarks/fixed_force.py --tier dynamic``): per motion, its 0.9 kg pair with
# the largest least holding force (Z-lift and XZ-circle at friction 0.5; the mixed schedule is the
# tier's only pair with Y-rotate in it). Chosen from the fixed-force analysis alone.
DYN_TASKS = {"z_lift": "dyn_zlift_900g_mu05", "xz_circle": "dyn_xzcircle_900g_mu05",
             "mixed": "dyn_mixed_900g"}  # fmt: skip
# a held trial at no more than this multiple of the pair's least holding force is an efficient one
EFFICIENT = 1.5
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
STORE = os.path.join(ROOT, "docs", "data", "rl_runs.json")
# the per-trial metrics a stored run keeps (what the summary and the curves read)
STORED_KEYS = ("trial", "policy", "held", "grasp_duration", "interaction_time", "mean_force",
               "max_slip_mm", "mass_rel_err")  # fmt: skip
QUIET = ["log.progress=false", "log.rerun=false", "log.plot_every_s=1e9"]


def hz100_overrides() -> list[str]:
    """eval overrides for 100 Hz control: ``recipes/env/hardware_sim.yaml``'s fields, its sim
    server at 100 Hz control and 500 Hz sensors, ``task.control_period=0.01``."""
    from omegaconf import OmegaConf

    from torchrl_energy.config import recipes_dir

    rec = OmegaConf.to_container(OmegaConf.load(recipes_dir() / "env" / "hardware_sim.yaml"))
    kwargs = dict(rec.get("kwargs") or {})
    kwargs["server_args"] = [*kwargs.get("server_args", []), "--control-rate", "100",
                             "--sensor-rate", "500"]  # fmt: skip
    out = [f"env.name={rec['name']}", f"env.factory={rec['factory']}",
           f"env.sensor={rec['sensor']}"]  # fmt: skip
    out += [f"env.kwargs.{k}={json.dumps(v)}" for k, v in kwargs.items()]
    return [*out, "task.control_period=0.01"]


def _train(job: tuple) -> dict:
    """One learning run (MBRL or PPO), reused when finished, resumed when interrupted."""
    from torchrl_energy.config import load_config, load_saved_config
    from torchrl_energy.loop import train
    from torchrl_energy.plots import load_metrics

    algo, task, seed, out, extra = job
    cfg = load_config([f"task={task}", f"seed={seed}", f"out_dir={out}", f"algo={algo}", *QUIET,
                       *extra])  # fmt: skip
    run_dir = os.path.join(out, cfg.run_name)
    t0 = time.perf_counter()
    if os.path.exists(os.path.join(run_dir, "done")):
        metrics = load_metrics(run_dir)
    else:
        if os.path.exists(os.path.join(run_dir, "checkpoint.pt")):
            cfg = load_saved_config(run_dir, echo=lambda *a: None)
        metrics = train(cfg, echo=lambda *a: None)
        with open(os.path.join(run_dir, "done"), "w") as fh:
            fh.write("finished\n")
    return {"algo": algo, "task": task, "seed": seed, "run_dir": run_dir, "metrics": metrics,
            "target": cfg.task.duration, "wall_s": round(time.perf_counter() - t0, 1)}  # fmt: skip


def _distill(job: tuple) -> dict:
    """Distill one MBRL run (reused when its policy file exists): its behaviour-cloning figures."""
    from torchrl_energy.rl.distill import DISTILLED, distill, load_distilled

    run_dir, task, seed, dagger, steps, quick = job
    path = os.path.join(run_dir, DISTILLED)
    if not os.path.exists(path):
        distill(run_dir, dagger=dagger, dagger_trials=1 if quick else 2, steps=steps,
                echo=lambda *a: None)  # fmt: skip
    _, meta = load_distilled(path)
    return {"task": task, "seed": seed, "distill": dict(meta["stats"]["bc"])}


def _evaluate(job: tuple) -> dict:
    """Run a distilled policy and the planner it came from at one control rate (10 or 100 Hz)."""
    import torch

    from torchrl_energy.config import load_eval_config
    from torchrl_energy.rl.control import evaluate
    from torchrl_energy.rl.distill import (
        DISTILLED,
        PlannerForcePolicy,
        load_distilled,
        make_distilled_env,
        restore_run,
    )

    run_dir, task, seed, trials, hz, quick = job
    policy, meta = load_distilled(os.path.join(run_dir, DISTILLED))
    run = restore_run(run_dir)
    overrides = [] if hz == 10 else hz100_overrides()
    if quick:
        overrides.append(f"task.duration={3.0 if hz == 10 else 1.0}")
    cfg = load_eval_config(run_dir, overrides)
    period = cfg.task.control_period
    scale = period / meta["control_period"]
    env = make_distilled_env(cfg, meta)
    control = next(t for t in env.transform if type(t).__name__ == "GraspForceControl")
    planner = run.planner
    planner.control_period = period  # its horizon in the control period of this env
    planner.max_force_change = cfg.planner.max_force_change * scale
    planner.max_force_decrease = cfg.planner.max_force_decrease * scale
    n = int(round(cfg.task.duration / period))
    torch.manual_seed(seed)
    planner.generator.manual_seed(seed)
    rows = {"distilled": evaluate(env, policy, trials, n, period, seed=20_000),
            "planner": evaluate(env, PlannerForcePolicy(planner, control), trials, n, period,
                                seed=20_000)}  # fmt: skip
    env.close()
    run.env.close()
    return {"task": task, "seed": seed, "hz": hz,
            "rows": {k: [{f: r.get(f) for f in ("grasp_duration", "mean_force", "max_slip_mm")}
                         for r in v] for k, v in rows.items()}}  # fmt: skip


class RunStore:
    """Finished model-free runs kept in a JSON file across machines: ``get`` a job's run (its
    algorithm, task, seed and overrides all equal) or ``None``; ``put`` writes the file at once
    (atomically), so a benchmark killed later keeps every run finished before. Two benchmarks may
    share one file (the default and the dynamic tier at once): ``put`` holds a lock on
    ``<path>.lock``, reads the file again and keeps the runs another process wrote since."""

    def __init__(self, path: str):
        self.path = path
        self.runs: list[dict] = []
        if os.path.exists(path):
            with open(path) as fh:
                rec = json.load(fh)
            if not isinstance(rec, dict) or not isinstance(rec.get("runs"), list):
                raise ValueError(f"{path}: expected {{'runs': [...]}}; restore it from git or "
                                 "delete it (its runs are then run again)")  # fmt: skip
            self.runs = rec["runs"]

    @staticmethod
    def _key(job: tuple) -> tuple:
        algo, task, seed, _out, extra = job
        return algo, task, int(seed), tuple(extra)

    @staticmethod
    def _stored_key(r: dict) -> tuple:
        return r["algo"], r["task"], r["seed"], tuple(r["overrides"])

    def get(self, job: tuple) -> dict | None:
        key = self._key(job)
        return next((r for r in self.runs if self._stored_key(r) == key), None)

    def put(self, job: tuple, result: dict) -> None:
        key = self._key(job)
        rows = [{k: m.get(k) for k in STORED_KEYS} for m in result["metrics"]]
        entry = {"algo": key[0], "task": key[1], "seed": key[2], "overrides": list(key[3]),
                 "target": result["target"], "wall_s": result["wall_s"], "commit": _commit(),
                 "metrics": rows}  # fmt: skip
        os.makedirs(os.path.dirname(os.path.abspath(self.path)), exist_ok=True)
        with open(self.path + ".lock", "w") as lock:
            fcntl.flock(lock, fcntl.LOCK_EX)  # released when the file closes
            mine = {self._stored_key(r) for r in self.runs}
            theirs = []
            if os.path.exists(self.path):
                with open(self.path) as fh:
                    theirs = [r for r in json.load(fh).get("runs", [])
                              if self._stored_key(r) not in mine]  # fmt: skip
            self.runs = [r for r in [*self.runs, *theirs] if self._stored_key(r) != key]
            self.runs.append(entry)
            self.runs.sort(key=lambda r: (r["algo"], r["task"], r["seed"]))
            tmp = f"{self.path}.{os.getpid()}.tmp"
            with open(tmp, "w") as fh:
                json.dump({"runs": self.runs, "command": "python benchmarks/rl.py"}, fh)
            os.replace(tmp, self.path)

    def result(self, job: tuple, out: str) -> dict:
        """A stored run in ``_train``'s result layout (``run_dir``: where it would have run)."""
        r = self.get(job)
        return {"algo": r["algo"], "task": r["task"], "seed": r["seed"],
                "run_dir": os.path.join(out, "(stored)"), "metrics": r["metrics"],
                "target": r["target"], "wall_s": r["wall_s"], "stored": True}  # fmt: skip


def _commit() -> str | None:
    try:
        return subprocess.run(["git", "-C", ROOT, "rev-parse", "--short", "HEAD"], check=True,
                              capture_output=True, text=True).stdout.strip()  # fmt: skip
    except (OSError, subprocess.CalledProcessError):
        return None


def _latency(run_dir: str, quick: bool = False) -> dict:
    from torchrl_energy.rl.distill import compare_latency

    cores = os.sched_getaffinity(0)
    os.sched_setaffinity(0, {sorted(cores)[-1]})  # one core
    try:
        return compare_latency(run_dir, calls=2000, planner_calls=50 if quick else 200)
    finally:  # the pool's worker goes on with the cores it had
        os.sched_setaffinity(0, cores)


def _first_full(rows: list[dict], target: float) -> float:
    return next((r["interaction_time"] for r in rows if r["grasp_duration"] >= target - 1e-6),
                math.inf)  # fmt: skip


def _first_efficient(rows: list[dict], target: float, force: float | None) -> float:
    """Interaction time to a run's first trial held for the whole trial at a mean F* of at most
    ``EFFICIENT`` x ``force`` (the pair's least holding force); inf if none, or no ``force``."""
    if force is None:
        return math.inf
    return next((r["interaction_time"] for r in rows if r["grasp_duration"] >= target - 1e-6
                 and r["mean_force"] <= EFFICIENT * force + 1e-9), math.inf)  # fmt: skip


def least_holds(tasks: dict[str, str], data: str = os.path.join(ROOT, "docs", "data")) -> dict:
    """Each task's least F* held for 25 s in the fixed-force analysis (N; None where the record
    lacks it): ``bench/fixed_force.json`` for the default tier's cuboids at friction 1 (by mass
    and motion), ``fixed_force_dynamic.json`` for the dynamic tier's pairs (by name)."""
    from comparison import least_holding_forces

    from torchrl_energy.config import load_config

    found = {}
    dyn = least_holding_forces(os.path.join(data, "fixed_force_dynamic.json"))
    default = []
    path = os.path.join(data, "bench", "fixed_force.json")
    if os.path.exists(path):
        with open(path) as fh:
            rec = json.load(fh)
        default = rec.get("result", rec)["pairs"]
    for task in tasks.values():
        if task in dyn:
            found[task] = dyn[task]
            continue
        cfg = load_config([f"task={task}"])
        ob = cfg.task.object  # the default-tier record: the cuboid at friction 1
        cuboid = ob.shape == "box" and ob.size is None and ob.friction == 1.0
        found[task] = next((q["hold_force"] for q in default if cuboid
                            and q["motion"] == cfg.task.motion.kind
                            and abs(q["mass"] - ob.mass) < 1e-9), None)  # fmt: skip
    return found


def _tail(rows: list[dict], key: str) -> float:
    tail = rows[-3:]
    return sum(r[key] for r in tail) / len(tail)


def _settled(rows: list[dict], frac: float = 0.1) -> float | None:
    """Interaction time after which the running mean F* (5 trials) stays within ``frac`` of its
    final value."""
    if len(rows) < 5:
        return None
    forces = [r["mean_force"] for r in rows]
    smooth = [statistics.mean(forces[max(0, i - 4) : i + 1]) for i in range(len(forces))]
    final = smooth[-1]
    for i in range(len(smooth)):
        if all(abs(f - final) <= frac * final for f in smooth[i:]):
            return rows[i]["interaction_time"]
    return None


def _median(xs):
    xs = [x for x in xs if x is not None]
    if not xs:
        return None
    m = statistics.median(xs)
    return None if math.isinf(m) else round(m, 2)


def plot_curves(runs: list[dict], path: str, tasks: dict[str, str] = TASKS) -> None:
    """Grasp duration and mean F* vs interaction time, MBRL, PPO and SAC on the same axes per motion
    (each run faint; median and IQR over seeds on a common time grid)."""
    import numpy as np
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(4.6 * len(tasks), 7.0))
    FigureCanvasAgg(fig)
    axes = fig.subplots(2, len(tasks), squeeze=False)
    fig.subplots_adjust(left=0.06, right=0.98, bottom=0.08, top=0.94, wspace=0.3, hspace=0.3)
    end_all = max((r["metrics"][-1]["interaction_time"] for r in runs if r["metrics"]), default=1)
    colors = {"mbrl": "tab:blue", "ppo": "tab:orange", "sac": "tab:green"}
    for col, (motion, task) in enumerate(tasks.items()):
        for algo in colors:
            rs = [r for r in runs if r["task"] == task and r["algo"] == algo and r["metrics"]]
            if not rs:
                continue
            end = max(r["metrics"][-1]["interaction_time"] for r in rs)
            grid = np.linspace(0, end, 200)
            for row, key in enumerate(("grasp_duration", "mean_force")):
                ax = axes[row][col]
                curves = []
                for r in rs:
                    t = np.array([m["interaction_time"] for m in r["metrics"]])
                    v = np.array([m[key] for m in r["metrics"]], dtype=float)
                    ax.plot(t, v, "-", color=colors[algo], alpha=0.25, lw=0.8)
                    idx = np.searchsorted(t, grid, side="right") - 1
                    curves.append(np.where(idx >= 0, v[idx.clip(0)], np.nan))
                c = np.array(curves)
                with np.errstate(all="ignore"), warnings.catch_warnings():
                    warnings.simplefilter("ignore", RuntimeWarning)  # before a run's first trial
                    q1, med, q3 = np.nanpercentile(c, [25, 50, 75], axis=0)
                ax.plot(grid, med, "-", color=colors[algo], lw=2, label=f"{algo} (median)")
                ax.fill_between(grid, q1, q3, color=colors[algo], alpha=0.15)
        for row, label in enumerate(("grasp duration (s)", "mean grasp force F* (N)")):
            ax = axes[row][col]
            if end_all > 1000:  # PPO's budget is many MBRL runs long: both ends readable
                ax.set_xscale("symlog", linthresh=100.0)
            ax.set_xlabel("interaction time (s)")
            ax.set_ylabel(label)
            ax.grid(alpha=0.3)
            if row == 0:
                ax.set_title(f"{task} ({motion})")
                ax.legend(fontsize=7)
    fig.savefig(path, dpi=100)


def main(argv: list[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true")
    p.add_argument("--seeds", type=int, default=None)
    p.add_argument("--ppo-budget", type=float, default=None, help="s of interaction per PPO run")
    p.add_argument("--sac-budget", type=float, default=None, help="s of interaction per SAC run")
    p.add_argument("--algos", default="ppo,sac", help="the model-free algorithms (ppo,sac)")
    p.add_argument("--mbrl-trials", type=int, default=None)
    p.add_argument("--dagger", type=int, default=None, help="DAgger rounds of the distillation")
    p.add_argument("--eval-trials", type=int, default=None)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--no-100hz", action="store_true", help="evaluate at 10 Hz only")
    p.add_argument("--no-distill", action="store_true",
                   help="learning curves only: no distillation, evaluation or latency")  # fmt: skip
    p.add_argument("--tier", choices=("default", "dynamic"), default="default",
                   help="default: 0.9 kg x three motions; dynamic: DYN_TASKS")  # fmt: skip
    p.add_argument("--out", default=None)
    p.add_argument("--model-free-only", action="store_true",
                   help="only the PPO/SAC runs the store lacks, then stop")  # fmt: skip
    p.add_argument("--store", default=None,
                   help="finished PPO/SAC runs kept across machines (default "
                        "docs/data/rl_runs.json; --quick: none; '' for none)")  # fmt: skip
    args = p.parse_args(argv)
    q = args.quick
    seeds = args.seeds or (1 if q else 3)
    ppo_budget = args.ppo_budget or (6.0 if q else 2500.0)
    sac_budget = args.sac_budget or (6.0 if q else 2500.0)
    algos = [x for x in args.algos.split(",") if x]
    if any(x not in ("ppo", "sac") for x in algos):
        p.error(f"--algos: ppo and/or sac, got {args.algos!r}")
    budgets = {"ppo": ppo_budget, "sac": sac_budget}
    mbrl_trials = args.mbrl_trials or (2 if q else 10)
    dagger = args.dagger if args.dagger is not None else (1 if q else 3)
    eval_trials = args.eval_trials or (1 if q else 3)
    dynamic = args.tier == "dynamic"
    out = args.out or ("benchmarks/out/rl" + ("_dynamic" if dynamic else "")
                       + ("_quick" if q else ""))  # fmt: skip
    os.makedirs(out, exist_ok=True)
    start = time.time()
    short = ["task.duration=3.0"] if q else []
    tier_tasks = DYN_TASKS if dynamic else TASKS
    tasks = {"z_lift": tier_tasks["z_lift"]} if q else tier_tasks  # --quick: Z-lift only
    holds = least_holds(tasks)
    jobs = [("mbrl", t, s, out, [*short, f"loop.trials={mbrl_trials}", "loop.success_trials=0"])
            for t in tasks.values() for s in range(seeds)]  # fmt: skip
    # --quick: SAC's minibatch fits its few steps, so that it updates at all
    small = {"sac": ["algo.minibatch=16"]} if q else {}
    jobs += [(algo, t, s, out, [*short, f"algo.budget_s={budgets[algo]}", *small.get(algo, [])])
             for algo in algos for t in tasks.values() for s in range(seeds)]  # fmt: skip
    rates = (10,) if args.no_100hz else (10, 100)
    steps = 300 if q else 2000
    store_path = args.store if args.store is not None else ("" if q else STORE)
    store = RunStore(store_path) if store_path else None
    stored = {k for k, j in enumerate(jobs) if store and j[0] != "mbrl" and store.get(j)}
    if args.model_free_only:
        if not store:
            p.error("--model-free-only keeps its runs in --store: give one")
        jobs = [j for k, j in enumerate(jobs) if j[0] != "mbrl" and k not in stored]
        with ProcessPoolExecutor(max_workers=args.workers) as pool:
            futures = {pool.submit(_train, j): j for j in jobs}
            for n, f in enumerate(as_completed(futures), 1):
                store.put(futures[f], f.result())
                j = futures[f]
                print(f"[rl] {j[0]} {j[1]} seed {j[2]}: stored ({n} of {len(jobs)})", flush=True)
        summary = {"ran": len(jobs), "stored_runs": len(store.runs), "store": store_path,
                   "wall_s": round(time.time() - start, 1)}  # fmt: skip
        print(json.dumps(summary))
        return summary
    # one pool for every stage: its workers import torch, torchrl and MuJoCo once
    with ProcessPoolExecutor(max_workers=args.workers) as pool:
        futures = {pool.submit(_train, j): k for k, j in enumerate(jobs) if k not in stored}
        done: dict[int, dict] = {k: store.result(jobs[k], out) for k in stored}
        for f in as_completed(futures):
            k = futures[f]
            done[k] = f.result()
            if store:
                store.put(jobs[k], done[k])
            print(f"[rl] {jobs[k][0]} {jobs[k][1]} seed {jobs[k][2]}: {len(done[k]['metrics'])} "
                  f"trials, {done[k]['wall_s']} s wall ({len(done)} of {len(jobs)} runs)",
                  flush=True)  # fmt: skip
        runs = [done[k] for k in range(len(jobs))]
        train_wall = time.time() - start
        plot_curves(runs, os.path.join(out, "learning_curves.png"), tasks)
        mbrl = [r for r in runs if r["algo"] == "mbrl"]
        evals, at_rate, latency = [], [], None
        if not args.no_distill:
            evals = list(pool.map(_distill, [(r["run_dir"], r["task"], r["seed"], dagger, steps, q)
                                             for r in mbrl]))  # fmt: skip
            jobs_at = [(r["run_dir"], r["task"], r["seed"], eval_trials, hz, q)
                       for r in mbrl for hz in rates]  # fmt: skip
            at_rate = list(pool.map(_evaluate, jobs_at))
            # alone on the machine: nothing of this benchmark competes for the core it is pinned to
            latency = pool.submit(_latency, mbrl[0]["run_dir"], q).result()
    for e in evals:
        e.update({f"{x['hz']}hz": x["rows"] for x in at_rate
                  if (x["task"], x["seed"]) == (e["task"], e["seed"])})  # fmt: skip
    motions = []
    for motion, task in tasks.items():
        rs = {a: [r for r in runs if r["task"] == task and r["algo"] == a]
              for a in ("mbrl", *algos)}  # fmt: skip
        target = rs["mbrl"][0]["target"]
        es = [e for e in evals if e["task"] == task]

        def pooled(hz, who, key, es=es):
            return _median([row[key] for e in es for row in e[f"{hz}hz"][who]])

        def runs_of(algo, f, rs=rs):
            return _median([f(r["metrics"]) for r in rs[algo]])

        def efficient(m, t=target, f=holds[task]):
            return _first_efficient(m, t, f)

        def model_free(algo, rs=rs, runs_of=runs_of, target=target, efficient=efficient):
            first = runs_of(algo, lambda m, t=target: _first_full(m, t))
            mbrl = runs_of("mbrl", lambda m, t=target: _first_full(m, t))
            eff, mbrl_eff = runs_of(algo, efficient), runs_of("mbrl", efficient)
            return {
                f"{algo}_time_to_25s": first,
                f"{algo}_final_duration": runs_of(algo, lambda m: _tail(m, "grasp_duration")),
                f"{algo}_final_force": runs_of(algo, lambda m: _tail(m, "mean_force")),
                f"{algo}_force_settled_s": runs_of(algo, _settled),
                f"{algo}_trials": runs_of(algo, len),
                f"{algo}_lost_trials": sum(not m["held"] for r in rs[algo] for m in r["metrics"]),
                f"mbrl_advantage_{algo}": (round(first / mbrl, 1)
                                           if first is not None and mbrl else None),
                f"{algo}_time_to_efficient": eff,
                f"mbrl_advantage_efficient_{algo}": (round(eff / mbrl_eff, 1)
                                                     if eff is not None and mbrl_eff else None),
            }  # fmt: skip

        row = {
            "motion": motion,
            "seeds": seeds,
            "mbrl_time_to_25s": runs_of("mbrl", lambda m, t=target: _first_full(m, t)),
            "mbrl_final_duration": runs_of("mbrl", lambda m: _tail(m, "grasp_duration")),
            "mbrl_final_force": runs_of("mbrl", lambda m: _tail(m, "mean_force")),
            "mbrl_time_to_efficient": runs_of("mbrl", efficient),
            "mbrl_lost_trials": sum(
                m["grasp_duration"] < target - 1e-6
                for r in rs["mbrl"]
                for m in r["metrics"]
                if m.get("policy") == "learned"
            ),
            "task": task,
            "least_hold_N": holds[task],
            **{k: v for algo in algos for k, v in model_free(algo).items()},
        }
        if es:
            row.update({
                "distilled_final_duration": pooled(10, "distilled", "grasp_duration"),
                "planner_final_duration": pooled(10, "planner", "grasp_duration"),
                "distilled_force": pooled(10, "distilled", "mean_force"),
                "planner_force": pooled(10, "planner", "mean_force"),
                "distilled_max_slip_mm": pooled(10, "distilled", "max_slip_mm"),
                "planner_max_slip_mm": pooled(10, "planner", "max_slip_mm"),
                "distill_mae_N": _median([e["distill"]["mae_N"] for e in es]),
                "distill_hold_last_mae_N": _median([e["distill"]["hold_last_mae_N"] for e in es]),
            })  # fmt: skip
        if es and all("100hz" in e for e in es):
            row["at_100hz"] = {
                f"{who}_{k}": pooled(100, who, key)
                for who in ("distilled", "planner")
                for k, key in (("duration", "grasp_duration"), ("force", "mean_force"),
                               ("max_slip_mm", "max_slip_mm"))
            }  # fmt: skip
        motions.append(row)
        print(json.dumps(row), flush=True)
    # how it ran, for the record (--store names a path on this machine: left out)
    raw = sys.argv[1:] if argv is None else list(argv)
    shown = [a for i, a in enumerate(raw) if not a.startswith("--store")
             and (i == 0 or raw[i - 1] != "--store")]  # fmt: skip
    summary = {"motions": motions, "tier": args.tier, "efficient_x_least_hold": EFFICIENT,
               "command": " ".join(["python benchmarks/rl.py", *shown])}  # fmt: skip
    if latency:
        summary.update({
            # the distilled policy as deployed (distilled.npz, numpy: the decision with its
            # rate-limit projection), and as the TensorDictModule the env rollouts use (the same
            # function)
            "deployed_p50_ms": latency["deployed"]["p50_ms"],
            "deployed_p99_ms": latency["deployed"]["p99_ms"],
            "distilled_p50_ms": latency["distilled"]["p50_ms"],
            "distilled_p99_ms": latency["distilled"]["p99_ms"],
            "planner_p50_ms": latency["planner"]["p50_ms"],
            "planner_p99_ms": latency["planner"]["p99_ms"],
            "latency_ratio_p50": latency["ratio_p50"],
            "deployed_latency_ratio_p50": latency["deployed_ratio_p50"],
            "real_time_at_100hz": {
                "distilled": latency["deployed"]["p99_ms"] < 10.0,
                "planner": latency["planner"]["p99_ms"] < 10.0,
            },
        })  # fmt: skip
    summary.update({
        "seeds": seeds,
        "mbrl_trials": mbrl_trials,
        "algos": algos,
        "ppo_budget_s": ppo_budget,
        "sac_budget_s": sac_budget,
        "trial_s": 3.0 if q else 25.0,
        "dagger": dagger,
        "eval_trials": eval_trials,
        "train_wall_s": round(train_wall, 1),
        "stored_runs": len(stored),  # model-free runs read from --store, not run here
        "wall_s": round(time.time() - start, 1),
        "curves": os.path.join(out, "learning_curves.png"),
    })  # fmt: skip
    with open(os.path.join(out, "rl.json"), "w") as fh:
        json.dump({**summary, "evals": evals}, fh, indent=1)
    print(json.dumps(summary))
    return summary


if __name__ == "__main__":
    main()
