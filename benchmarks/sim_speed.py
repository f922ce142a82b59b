"""Simulation speed: full controlled 25 s trials vs bare ``mj_step`` on the same model, one core.

Both are measured side by side in one process, interleaved, and reported as medians over repeats
(the machine is shared and noisy). ``realtime_factor`` = simulated seconds per wall second of a
full controlled trial (0.9 kg, Z-lift, holding force, controller + sensors at 100 Hz);
``bare_realtime_factor`` = the same for ``mj_step`` alone on that model in the same grasp state.
``controller_share`` is the fraction of the controlled trial's wall time not spent in physics.

    python benchmarks/sim_speed.py [--quick]

The last line of output is one JSON object.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time

os.environ.setdefault("MUJOCO_GL", "disable")
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="shorter trials, fewer repeats")
    parser.add_argument("--repeats", type=int, default=None)
    args = parser.parse_args(argv)

    import mujoco
    import torch

    from envs.shadow_hand.scene import SceneConfig
    from envs.shadow_hand.task import TaskConfig, make_environment
    from envs.shadow_hand.trials import run_fixed_force_trial
    from torchrl_energy.motion import NominalMotion

    torch.set_num_threads(1)
    duration = 8.0 if args.quick else 25.0
    repeats = args.repeats or (3 if args.quick else 5)
    env = make_environment(SceneConfig(mass=0.9), TaskConfig(duration=duration))
    motion = NominalMotion("z_lift")
    m, d = env.physics.model.ptr, env.physics.data.ptr
    n_phys = int(round(duration / m.opt.timestep))

    controlled, bare, held = [], [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        result = run_fixed_force_trial(env, motion, 8.0)
        wall = time.perf_counter() - t0
        controlled.append(result.steps / env.task.cfg.control_rate / wall)
        held.append(result.held)

        env.reset()  # same model, same grasp state, controls frozen
        t0 = time.perf_counter()
        mujoco.mj_step(m, d, n_phys)
        bare.append(duration / (time.perf_counter() - t0))

    rtf, bare_rtf = statistics.median(controlled), statistics.median(bare)
    summary = {
        "realtime_factor": round(rtf, 2),
        "bare_realtime_factor": round(bare_rtf, 2),
        "controller_share": round(1 - rtf / bare_rtf, 3),
        "trial_s": duration,
        "repeats": repeats,
        "all_held": all(held),
        "realtime_factor_runs": [round(x, 2) for x in controlled],
        "bare_realtime_factor_runs": [round(x, 2) for x in bare],
    }
    print(json.dumps(summary))
    return summary


if __name__ == "__main__":
    main()
