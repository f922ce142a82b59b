"""``torchrl-energy sweep``: Hydra multirun over the recipe tree (seeds x tasks x methods ...).

    torchrl-energy sweep task=zlift_900g,xzcircle_900g,yrotate_900g seed=0,1,2
    torchrl-energy sweep method=energy_tactile,feedback_ctrl hydra/launcher=submitit_slurm \\
        hydra.launcher.partition=gpu hydra.launcher.timeout_min=30

Each job is one learning run (``torchrl-energy train`` with that job's overrides) in
``<out_dir>/<run_name>`` (run names differ by task, method and seed). Locally the jobs run in
parallel with the joblib launcher (``hydra.launcher.n_jobs``, default: the number of cores);
``hydra/launcher=submitit_slurm`` sends them to a SLURM cluster, ``submitit_local`` runs them
through submitit on this machine (what the tests use). Hydra's own logs go to
``<out_dir>/sweeps/<timestamp>/``. A job whose run directory already holds a finished run is
skipped, so rerunning a sweep resumes it. Every line a job prints is tagged ``[run_name]``; the
sweep ends with a table of its runs (time to the first full grasp, final grasp and force, mass
error), each run's row also in ``<run>/summary.json``.
"""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

__all__ = ["main", "summary_table"]

SUMMARY = "summary.json"  # per run directory: the row of the sweep's closing table


def _job(raw) -> dict | None:
    """One Hydra job: validate the composed config and run (or skip) the learning run."""
    from hydra.core.hydra_config import HydraConfig
    from omegaconf import OmegaConf

    from torchrl_energy.config import TrainConfig, default_run_name, validate
    from torchrl_energy.loop import summarize, train
    from torchrl_energy.plots import load_metrics

    node = OmegaConf.merge(OmegaConf.structured(TrainConfig), raw)
    cfg: TrainConfig = OmegaConf.to_object(node)
    validate(cfg)
    if cfg.run_name is None:  # the job's own overrides: its task fields name the run
        cfg.run_name = default_run_name(cfg, list(HydraConfig.get().overrides.task))
    run_dir = os.path.join(cfg.out_dir, cfg.run_name)
    tag = f"[{cfg.run_name}]"

    def echo(line: str) -> None:  # parallel jobs interleave their lines: each says whose it is
        print(f"{tag} {line}", flush=True)

    summary_path = os.path.join(run_dir, SUMMARY)
    if os.path.exists(os.path.join(run_dir, "done")):
        echo(f"skip {run_dir}: finished")
        summary = summarize(load_metrics(run_dir), cfg.task.duration)
    else:
        if os.path.exists(os.path.join(run_dir, "checkpoint.pt")):
            cfg.resume = run_dir  # an interrupted job continues
        summary = summarize(train(cfg, echo=echo), cfg.task.duration)
        with open(os.path.join(run_dir, "done"), "w") as fh:
            fh.write("finished\n")
    with open(summary_path, "w") as fh:  # written (or refreshed) by this sweep: its table row
        json.dump({"run": cfg.run_name, **summary}, fh)
    return summary


def summary_table(rows: list[dict]) -> str:
    """The table a sweep ends with: one row per run."""
    head = "| run | trials | to 25 s (s) | final grasp (s) | final F* (N) | mass err |"
    lines = [head, "|---|---|---|---|---|---|"]
    for r in sorted(rows, key=lambda r: r["run"]):
        err = r.get("final_mass_rel_err")
        lines.append(
            f"| {r['run']} | {r['trials']} | {_fmt(r.get('time_to_target_s'))} | "
            f"{_fmt(r.get('final_grasp_duration'))} | {_fmt(r.get('final_force'))} | "
            f"{'-' if err is None else f'{err:.1%}'} |"
        )
    return "\n".join(lines)


def _fmt(x) -> str:
    return "-" if x is None else f"{x:.1f}"


def main(overrides: list[str]) -> int:
    import hydra

    from torchrl_energy.config import recipes_dir

    args = list(overrides)
    if not any(a.startswith("hydra/launcher=") for a in args):
        args.append("hydra/launcher=joblib")
    out = next((a.split("=", 1)[1] for a in args if a.startswith("out_dir=")), "runs")
    args += [
        f"hydra.sweep.dir={out}/sweeps/${{now:%Y%m%d-%H%M%S}}",
        "hydra.job.chdir=False",
    ]
    sys.argv = ["torchrl-energy-sweep", "--multirun", *args]
    app = hydra.main(config_path=str(recipes_dir()), config_name="train", version_base=None)(_job)
    start = time.time() - 1.0
    app()
    rows = []
    for path in Path(out).glob(f"*/{SUMMARY}"):
        if path.stat().st_mtime >= start:  # this sweep's jobs, run or skipped
            rows.append(json.loads(path.read_text()))
    if rows:
        print(summary_table(rows), flush=True)
    return 0
