"""Simulation speed: full controlled 25 s trials vs bare ``mj_step`` on the same model, one core.

Both are measured side by side in one process, interleaved, and reported as medians over repeats
(the machine is shared and noisy). ``realtime_factor`` = simulated seconds per wall second of a
full controlled trial (0.9 kg, Z-lift, holding force, controller + sensors at 100 Hz);
``bare_realtime_factor`` = the same for ``mj_step`` alone on that model in the same grasp state.
``controller_share`` is the fraction of the controlled trial's wall time not spent in physics.

The TorchRL env (`envs.shadow_hand.ShadowHandGraspEnv`, the same trial through ``env.rollout``
with the nominal-motion policy) is timed in the same loop: ``env_steps_per_s`` (10 Hz control
steps per wall second), ``env_overhead`` = env time / controlled-scene time for the same trial
(target <= 1.5). ``parallel_speedup`` = throughput of a ``ParallelEnv`` of 2 over one env (both
cores; target >= 1.6 on this 2-core machine), a `torchrl_energy.parallel.SleepingParallelEnv`.
``independent_speedup`` is the machine's own ceiling for it: two independent processes, each
stepping its own env with no synchronisation, over one such process alone (paired, interleaved).
The ParallelEnv's workers time every env ``_step``: ``lockstep_efficiency`` = mean worker step /
mean of the slower worker's step, step by step (a lock-stepped pair waits for the slower one:
what this host's step-time jitter alone costs), and ``lockstep_ceiling`` = independent_speedup x
lockstep_efficiency, the most a lock-stepped ParallelEnv with no overhead at all could give here.
Lock-stepped envs are not what users run in parallel (on two cores torchrl's protocol costs ~2 ms
of a 5 ms step): they run whole learning runs side by side. ``sweep_speedup`` is that throughput:
the same learning runs (``torchrl-energy sweep`` over 4 seeds of whole 10-trial runs; ``--quick``:
2 seeds of 2 short trials) with two jobs at once over one at a time, wall time of the sweep one /
two (target >= 1.7 on two cores).

    python benchmarks/sim_speed.py [--quick]

The last line of output is one JSON object.
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import shutil
import statistics
import sys
import tempfile
import time

os.environ.setdefault("MUJOCO_GL", "disable")
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="shorter trials, fewer repeats")
    parser.add_argument("--repeats", type=int, default=None)
    parser.add_argument("--steps-worker", type=int, default=None, help=argparse.SUPPRESS)
    parser.add_argument("--no-sweep", action="store_true", help="skip sweep_speedup")
    args = parser.parse_args(argv)
    if args.steps_worker is not None:
        return _independent_worker(args.steps_worker)

    import mujoco
    import torch

    from envs.shadow_hand.env import make_env
    from envs.shadow_hand.scene import SceneConfig
    from envs.shadow_hand.task import TaskConfig, make_environment
    from envs.shadow_hand.trials import run_fixed_force_trial
    from torchrl_energy.motion import MotionPolicy, NominalMotion
    from torchrl_energy.parallel import SleepingParallelEnv

    torch.set_num_threads(1)
    duration = 8.0 if args.quick else 25.0
    repeats = args.repeats or (3 if args.quick else 5)
    env = make_environment(SceneConfig(mass=0.9), TaskConfig(duration=duration), seed=0)
    motion = NominalMotion("z_lift")
    m, d = env.physics.model.ptr, env.physics.data.ptr
    n_phys = int(round(duration / m.opt.timestep))

    tenv = make_env(mass=0.9, motion=motion, duration=duration, seed=0)
    policy = MotionPolicy(motion, tenv.control_period, grasp_force=8.0)
    n_steps = int(round(duration * env.task.cfg.control_rate))

    controlled, bare, held, env_rtf = [], [], [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        rollout = tenv.rollout(n_steps, policy, break_when_any_done=True)
        wall = time.perf_counter() - t0
        env_rtf.append(rollout.shape[0] / env.task.cfg.control_rate / wall)
        held.append(not rollout["next", "terminated"].any().item())

        t0 = time.perf_counter()
        result = run_fixed_force_trial(env, motion, 8.0)
        wall = time.perf_counter() - t0
        controlled.append(result.steps / env.task.cfg.control_rate / wall)
        held.append(result.held)

        env.reset()  # same model, same grasp state, controls frozen
        t0 = time.perf_counter()
        mujoco.mj_step(m, d, n_phys)
        bare.append(duration / (time.perf_counter() - t0))

    # ParallelEnv of 2 vs one env, same policy, same number of steps per env
    par_steps = n_steps if not args.quick else 80
    trace_dir = tempfile.mkdtemp(prefix="sim_speed_trace_")
    factory = functools.partial(_timed_env, mass=0.9, motion=motion, duration=duration)
    penv = SleepingParallelEnv(
        2, factory, create_env_kwargs=[{"log": f"{trace_dir}/{i}.json"} for i in range(2)]
    )
    try:
        penv.set_seed(0)
        penv.rollout(2, policy)  # start the workers outside the timing
        single_tp, par_tp = [], []
        for _ in range(repeats):
            t0 = time.perf_counter()
            tenv.rollout(par_steps, policy, break_when_any_done=False)
            single_tp.append(par_steps / (time.perf_counter() - t0))
            t0 = time.perf_counter()
            penv.rollout(par_steps, policy, break_when_any_done=False)
            par_tp.append(2 * par_steps / (time.perf_counter() - t0))
    finally:
        penv.close()
    traces = [json.loads(open(f"{trace_dir}/{i}.json").read()) for i in range(2)]
    shutil.rmtree(trace_dir, ignore_errors=True)
    n = min(len(t) for t in traces)
    both = list(zip(traces[0][:n], traces[1][:n], strict=True))
    efficiency = statistics.mean((a + b) / 2 for a, b in both) / statistics.mean(
        max(a, b) for a, b in both
    )

    # the ceiling: one env process alone, then two at once (no synchronisation between them)
    alone, together = [], []
    independent = _IndependentEnvs(2, par_steps)
    try:
        for _ in range(repeats):
            alone.append(sum(independent.round(1)))
            together.append(sum(independent.round(2)))
    finally:
        independent.close()

    independent = statistics.median(t / a for t, a in zip(together, alone, strict=True))
    rtf, bare_rtf = statistics.median(controlled), statistics.median(bare)
    env_rate = statistics.median(env_rtf)
    summary = {
        "env_steps_per_s": round(env_rate * env.task.cfg.control_rate, 1),
        "env_overhead": round(rtf / env_rate, 3),
        # each parallel run against the single-env run just before it: the host's load drifts
        "parallel_speedup": round(
            statistics.median(p / s for p, s in zip(par_tp, single_tp, strict=True)), 3
        ),
        "independent_speedup": round(independent, 3),
        "lockstep_efficiency": round(efficiency, 3),
        "lockstep_ceiling": round(independent * efficiency, 3),
        "worker_step_ms_p50_p90": [
            round(1e3 * statistics.median(w for pair in both for w in pair), 2),
            round(1e3 * statistics.quantiles([w for pair in both for w in pair], n=10)[-1], 2),
        ],
        "realtime_factor": round(rtf, 2),
        "bare_realtime_factor": round(bare_rtf, 2),
        "controller_share": round(1 - rtf / bare_rtf, 3),
        "trial_s": duration,
        "repeats": repeats,
        "all_held": all(held),
        "realtime_factor_runs": [round(x, 2) for x in controlled],
        "bare_realtime_factor_runs": [round(x, 2) for x in bare],
        "env_realtime_factor_runs": [round(x, 2) for x in env_rtf],
        "parallel_steps_per_s": [round(x, 1) for x in par_tp],
        "single_steps_per_s": [round(x, 1) for x in single_tp],
        "independent_alone_steps_per_s": [round(x, 1) for x in alone],
        "independent_together_steps_per_s": [round(x, 1) for x in together],
    }
    if not args.no_sweep:
        summary.update(_sweep_speedup(quick=args.quick))
    print(json.dumps(summary))
    return summary


def _sweep_speedup(quick: bool) -> dict:
    """Wall time of one sweep of short learning runs with one job at a time over two at once
    (the same runs, fresh output directories; repeated and alternated, medians)."""
    import subprocess

    seeds = "0,1" if quick else "0,1,2,3"
    # the full benchmark times whole runs (10 trials of 25 s, what a study runs); --quick times
    # 2 trials of 5 s, where a job's start-up (imports, scene) is a large share of a run
    trials = ["loop.trials=2", "task.duration=5.0"] if quick else ["loop.trials=10"]
    runs = ["task=zlift_900g", f"seed={seeds}", *trials, "loop.success_trials=0",
            "log.rerun=false", "log.plots=false", "log.progress=false"]  # fmt: skip
    walls: dict[int, list[float]] = {1: [], 2: []}
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    for rep in range(1 if quick else 2):
        for jobs in (1, 2) if rep % 2 == 0 else (2, 1):
            out = tempfile.mkdtemp(prefix="sweep_speed_")
            cmd = [sys.executable, "-m", "torchrl_energy.cli", "sweep", *runs, f"out_dir={out}",
                   f"hydra.launcher.n_jobs={jobs}"]  # fmt: skip
            t0 = time.perf_counter()
            subprocess.run(cmd, check=True, capture_output=True, cwd=root)
            walls[jobs].append(time.perf_counter() - t0)
            shutil.rmtree(out, ignore_errors=True)
    one, two = statistics.median(walls[1]), statistics.median(walls[2])
    return {
        "sweep_speedup": round(one / two, 3),
        "sweep_runs": len(seeds.split(",")),
        "sweep_wall_s_one_two": [round(one, 1), round(two, 1)],
    }


def _timed_env(log: str, **kwargs):
    """``make_env`` whose ``_step`` times itself; the times (s) go to ``log`` when it closes."""
    from envs.shadow_hand.env import make_env

    env = make_env(**kwargs)
    times, step, close = [], env._step, env.close

    def timed_step(tensordict):
        t0 = time.perf_counter()
        out = step(tensordict)
        times.append(time.perf_counter() - t0)
        return out

    def logged_close(*args, **kw):
        with open(log, "w") as fh:
            json.dump(times, fh)
        return close(*args, **kw)

    env._step, env.close = timed_step, logged_close
    return env


class _IndependentEnvs:
    """Env processes that each step their own env, with no synchronisation between them; a
    round starts the chosen ones at once and returns their steps per second."""

    def __init__(self, processes: int, steps: int):
        import subprocess

        cmd = [sys.executable, os.path.abspath(__file__), "--steps-worker", str(steps)]
        self.procs = [
            subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
            for _ in range(processes)
        ]
        for proc in self.procs:  # each has built and warmed up its env
            if proc.stdout.readline().strip() != "ready":
                raise RuntimeError("independent env process did not start")

    def round(self, processes: int) -> list[float]:
        chosen = self.procs[:processes]
        for proc in chosen:
            proc.stdin.write("go\n")
            proc.stdin.flush()
        return [float(proc.stdout.readline()) for proc in chosen]

    def close(self) -> None:
        for proc in self.procs:
            proc.stdin.close()
            proc.wait(timeout=30)


def _independent_worker(steps: int) -> None:
    """One env, warmed up; each "go" line on stdin times ``steps`` steps, prints steps/s."""
    import torch

    from envs.shadow_hand.env import make_env
    from torchrl_energy.motion import MotionPolicy, NominalMotion

    torch.set_num_threads(1)
    motion = NominalMotion("z_lift")
    env = make_env(mass=0.9, motion=motion, duration=25.0, seed=0)
    policy = MotionPolicy(motion, env.control_period, grasp_force=8.0)
    env.rollout(5, policy)
    print("ready", flush=True)
    for _ in sys.stdin:
        t0 = time.perf_counter()
        env.rollout(steps, policy, break_when_any_done=False)
        print(steps / (time.perf_counter() - t0), flush=True)


if __name__ == "__main__":
    main()
