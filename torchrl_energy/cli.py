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
TRAIN_HELP = """usage: torchrl-energy train [group=choice ...] [field=value ...]
       torchrl-energy train resume=RUN_DIR [loop.trials=N] [log.FIELD=VALUE ...]

Learn grasp-force control from scratch (random trials first, then the learned model and pMPC,
refit after every trial). Writes <out_dir>/<run_name>/: metrics.jsonl, learning.png,
recording.rrd, config.yaml, checkpoint.pt. A resumed run keeps its saved configuration; a
larger loop.trials extends it. Fields: env.*, task.*, method.*, model.*, planner.*, loop.*,
log.*, seed, out_dir, run_name (see recipes/train.yaml). Recipe groups and their choices:"""


def _train(overrides: list[str]) -> int:
    from torchrl_energy.config import ConfigError, load_config, load_saved_config
    from torchrl_energy.loop import CheckpointError, EnvFault, summarize, train

    resume = [o for o in overrides if o.startswith("resume=")]
    try:
        if resume:
            run_dir = Path(resume[-1].split("=", 1)[1])
            cfg = load_saved_config(run_dir, overrides, echo=lambda m: print(m, file=sys.stderr))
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
    from torchrl_energy.loop import CheckpointError, LearningRun, grasp_duration, truth_metrics

    p = argparse.ArgumentParser(prog="torchrl-energy eval")
    p.add_argument("run_dir")
    p.add_argument("--trials", type=int, default=3)
    p.add_argument("overrides", nargs="*", metavar="FIELD=VALUE",
                   help="task.* / env.* fields to evaluate on (task.object.mass=0.5)")  # fmt: skip
    args = p.parse_intermixed_args(argv)
    from torchrl_energy.config import ConfigError, load_eval_config

    try:
        saved = load_eval_config(args.run_dir)
        cfg = load_eval_config(args.run_dir, args.overrides)
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    saved.resume = cfg.resume = args.run_dir
    # the env (object, motion) is the overridden condition's; the checkpoint is checked against
    # the configuration that wrote it
    run = LearningRun(cfg)
    run.cfg = saved
    try:
        restored = run.restore()
    except CheckpointError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    run.cfg = cfg
    if not restored:
        print(f"error: no checkpoint in {args.run_dir}", file=sys.stderr)
        return 2
    policy = run._policy(cfg.loop.trials)  # the learned controller
    steps = int(round(cfg.task.duration / cfg.task.control_period))
    for k in range(args.trials):
        run.env.set_seed(10_000 + k)
        traj = run.env.rollout(steps, policy, break_when_any_done=True)
        nxt = traj["next"]
        ref = float(nxt["energy", "mass_reference"][-1])
        print(json.dumps({
            "eval_trial": k,
            "grasp_duration": round(grasp_duration(traj, cfg.task.control_period), 3),
            "mean_force": round(float(traj["action"][:, 6].mean()), 3),
            "mass_estimate_final": round(ref, 4),
            **truth_metrics(nxt, ref),  # only what the env could measure
        }))  # fmt: skip
    return 0


def _plot(argv: list[str]) -> int:
    from torchrl_energy.plots import load_metrics, plot_learning

    p = argparse.ArgumentParser(prog="torchrl-energy plot")
    p.add_argument("run_dirs", nargs="+")
    p.add_argument("--out", default=None, help="PNG path (default: <first run>/overlay.png)")
    p.add_argument("--target", type=float, default=25.0)
    args = p.parse_args(argv)
    try:
        runs = [load_metrics(d) for d in args.run_dirs]
    except FileNotFoundError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    out = args.out or os.path.join(args.run_dirs[0], "overlay.png")
    labels = [Path(d).name for d in args.run_dirs]
    plot_learning(runs, out, args.target, title=f"{len(runs)} run(s)", labels=labels)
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
        if "-h" in rest or "--help" in rest:
            print(TRAIN_HELP)
            rest = ["--help-recipes"]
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
