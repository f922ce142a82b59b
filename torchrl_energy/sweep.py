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
skipped, so rerunning a sweep resumes it.
"""

from __future__ import annotations

import os
import sys

__all__ = ["main"]


def _job(raw) -> dict | None:
    """One Hydra job: validate the composed config and run (or skip) the learning run."""
    from hydra.core.hydra_config import HydraConfig
    from omegaconf import OmegaConf

    from torchrl_energy.config import TrainConfig, default_run_name, validate
    from torchrl_energy.loop import summarize, train

    node = OmegaConf.merge(OmegaConf.structured(TrainConfig), raw)
    cfg: TrainConfig = OmegaConf.to_object(node)
    validate(cfg)
    if cfg.run_name is None:  # the job's own overrides: its task fields name the run
        cfg.run_name = default_run_name(cfg, list(HydraConfig.get().overrides.task))
    run_dir = os.path.join(cfg.out_dir, cfg.run_name)
    if os.path.exists(os.path.join(run_dir, "done")):
        print(f"skip {run_dir}: finished")
        return None
    if os.path.exists(os.path.join(run_dir, "checkpoint.pt")):
        cfg.resume = run_dir  # an interrupted job continues
    metrics = train(cfg)
    with open(os.path.join(run_dir, "done"), "w") as fh:
        fh.write("finished\n")
    return summarize(metrics, cfg.task.duration)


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
    app()
    return 0
