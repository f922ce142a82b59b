"""torchrl-energy sweep: Hydra multirun, locally with joblib and through submitit (local)."""

from __future__ import annotations

import json
import os
import subprocess
import sys

TINY = [
    "task.duration=1.0",
    "loop.trials=2",
    "model.num_features=32",
    "model.iterations=5",
    "planner.candidates=16",
    "log.rerun=false",
    "log.plots=false",
]


def sweep(tmp_path, *args):
    cmd = [sys.executable, "-m", "torchrl_energy.cli", "sweep", *TINY, f"out_dir={tmp_path}", *args]
    env = dict(os.environ, MUJOCO_GL="disable")
    return subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=600, check=True)


def test_joblib_sweep_runs_every_combination_and_a_rerun_skips_them(tmp_path):
    first = sweep(
        tmp_path, "seed=0,1", "method=energy_tactile,fixed_force", "hydra.launcher.n_jobs=2"
    )
    runs = sorted(p.name for p in tmp_path.iterdir() if p.name.startswith("zlift"))
    assert runs == [
        f"zlift_900g_{m}_seed{s}" for m in ("energy_tactile", "fixed_force") for s in (0, 1)
    ]
    # every progress line says which run it belongs to, and the sweep ends with one row per run
    trial_lines = [x for x in first.stdout.splitlines() if " trial " in x and "/2 [" in x]
    assert len(trial_lines) == 8
    assert all(x.startswith("[zlift_900g_") for x in trial_lines)
    table = first.stdout[first.stdout.index("| run | trials |") :].splitlines()
    assert [row.split(" | ")[0].lstrip("| ") for row in table[2:6]] == runs
    for r in runs:
        lines = (tmp_path / r / "metrics.jsonl").read_text().splitlines()
        assert len(lines) == 2 and json.loads(lines[-1])["trial"] == 1
        assert (tmp_path / r / "done").exists()
    out = sweep(
        tmp_path, "seed=0,1", "method=energy_tactile,fixed_force", "hydra.launcher.n_jobs=2"
    )
    assert out.stdout.count("skip ") == 4


def test_submitit_local_launcher_runs_the_job(tmp_path):
    sweep(tmp_path, "seed=7", "hydra/launcher=submitit_local", "hydra.launcher.timeout_min=10")
    run = tmp_path / "zlift_900g_energy_tactile_seed7"
    assert (run / "done").exists()
    assert len((run / "metrics.jsonl").read_text().splitlines()) == 2
