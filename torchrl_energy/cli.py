"""``torchrl-energy``: train, evaluate and plot grasp-force learning runs.

    torchrl-energy train [group=choice ...] [field=value ...]   # e.g. task=yrotate_500g seed=3
    torchrl-energy train resume=runs/zlift_900g_energy_tactile_seed0
    torchrl-energy sweep task=zlift_900g,yrotate_900g seed=0,1,2 [hydra/launcher=submitit_slurm]
    torchrl-energy train algo=ppo [algo.budget_s=5000 ...]       # model-free PPO, same reward
    torchrl-energy train algo=sac [algo.budget_s=2500 ...]       # model-free SAC, same reward
    torchrl-energy eval RUN_DIR [--trials 3]                     # learned controller, no learning
    torchrl-energy distill RUN_DIR [--out PT] [--dagger N]       # the planner cloned into an MLP
    torchrl-energy eval RUN_DIR --policy distilled               # ... run it
    torchrl-energy plot RUN_DIR [RUN_DIR ...] [--out PNG]        # overlay runs (median, IQR)
    torchrl-energy serve sim|replay [...]                        # a hand server (--help)

Recipes live in ``recipes/`` (groups env, task, method, model, planner, algo);
``torchrl-energy train --help-recipes`` lists the choices.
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

Learn grasp-force control from scratch (algo=mbrl, the default: random trials first, then the
learned model and pMPC, refit after every trial; algo=ppo / algo=sac: torchrl's PPO / SAC on
the same cost, the budget algo.budget_s s of interaction). Writes <out_dir>/<run_name>/:
metrics.jsonl, learning.png, recording.rrd, config.yaml, checkpoint.pt. A resumed run keeps its
saved configuration; a larger loop.trials (algo.budget_s) extends it. Fields: env.*, task.*,
method.*, model.*, planner.*, algo.*, loop.*, log.*, seed, out_dir, run_name (see
recipes/train.yaml).
Recipe groups and their choices:"""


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
    p.add_argument("--policy", choices=("run", "distilled"), default="run",
                   help="run: the run's own controller (the planner, or a PPO run's actor, "
                   "deterministic); distilled: the policy `torchrl-energy distill` "
                   "wrote")  # fmt: skip
    p.add_argument(
        "--distilled",
        default=None,
        help="the distilled policy file (default: RUN_DIR/distilled.pt)",
    )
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
    if args.policy == "distilled" or saved.algo.name != "mbrl":
        return _eval_force_policy(args, cfg)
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


def _eval_force_policy(args, cfg) -> int:
    """eval of a force-control policy: a distilled one, or a PPO run's actor."""
    from torchrl_energy.errors import CheckpointError, ConfigError
    from torchrl_energy.rl.control import evaluate, make_rl_env

    steps = int(round(cfg.task.duration / cfg.task.control_period))
    try:
        if args.policy == "distilled":
            from torchrl_energy.rl.distill import load_distilled, make_distilled_env

            policy, meta = load_distilled(args.distilled or Path(args.run_dir))
            env = make_distilled_env(cfg, meta)
        else:
            from torchrl_energy.rl.ppo import load_actor

            env = make_rl_env(cfg, num_envs=1, parallel=False)
            policy = load_actor(args.run_dir, env)
    except (ConfigError, CheckpointError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    for row in evaluate(env, policy, args.trials, steps, cfg.task.control_period):
        print(json.dumps(row))
    env.close()
    return 0


def _distill(argv: list[str]) -> int:
    p = argparse.ArgumentParser(
        prog="torchrl-energy distill",
        description="Clone a finished learning run's planner into a small MLP policy "
        "(TensorDictModule) and measure both on one core; writes RUN_DIR/distilled.pt and its "
        "numpy form RUN_DIR/distilled.npz (torchrl_energy.rl.deploy.DeployedPolicy)",
    )
    p.add_argument("run_dir")
    p.add_argument("--out", default=None, help="the policy file (default: RUN_DIR/distilled.pt)")
    p.add_argument("--labels", choices=("planner", "recorded"), default="planner",
                   help="planner: the run's final planner's F* on every recorded state; "
                   "recorded: the F* the planner chose during the run")  # fmt: skip
    p.add_argument(
        "--dagger",
        type=int,
        default=0,
        help="rounds of DAgger: the policy drives, the planner labels what it visits",
    )
    p.add_argument("--dagger-trials", type=int, default=1, help="trials per DAgger round")
    p.add_argument("--steps", type=int, default=2000, help="Adam steps of behaviour cloning")
    p.add_argument("--hidden", default="64,64", help="hidden layer widths (64,64)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--no-latency", action="store_true", help="skip the latency comparison")
    args = p.parse_args(argv)
    from torchrl_energy.errors import CheckpointError, ConfigError
    from torchrl_energy.rl.distill import compare_latency, distill

    hidden = tuple(int(h) for h in args.hidden.split(",") if h)
    echo = lambda m: print(m, file=sys.stderr)  # noqa: E731 - the JSON line goes to stdout
    try:
        path, meta = distill(args.run_dir, out=args.out, hidden=hidden, steps=args.steps,
                             labels=args.labels, dagger=args.dagger,
                             dagger_trials=args.dagger_trials, seed=args.seed,
                             echo=echo)  # fmt: skip
    except (ConfigError, CheckpointError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    out = {"policy": str(path), "labels": meta["labels"], "dagger": meta["dagger"],
           **{k: v for k, v in meta["stats"].items()}}  # fmt: skip
    if not args.no_latency:
        lat = compare_latency(args.run_dir, path)
        out.update(deployed_p50_ms=lat["deployed"]["p50_ms"],
                   deployed_p99_ms=lat["deployed"]["p99_ms"],
                   distilled_p50_ms=lat["distilled"]["p50_ms"],
                   distilled_p99_ms=lat["distilled"]["p99_ms"],
                   planner_p50_ms=lat["planner"]["p50_ms"], planner_p99_ms=lat["planner"]["p99_ms"],
                   latency_ratio_p50=lat["ratio_p50"],
                   deployed_latency_ratio_p50=lat["deployed_ratio_p50"])  # fmt: skip
    print(json.dumps(out))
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
    if cmd == "distill":
        return _distill(rest)
    if cmd == "serve":
        # by name, as env.factory: this package never imports an env implementation
        import importlib

        return importlib.import_module(SERVER_MODULE).main(rest)
    print(f"error: unknown command {cmd!r}; use train, sweep, eval, distill, plot or serve",
          file=sys.stderr)  # fmt: skip
    return 2


if __name__ == "__main__":
    sys.exit(main())
