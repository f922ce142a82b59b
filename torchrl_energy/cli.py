"""``torchrl-energy``: train, evaluate and plot grasp-force learning runs.

    torchrl-energy train [group=choice ...] [field=value ...]   # e.g. task=yrotate_500g seed=3
    torchrl-energy train resume=runs/zlift_900g_energy_tactile_seed0
    torchrl-energy sweep task=zlift_900g,yrotate_900g seed=0,1,2 [hydra/launcher=submitit_slurm]
    torchrl-energy eval RUN_DIR [--trials 3]                     # learned controller, no learning
    torchrl-energy plot RUN_DIR [RUN_DIR ...] [--out PNG]        # overlay runs (median, IQR)
    torchrl-energy serve sim|replay [...]                        # a hand server (--help)

Recipes live in ``recipes/`` (groups env, task, method, model, planner); ``torchrl-energy train
--help-recipes`` lists the choices.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

__all__ = ["main"]

SERVER_MODULE = "envs.hardware.server"


def _train(overrides: list[str]) -> int:
    from torchrl_energy.config import ConfigError, load_config
    from torchrl_energy.loop import CheckpointError, EnvFault, summarize, train

    resume = [o for o in overrides if o.startswith("resume=")]
    try:
        if resume:
            run_dir = Path(resume[-1].split("=", 1)[1])
            saved = run_dir / "config.yaml"
            if not saved.exists():
                raise ConfigError(f"resume={run_dir}: no config.yaml there, not a run directory")
            from omegaconf import OmegaConf

            from torchrl_energy.config import TrainConfig, validate

            cfg = OmegaConf.to_object(
                OmegaConf.merge(OmegaConf.structured(TrainConfig), OmegaConf.load(saved))
            )
            cfg.resume = str(run_dir)
            validate(cfg)
        else:
            cfg = load_config(overrides)
        metrics = train(cfg)
    except (ConfigError, CheckpointError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except EnvFault as e:
        run_dir = cfg.resume or os.path.join(cfg.out_dir, cfg.run_name)
        print(f"error: {e}\nthe unfinished trial is lost, the finished ones are checkpointed: "
              f"torchrl-energy train resume={run_dir}", file=sys.stderr)  # fmt: skip
        return 3
    print(json.dumps(summarize(metrics, cfg.task.duration)))
    return 0


def _eval(argv: list[str]) -> int:
    from torchrl_energy.loop import LearningRun

    p = argparse.ArgumentParser(prog="torchrl-energy eval")
    p.add_argument("run_dir")
    p.add_argument("--trials", type=int, default=3)
    args = p.parse_args(argv)
    from omegaconf import OmegaConf

    from torchrl_energy.config import TrainConfig

    saved = Path(args.run_dir) / "config.yaml"
    if not saved.exists():
        print(f"error: {saved} not found: not a run directory", file=sys.stderr)
        return 2
    cfg = OmegaConf.to_object(
        OmegaConf.merge(OmegaConf.structured(TrainConfig), OmegaConf.load(saved))
    )
    cfg.resume = args.run_dir
    run = LearningRun(cfg)
    if not run.restore():
        print(f"error: no checkpoint in {args.run_dir}", file=sys.stderr)
        return 2
    policy = run._policy(cfg.loop.trials)  # the learned controller
    steps = int(round(cfg.task.duration / cfg.task.control_period))
    for k in range(args.trials):
        run.env.set_seed(10_000 + k)
        traj = run.env.rollout(steps, policy, break_when_any_done=True)
        nxt = traj["next"]
        print(json.dumps({
            "eval_trial": k,
            "grasp_duration": round(float(nxt["privileged", "grasp_duration"][-1]), 3),
            "mean_force": round(float(traj["action"][:, 6].mean()), 3),
            "max_slip_mm": round(float(nxt["privileged", "slip"].max()), 3),
            "mass_estimate_final": round(float(nxt["energy", "mass_reference"][-1]), 4),
        }))  # fmt: skip
    return 0


def _plot(argv: list[str]) -> int:
    from torchrl_energy.plots import load_metrics, plot_learning

    p = argparse.ArgumentParser(prog="torchrl-energy plot")
    p.add_argument("run_dirs", nargs="+")
    p.add_argument("--out", default=None, help="PNG path (default: <first run>/overlay.png)")
    p.add_argument("--target", type=float, default=25.0)
    args = p.parse_args(argv)
    runs = [load_metrics(d) for d in args.run_dirs]
    out = args.out or os.path.join(args.run_dirs[0], "overlay.png")
    plot_learning(runs, out, args.target, title=f"{len(runs)} run(s)")
    print(f"wrote {out}")
    return 0


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    os.environ.setdefault("MUJOCO_GL", "disable")
    if not argv or argv[0] in ("-h", "--help"):
        print(__doc__)
        return 0
    cmd, rest = argv[0], argv[1:]
    if cmd == "train":
        if "--help-recipes" in rest:
            from torchrl_energy.config import recipes_dir

            root = recipes_dir()
            for group in sorted(p for p in root.iterdir() if p.is_dir()):
                print(f"{group.name}: {', '.join(sorted(f.stem for f in group.glob('*.yaml')))}")
            return 0
        return _train(rest)
    if cmd == "sweep":
        from torchrl_energy.sweep import main as sweep

        return sweep(rest)
    if cmd == "eval":
        return _eval(rest)
    if cmd == "plot":
        return _plot(rest)
    if cmd == "serve":
        # by name, as env.factory: this package never imports an env implementation
        import importlib

        return importlib.import_module(SERVER_MODULE).main(rest)
    print(f"error: unknown command {cmd!r}; use train, sweep, eval, plot or serve",
          file=sys.stderr)  # fmt: skip
    return 2


if __name__ == "__main__":
    sys.exit(main())
